"""replay, kbf, trackstore and recorder as real processes over a real zenoh router on 127.0.0.1.

- replay -> kbf: the creep estimates equal the offline filter on the recording (1e-9), with no
  seq gap; the recorder's file of the run decodes to exactly the messages the bus carried;
- every bad input of the pipeline issue that reaches these services is rejected with its
  reason counted in ServiceStats while the service keeps going (kbf and recorder: malformed,
  schema version, missing field, NaN/inf, out of order, duplicate, gap; trackstore: unknown
  route, bad range; replay and recording recover: truncated MCAP);
- faults: kbf killed (SIGKILL) and restarted mid-run re-converges within 5 s of data; a
  SIGKILLed recorder's file recovers losing at most ~1 s; a router restarted mid-run: the
  clients reconnect and the run completes.

Each test uses its own fleet, so that the shared session router carries no cross-talk.
"""

from __future__ import annotations

import dataclasses
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from railgrip.errors import TrackError
from railgrip.estimation import chain
from railgrip.estimation.kbf import estimate
from railgrip.io import recording
from railgrip.io.bus import Bus, BusOptions, declare_publisher, wait_for_router
from railgrip.io.codec import decode, encode
from railgrip.io.keys import creep_key, liveliness_key, sensors_key, stats_key
from railgrip.io.recording import RecordingReader
from railgrip.io.trackclient import track_client
from railgrip.physics.track import load
from railgrip.records import CreepEstimate, SensorFrame, ServiceStats
from tests.conftest import STARTUP_S, Proc, free_port, start_process, wait_alive, wait_until
from tests.services.test_kbf import bad_payloads

pytestmark = pytest.mark.e2e

REC = Path(__file__).resolve().parents[2] / "recordings"
DRY, STEP = REC / "dry_full.mcap", REC / "step_full.mcap"


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def frames_of(path: Path) -> list[SensorFrame]:
    with RecordingReader(path) as r:
        return [m for _, _, m in r.messages(include_truth=False)]


def offline(frames: list[SensorFrame]) -> np.ndarray:
    f = chain.operational_filter(frames[0].rate_hz)
    return estimate(f, np.concatenate([fr.y for fr in frames])[None])[0]


class Collector:
    """Every sample on a key expression, with its arrival time (monotonic [s])."""

    def __init__(self, bus: Bus, key_expr: str):
        self.items: list[tuple[str, bytes, float]] = []
        self._lock = threading.Lock()
        self.sub = bus.subscribe(key_expr, self._on)

    def _on(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.items.append((key, payload, time.monotonic()))

    def messages(self, key: str | None = None) -> list:
        with self._lock:
            return [decode(p) for k, p, _ in self.items if key is None or k == key]

    def __len__(self) -> int:
        return len(self.items)

    def close(self) -> None:
        self.sub.undeclare()


def alive(bus: Bus, fleet: str, name: str, instance: str, proc: Proc) -> None:
    wait_alive(bus, liveliness_key(fleet, name, instance), proc)


def gone(bus: Bus, fleet: str, name: str, instance: str, timeout_s: float = 10.0) -> None:
    key = liveliness_key(fleet, name, instance)
    wait_until(lambda: not bus.alive(key, 1.0), timeout_s, f"{name}/{instance} gone")


def published(replay: Proc) -> int:
    """How many messages a finished replay published (its summary line)."""
    m = re.search(r"^replay: (\d+) messages", replay.stdout, re.MULTILINE)
    assert m, f"no summary from replay:\n{replay.stdout}\n{replay.stderr}"
    return int(m.group(1))


def stats(bus: Bus, fleet: str, name: str, instance: str) -> ServiceStats:
    replies = bus.get(stats_key(fleet, name, instance), 2.0)
    assert replies, f"no stats from {name}/{instance}"
    return decode(replies[0][1], ServiceStats)


def matching_publisher(bus: Bus, key: str):
    pub = declare_publisher(bus.session, key, block=True)
    wait_until(lambda: pub.matching_status.matching, 10, f"a subscriber on {key}")
    return pub


def creep_matches_offline(ests: list[CreepEstimate], ref: np.ndarray, tol: float) -> float:
    """Largest error of the estimates against the offline run, per state relative to the
    state's range (forces [N] and displacements [m] are 1e9 apart)."""
    scale = np.abs(ref).max(axis=0)
    worst = 0.0
    for e in ests:
        k = e.sensor_seq
        err = np.abs(e.x - ref[10 * k : 10 * k + 10]) / scale
        worst = max(worst, float(err.max()))
    assert worst < tol, f"creep estimates differ from the offline filter by {worst:.3g}"
    return worst


# --------------------------------------------------------------------------------------
# replay -> kbf, recorder
# --------------------------------------------------------------------------------------


def test_replay_through_kbf_equals_offline_and_the_recorder_keeps_every_message(
    zenoh_router, bus, spawn, tmp_path
):
    fleet = "io-run"
    t0 = time.monotonic()
    out = tmp_path / "session.mcap"
    kbf = spawn.railgrip(
        "kbf",
        zenoh_router,
        "--fleet",
        fleet,
        "--instance",
        "k",
        "--stats-interval",
        "0.5",
        tag="kbf",
    )
    rec = spawn.railgrip(
        "recorder",
        zenoh_router,
        "--fleet",
        fleet,
        "--instance",
        "rec",
        "--key",
        sensors_key(fleet, "*"),
        "--key",
        creep_key(fleet, "*"),
        "--out",
        str(out),
        tag="recorder",
    )
    seen = Collector(bus, f"railgrip/{fleet}/train/**")
    alive(bus, fleet, "kbf", "k", kbf)
    alive(bus, fleet, "recorder", "rec", rec)
    rp = spawn.railgrip(
        "replay",
        zenoh_router,
        str(DRY),
        "--fast",
        "--fleet",
        fleet,
        "--instance",
        "rp",
        "--wait-for",
        "kbf",
        tag="replay",
    )
    assert rp.popen.wait(timeout=STARTUP_S) == 0, rp.stderr
    assert "replay: 300 messages (300 sensor, 0 truth) from 1 file(s)" in rp.stdout
    ckey = creep_key(fleet, "ref-dry")
    wait_until(lambda: len(seen.messages(ckey)) == 300, 15, "300 creep estimates")
    ests = seen.messages(ckey)
    assert [e.seq for e in ests] == list(range(300))  # no gap, in order
    assert [e.sensor_seq for e in ests] == list(range(300))
    worst = creep_matches_offline(ests, offline(frames_of(DRY)), 1e-9)
    sent = seen.messages(sensors_key(fleet, "ref-dry"))
    assert [s.seq for s in sent] == list(range(300)) and all(s.origin_ns > 0 for s in sent)
    assert [e.origin_ns for e in ests] == [s.origin_ns for s in sent]

    st = stats(bus, fleet, "kbf", "k")
    assert (st.received, st.published, st.gaps, st.rejected) == (300, 300, 0, {})
    wait_until(lambda: stats(bus, fleet, "recorder", "rec").received == 600, 10, "recorder")
    assert rec.stop(signal.SIGINT) == 0, rec.stderr
    assert f"closed {out}: 600 messages" in rec.stderr
    with RecordingReader(out) as r:
        recorded = list(r.messages())
    assert len(recorded) == 600
    for key in (sensors_key(fleet, "ref-dry"), ckey):  # per channel: the same messages
        assert [m for t, _, m in recorded if t == key] == seen.messages(key)
    assert recording.check(out).ok
    seen.close()
    assert kbf.stop(signal.SIGTERM) == 0
    print(
        f"\nreplay -> kbf (+ recorder): max error vs offline {worst:.2g}, "
        f"{time.monotonic() - t0:.1f} s"
    )


# --------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------


def test_bad_input_is_counted_by_reason_and_kbf_and_recorder_keep_going(
    zenoh_router, bus, spawn, tmp_path
):
    fleet = "io-bad"
    out = tmp_path / "bad.mcap"
    kbf = spawn.railgrip("kbf", zenoh_router, "--fleet", fleet, "--instance", "k", tag="kbf")
    rec = spawn.railgrip(
        "recorder",
        zenoh_router,
        "--fleet",
        fleet,
        "--instance",
        "rec",
        "--key",
        sensors_key(fleet, "*"),
        "--out",
        str(out),
        tag="rec",
    )
    created = Collector(bus, creep_key(fleet, "*"))
    alive(bus, fleet, "kbf", "k", kbf)
    alive(bus, fleet, "recorder", "rec", rec)
    frames = [dataclasses.replace(f, fleet=fleet) for f in frames_of(DRY)[:12]]
    key = sensors_key(fleet, "ref-dry")
    pub = matching_publisher(bus, key)
    for fr in frames[:5]:
        pub.put(encode(fr))
    bad = bad_payloads(frames[5])
    for payload in bad.values():
        pub.put(payload)
    pub.put(encode(frames[3]))  # out of order
    pub.put(encode(frames[4]))  # duplicate
    for fr in frames[5:8] + frames[10:12]:  # good again, after a gap of 2
        pub.put(encode(fr))
    wait_until(lambda: len(created) == 10, 10, "10 creep estimates")
    ests = created.messages()
    assert [e.sensor_seq for e in ests] == [0, 1, 2, 3, 4, 5, 6, 7, 10, 11]
    assert [e.seq for e in ests] == list(range(10))
    want = {
        "malformed": 1,
        "schema_version": 1,
        "missing_field": 1,
        "non_finite": 2,
        "out_of_order": 1,
        "duplicate": 1,
    }
    for name, inst in (("kbf", "k"), ("recorder", "rec")):
        # counted received on arrival, rejected once the worker has read the message
        st = wait_until(
            lambda n=name, i=inst: (
                (s := stats(bus, fleet, n, i)).received == 17
                and sum(s.rejected.values()) >= sum(want.values())
                and s
            ),
            10,
            name,
        )
        assert st.rejected == want, (name, st.rejected)
        assert st.gaps == 2
    assert rec.stop(signal.SIGINT) == 0
    with RecordingReader(out) as r:
        assert [m.seq for _, _, m in r.messages()] == [0, 1, 2, 3, 4, 5, 6, 7, 10, 11]
    created.close()
    pub.undeclare()


def test_trackstore_answers_over_the_router_and_errors_reach_the_client(zenoh_router, bus, spawn):
    fleet = "io-track"
    ts = spawn.railgrip(
        "trackstore",
        zenoh_router,
        "--fleet",
        fleet,
        "--instance",
        "ts",
        "--tracks",
        str(REC / "step_full.track.npz"),
        tag="trackstore",
    )
    alive(bus, fleet, "trackstore", "ts", ts)
    client = track_client(bus, fleet)
    ref = load(REC / "step_full.track.npz")["ref"]
    x = np.linspace(0.0, 880.0, 777)
    assert np.max(np.abs(client.lookup("ref", x) - ref.d_at(x))) <= 1e-15 * np.abs(ref.d_m).max()
    with pytest.raises(TrackError, match="unknown_route: no track data for route 'elsewhere'"):
        client.lookup("elsewhere", x)
    with pytest.raises(TrackError, match="bad_range: .* at most 5000 m"):
        client.get("ref", 0.0, 6000.0)
    with pytest.raises(TrackError, match="out_of_range: route 'ref' has data on 0..880 m"):
        client.get("ref", 1000.0, 2000.0)
    assert client.get("ref", 100.0, 200.0).x0_m == pytest.approx(100.0)  # still serving
    st = stats(bus, fleet, "trackstore", "ts")
    assert st.rejected == {"unknown_route": 1, "bad_range": 1, "out_of_range": 1}
    assert st.extra["queries"] == 5
    raw = track_client(bus.session, fleet)  # a plain zenoh session works the same
    with pytest.raises(TrackError, match="unknown_route"):
        raw.get("elsewhere", 0.0, 1.0)
    assert np.array_equal(raw.get("ref", 0.0, 10.0).d_m, ref.slice(0.0, 10.0).d_m)


def test_truncated_recordings_are_refused_by_replay_and_recovered(zenoh_router, spawn, tmp_path):
    from mcap.reader import make_reader

    with open(DRY, "rb") as f:
        last = make_reader(f).get_summary().chunk_indexes[-1]
    torn = tmp_path / "torn.mcap"  # the writer killed in the middle of its last chunk
    torn.write_bytes(DRY.read_bytes()[: last.chunk_start_offset + last.chunk_length // 2])
    rp = spawn.railgrip("replay", zenoh_router, str(torn), "--fleet", "io-torn", tag="replay")
    assert rp.popen.wait(timeout=STARTUP_S) == 2
    assert f"railgrip replay: error: {torn} is truncated" in rp.stderr
    assert "railgrip recording recover" in rp.stderr
    fixed = tmp_path / "fixed.mcap"
    rc = start_process(
        ["-m", "railgrip.cli", "recording", "recover", str(torn), "--out", str(fixed)],
        tmp_path,
        "recover",
    )
    assert rc.popen.wait(timeout=STARTUP_S) == 0, rc.stderr
    n = recording.info(fixed)["message_count"]
    assert 0 < n < 600
    with RecordingReader(fixed) as r:  # a prefix of the original, intact
        got = [m for _, _, m in r.messages()]
    with RecordingReader(DRY) as r:
        assert got == [m for _, _, m in r.messages()][:n]


# --------------------------------------------------------------------------------------
# faults
# --------------------------------------------------------------------------------------


def test_kbf_killed_and_restarted_mid_run_reconverges_within_5_s_of_data(zenoh_router, bus, spawn):
    fleet = "io-kill"
    frames = frames_of(STEP)
    ref = offline(frames)
    ck = creep_key(fleet, "ref-step")
    seen = Collector(bus, ck)
    kbf = spawn.railgrip("kbf", zenoh_router, "--fleet", fleet, "--instance", "k", tag="kbf1")
    alive(bus, fleet, "kbf", "k", kbf)
    rp = spawn.railgrip(
        "replay", zenoh_router, str(STEP), "--rate", "2", "--fleet", fleet, tag="replay1"
    )
    wait_until(
        lambda: len(seen) >= 40, STARTUP_S, "40 estimates before the kill", watch=[kbf, rp]
    )  # 4 s of data
    kbf.stop(signal.SIGKILL)
    # the frames published until the replay stops are lost: nobody is subscribed to them
    assert rp.stop(signal.SIGTERM) == 128 + signal.SIGTERM, rp.stderr
    k0 = published(rp)  # the replay sent frames 0..k0 - 1
    gone(bus, fleet, "kbf", "k")
    kbf2 = spawn.railgrip("kbf", zenoh_router, "--fleet", fleet, "--instance", "k", tag="kbf2")
    alive(bus, fleet, "kbf", "k", kbf2)
    # the rest of the run, from frame k0 on (a frame's log time is 0.1 s after the previous)
    rp2 = spawn.railgrip(
        "replay",
        zenoh_router,
        str(STEP),
        "--rate",
        "4",
        "--fleet",
        fleet,
        "--start",
        f"{(k0 - 0.5) * 0.1:.2f}",
        tag="replay2",
    )
    assert rp2.popen.wait(timeout=STARTUP_S) == 0, rp2.stderr
    assert published(rp2) == 300 - k0
    wait_until(lambda: seen.messages()[-1].sensor_seq == 299, 10, "the last frame's estimate")
    ests = seen.messages()
    before = [e for e in ests if e.sensor_seq < k0]  # from the killed kbf
    after = ests[len(before) :]
    assert 40 <= len(before) <= k0 < 300 - 50
    assert [e.seq for e in before] == [e.sensor_seq for e in before] == list(range(len(before)))
    assert [e.seq for e in after] == list(range(len(after)))  # a restarted kbf starts at 0
    assert [e.sensor_seq for e in after] == list(range(k0, 300))  # no gap after the restart
    creep_matches_offline(before, ref, 1e-9)
    converged = [e for e in after if e.sensor_seq >= k0 + 50]  # 5 s of data after restart
    assert len(converged) >= 50
    creep_matches_offline(converged, ref, 1e-9)
    first = np.abs(after[0].x[0, 14:] - ref[10 * k0, 14:]) / np.abs(ref[:, 14:]).max(axis=0)
    assert first.max() > 1e-3  # the warm start really did start away from the offline run
    print(
        f"\nkbf restart: lost frames {before[-1].sensor_seq + 1}..{k0 - 1}, "
        f"converged to 1e-9 after 5 s of data"
    )
    assert kbf2.stop(signal.SIGTERM) == 0
    seen.close()


def test_sigkilled_recorder_recovers_losing_at_most_a_second(zenoh_router, bus, spawn, tmp_path):
    fleet = "io-rec-kill"
    out = tmp_path / "killed.mcap"
    seen = Collector(bus, sensors_key(fleet, "*"))
    rec = spawn.railgrip(
        "recorder",
        zenoh_router,
        "--fleet",
        fleet,
        "--instance",
        "rec",
        "--key",
        sensors_key(fleet, "*"),
        "--out",
        str(out),
        tag="rec",
    )
    alive(bus, fleet, "recorder", "rec", rec)
    rp = spawn.railgrip(
        "replay", zenoh_router, str(DRY), "--rate", "5", "--fleet", fleet, tag="replay"
    )  # 50 frames/s
    wait_until(lambda: len(seen) >= 150, STARTUP_S, "3 s of frames", watch=[rec, rp])
    t_kill = time.monotonic()
    rec.stop(signal.SIGKILL)
    rp.stop(signal.SIGTERM)
    assert not recording.check(out).complete
    fixed = tmp_path / "fixed.mcap"
    n = recording.recover(out, fixed)
    with RecordingReader(fixed) as r:
        got = [m for _, _, m in r.messages()]
    arrived = [(decode(p), t) for _, p, t in seen.items if t <= t_kill]
    assert got == [m for m, _ in arrived][:n]  # an exact prefix of what the bus carried
    lost = arrived[n:]
    loss_s = t_kill - lost[0][1] if lost else 0.0
    print(
        f"\nrecorder SIGKILL: {n} of {len(arrived)} frames recovered, lost the last "
        f"{loss_s:.2f} s ({len(lost)} frames at 50 frames/s)"
    )
    assert loss_s <= 1.0
    seen.close()


def test_router_restart_mid_run_clients_reconnect_and_the_run_completes(spawn, tmp_path):
    fleet = "io-router"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    argv = ["-m", "railgrip.cli", "router", "--listen", endpoint]
    router = start_process(argv, tmp_path, "router1")
    try:
        router.wait_output("router listening on", timeout_s=STARTUP_S)
        wait_for_router(endpoint)
        kbf = spawn.railgrip("kbf", endpoint, "--fleet", fleet, "--instance", "k", tag="kbf")
        with Bus.open(BusOptions(connect=(endpoint,), instance="t")) as b:
            seen = Collector(b, creep_key(fleet, "*"))
            alive(b, fleet, "kbf", "k", kbf)
            # looping: frames keep coming, with contiguous seq, however long the clients
            # take to reconnect; stopped once estimates come again
            rp = spawn.railgrip(
                "replay",
                endpoint,
                str(DRY),
                "--rate",
                "6",
                "--loop",
                "--fleet",
                fleet,
                tag="replay",
            )
            wait_until(
                lambda: len(seen) >= 30,
                STARTUP_S,
                "estimates before the router restart",
                watch=[kbf, rp],
            )
            router.stop(signal.SIGKILL)
            n_down = len(seen)
            time.sleep(0.5)  # the outage
            router = start_process(argv, tmp_path, "router2")
            router.wait_output("router listening on", timeout_s=STARTUP_S)
            wait_until(
                lambda: len(seen) > n_down + 20,
                STARTUP_S,
                "estimates after the restart",
                watch=[kbf, rp],
            )
            assert rp.stop(signal.SIGTERM) == 128 + signal.SIGTERM, rp.stderr
            n = published(rp)  # frames 0..n - 1, some of them lost in the outage
            st = wait_until(
                lambda: (
                    (s := _stats_or_none(b, fleet))
                    and s.received + s.gaps == n  # every frame came or is counted as a gap
                    and s.published == s.received  # and each gave its estimate
                    and s
                ),
                10,
                "kbf to have processed the replay's last frame",
            )
            assert st.rejected == {}
            wait_until(lambda: seen.messages()[-1].sensor_seq == n - 1, 10, "its estimate")
            ests = seen.messages()
            seqs = [e.seq for e in ests]
            assert seqs[:n_down] == list(range(n_down))
            assert seqs == sorted(set(seqs)) and seqs[-1] == st.published - 1  # kbf never restarted
            print(
                f"\nrouter restart: {st.gaps} frames lost during the outage, "
                f"{len(ests) - n_down} estimates after it"
            )
            seen.close()
            b.close()
        assert kbf.stop(signal.SIGTERM) == 0
    finally:
        router.stop(signal.SIGTERM)


def _stats_or_none(b: Bus, fleet: str) -> ServiceStats | None:
    replies = b.get(stats_key(fleet, "kbf", "k"), 1.0)
    return decode(replies[0][1], ServiceStats) if replies else None
