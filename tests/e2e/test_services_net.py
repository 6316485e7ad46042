"""lsq and the aggregator as real processes over a real zenoh router on 127.0.0.1.

- replay -> kbf -> lsq (d(x) from the track store) -> aggregator on a simulated two-train run
  (operational sensor noise; one train dry then very low from 15 s, one dry; odometry offsets
  7 m and -4 m): the adhesion estimates equal the offline library on the same recording
  (1e-9), no seq gap on any stream, the picture queried over zenoh places the very low
  stretch, an alert is raised over it, the history file has every published update; the
  aggregator restarted keeps its picture;
- lsq killed (SIGKILL) mid-run and restarted with its state file: the estimates resume and
  are classified, synchronised, within 5 s of data;
- bad input over the bus: each is counted with its reason in the ServiceStats of lsq and of
  the aggregator, and later good messages are processed.

Each test uses its own fleet, so that the shared session router carries no cross-talk.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from railgrip.cli import main as railgrip_main
from railgrip.estimation import chain
from railgrip.estimation.kbf import estimate
from railgrip.io.bus import Bus, declare_publisher
from railgrip.io.codec import decode, encode
from railgrip.io.keys import adhesion_key, creep_key, liveliness_key, stats_key
from railgrip.io.recording import RecordingReader
from railgrip.physics.track import TrackSet
from railgrip.records import AdhesionEstimate, Alert, CreepEstimate, NetworkSegment, ServiceStats
from tests.conftest import STARTUP_S, Proc, wait_alive, wait_until
from tests.services.test_lsq import assert_same, bad_payloads

pytestmark = pytest.mark.e2e

#: train -> (route, irregularity seed, level option, odometry offset [m])
TRAINS = {
    "T1": ("ref", 2012, ["--step", "dry:vlow@15"], 7.0),
    "T2": ("alt", 7, ["--level", "dry"], -4.0),
}


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """Two simulated trains on two routes as MCAP recordings (fleet "sim"), each with its
    track file; operational sensor noise (1e-5, what the classifier was calibrated on)."""
    d = tmp_path_factory.mktemp("net")
    for train, (route, seed, level, offset) in TRAINS.items():
        rc = railgrip_main(
            [
                "simulate",
                *level,
                "--noise",
                "1e-5",
                "--noise-seed",
                str(seed),
                "--seed",
                str(seed),
                "--route",
                route,
                "--fleet",
                "sim",
                "--no-truth",
                "--train",
                train,
                "--odometry-offset",
                str(offset),
                "--out",
                str(d / f"{train}.mcap"),
                "--track-out",
                str(d / f"{train}.track.npz"),
            ]
        )
        assert rc == 0
    return d


def tracks_args(run_dir: Path) -> list[str]:
    return [a for t in TRAINS for a in ("--tracks", str(run_dir / f"{t}.track.npz"))]


def creep_of(run_dir: Path, train: str, fleet: str) -> list[CreepEstimate]:
    """What kbf publishes for a recording: the offline filter's estimates, framed."""
    with RecordingReader(run_dir / f"{train}.mcap") as r:
        frames = [m for _, _, m in r.messages(include_truth=False)]
    f = chain.operational_filter(100.0)
    X = estimate(f, np.concatenate([fr.y for fr in frames])[None])[0]
    return [
        CreepEstimate(
            fleet=fleet,
            train=train,
            seq=k,
            t0_ns=fr.t0_ns,
            rate_hz=fr.rate_hz,
            route=fr.route,
            direction=fr.direction,
            chainage_m=fr.chainage_m,
            speed_mps=fr.speed_mps,
            x=X[10 * k : 10 * k + 10],
            sensor_seq=fr.seq,
            origin_ns=0,
        )
        for k, fr in enumerate(frames)
    ]


def lookup(run_dir: Path):
    """d(x) from the track files of the run."""
    ts = TrackSet([TrackSet.load(run_dir / f"{t}.track.npz")[TRAINS[t][0]] for t in TRAINS])
    return lambda route, x: ts[route].d_at(x)


def offline(creep: list[CreepEstimate], run_dir: Path, state: dict | None = None):
    """The library on the same frames: chain.make_estimator with the track files."""
    est = chain.make_estimator(chain.load_classifier(), lookup(run_dir))
    if state is not None:
        est.restore_sync(state)
    return [r for m in creep if (r := est.push(m)) is not None]


class Collector:
    """Every sample on a key expression, decoded, in arrival order."""

    def __init__(self, bus: Bus, key_expr: str):
        self.items: list[tuple[str, object]] = []
        self._lock = threading.Lock()
        self.sub = bus.subscribe(key_expr, self._on)

    def _on(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.items.append((key, decode(payload)))

    def messages(self, key: str | None = None) -> list:
        with self._lock:
            return [m for k, m in self.items if key is None or k == key]

    def __len__(self) -> int:
        with self._lock:
            return len(self.items)

    def close(self) -> None:
        self.sub.undeclare()


def alive(bus: Bus, fleet: str, name: str, instance: str, proc: Proc) -> None:
    wait_alive(bus, liveliness_key(fleet, name, instance), proc)


def gone(bus: Bus, fleet: str, name: str, instance: str, timeout_s: float = 10.0) -> None:
    key = liveliness_key(fleet, name, instance)
    wait_until(lambda: not bus.alive(key, 1.0), timeout_s, f"{name}/{instance} gone")


def stats(bus: Bus, fleet: str, name: str, instance: str) -> ServiceStats:
    replies = bus.get(stats_key(fleet, name, instance), 2.0)
    assert replies, f"no stats from {name}/{instance}"
    return decode(replies[0][1], ServiceStats)


def n_rejected(bus: Bus, fleet: str, name: str, instance: str) -> int:
    """How many messages the service has rejected, for every reason."""
    return sum(stats(bus, fleet, name, instance).rejected.values())


def publisher(bus: Bus, key: str):
    pub = declare_publisher(bus.session, key, block=True)
    wait_until(lambda: pub.matching_status.matching, 10, f"a subscriber on {key}")
    return pub


def picture(bus: Bus, fleet: str, params: str = "") -> list[NetworkSegment]:
    sel = f"railgrip/{fleet}/network/**" + (f"?{params}" if params else "")
    return sorted((decode(p) for _, p in bus.get(sel, 5.0)), key=lambda s: (s.route, s.segment))


def without_seq(segs: list[NetworkSegment]) -> list[dict]:
    return [
        {f.name: getattr(s, f.name) for f in dataclasses.fields(s) if f.name != "seq"} for s in segs
    ]


# --------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------


def test_replay_kbf_lsq_aggregator_place_the_low_stretch_and_keep_the_picture(
    zenoh_router, bus, spawn, run_dir, tmp_path
):
    fleet = "net1"
    t_start = time.monotonic()
    tracks = tracks_args(run_dir)
    snap, hist = tmp_path / "picture.json", tmp_path / "history.jsonl"
    agg_args = [
        "--fleet",
        fleet,
        "--instance",
        "a1",
        *tracks,
        "--snapshot",
        str(snap),
        "--history",
        str(hist),
    ]
    adhesion = Collector(bus, f"railgrip/{fleet}/train/*/adhesion")
    network = Collector(bus, f"railgrip/{fleet}/network/**")
    alerts = Collector(bus, f"railgrip/{fleet}/alert/**")
    procs = {
        "trackstore": spawn.railgrip(
            "trackstore",
            zenoh_router,
            "--fleet",
            fleet,
            "--instance",
            "s1",
            *tracks,
            tag="trackstore",
        ),
        "kbf": spawn.railgrip("kbf", zenoh_router, "--fleet", fleet, "--instance", "k1", tag="kbf"),
        "lsq": spawn.railgrip("lsq", zenoh_router, "--fleet", fleet, "--instance", "l1", tag="lsq"),
        "aggregator": spawn.railgrip("aggregator", zenoh_router, *agg_args, tag="agg"),
    }
    agg = procs["aggregator"]
    for name, inst in (("trackstore", "s1"), ("kbf", "k1"), ("lsq", "l1"), ("aggregator", "a1")):
        alive(bus, fleet, name, inst, procs[name])
    t_up = time.monotonic()
    files = [str(run_dir / f"{t}.mcap") for t in TRAINS]
    rep = spawn.railgrip("replay", zenoh_router, *files, "--fast", "--fleet", fleet, tag="rep")
    assert rep.popen.wait(STARTUP_S) == 0, rep.stderr
    wait_until(lambda: len(adhesion) >= 100, 30, "100 adhesion estimates")
    wait_until(lambda: stats(bus, fleet, "aggregator", "a1").received >= 100, 10, "aggregated")
    t_done = time.monotonic()

    # the estimates equal the library on the same recording, in order, without a gap
    for train in ("T1", "T2"):
        got = adhesion.messages(adhesion_key(fleet, train))
        ref = offline(creep_of(run_dir, train, fleet), run_dir)
        assert len(got) == len(ref) == 50  # every 5th frame (0.5 s) once the window is full
        assert [m.seq for m in got] == list(range(50))
        for m, r in zip(got, ref, strict=True):
            assert_same(m, r, tol=1e-9)
    t1 = adhesion.messages(adhesion_key(fleet, "T1"))
    assert {m.adhesion_class for m in t1[-10:]} == {"vlow"}
    assert all(abs(m.features["sync_offset_m"] - TRAINS["T1"][3]) < 1.0 for m in t1[-10:])
    t2 = adhesion.messages(adhesion_key(fleet, "T2"))
    assert {m.adhesion_class for m in t2[-10:]} == {"good"}
    for name, inst in (("kbf", "k1"), ("lsq", "l1"), ("aggregator", "a1")):
        st = stats(bus, fleet, name, inst)
        assert st.gaps == 0 and st.rejected == {}, (name, st)
    assert stats(bus, fleet, "lsq", "l1").extra.get("track_unavailable", 0) <= 4

    # the picture over zenoh: very low from where T1 was at 15 s on, good before
    everything = picture(bus, fleet)
    assert {s.route for s in everything} == {"ref", "alt"}
    assert not [
        s
        for s in everything
        if s.route == "alt" and s.adhesion_class != "good" and s.confidence > 0
    ]
    segs = [s for s in everything if s.route == "ref"]
    bad = [s for s in segs if s.adhesion_class in ("low", "vlow")]
    good = [s for s in segs if s.adhesion_class == "good"]
    x_step = 50.0 + 20.0 * 15.0 + 9.3  # [m] T1's front wheelset when the level changed
    assert bad and good
    assert abs(min(s.from_m for s in bad) - x_step) <= 50.0
    assert max(s.to_m for s in good) <= x_step + 50.0
    assert all(s.from_m >= x_step - 50.0 for s in bad)  # nothing painted before it
    assert all("T1" in s.trains for s in bad)
    # a range query gives the same segments
    assert without_seq(picture(bus, fleet, "route=ref")) == without_seq(segs)
    some = picture(bus, fleet, "route=ref;from_m=300;to_m=500")
    assert without_seq(some) == without_seq([s for s in segs if s.to_m > 300 and s.from_m < 500])
    # an alert was raised over the stretch
    raised = [a for a in alerts.messages() if isinstance(a, Alert) and a.kind == "raised"]
    assert raised and abs(raised[0].from_m - x_step) <= 50.0
    assert sorted(a.alert_id for a in raised) == sorted({a.alert_id for a in alerts.messages()})
    # the last published state of every segment is the queried picture; the history has all
    wait_until(
        lambda: hist.exists() and len(hist.read_text().splitlines()) == len(network) + len(alerts),
        5,
        "the history written",
    )
    last = {(m.route, m.segment): m for m in network.messages()}
    assert last.keys() == {(s.route, s.segment) for s in everything}
    lines = [json.loads(x) for x in hist.read_text().splitlines()]
    assert [x["segment"] for x in lines if x["schema"] == NetworkSegment.SCHEMA] == [
        m.segment for m in network.messages()
    ]
    assert [x["alert_id"] for x in lines if x["schema"] == Alert.SCHEMA] == [
        m.alert_id for m in alerts.messages()
    ]

    # the aggregator restarted: the picture is intact
    assert agg.stop(signal.SIGTERM) == 0
    gone(bus, fleet, "aggregator", "a1")
    t_restart = time.monotonic()
    agg2 = spawn.railgrip("aggregator", zenoh_router, *agg_args, tag="agg2")
    alive(bus, fleet, "aggregator", "a1", agg2)
    assert without_seq(picture(bus, fleet)) == without_seq(everything)
    print(
        f"\npipeline: services up {t_up - t_start:.1f} s, replay to the last aggregated "
        f"estimate {t_done - t_up:.1f} s, aggregator restart {time.monotonic() - t_restart:.1f} s"
    )
    for c in (adhesion, network, alerts):
        c.close()


# --------------------------------------------------------------------------------------
# Faults
# --------------------------------------------------------------------------------------


def test_lsq_killed_and_restarted_resumes_synchronised_within_5_s_of_data(
    zenoh_router, bus, spawn, run_dir, tmp_path
):
    fleet = "net2"
    state = tmp_path / "lsq.json"
    args = [
        "--fleet",
        fleet,
        "--instance",
        "l1",
        *tracks_args(run_dir),
        "--state",
        str(state),
        "--state-interval",
        "0.2",
    ]
    creep = creep_of(run_dir, "T1", fleet)
    key = creep_key(fleet, "T1")
    adhesion = Collector(bus, adhesion_key(fleet, "T1"))
    first = spawn.railgrip("lsq", zenoh_router, *args, tag="lsq1")
    alive(bus, fleet, "lsq", "l1", first)
    pub = publisher(bus, key)
    for m in creep[:150]:
        pub.put(encode(m))
    wait_until(lambda: len(adhesion) == 20, 20, "20 estimates before the kill")

    # the state the tick writes once the 150 frames are processed (what the library holds)
    est = chain.make_estimator(chain.load_classifier(), lookup(run_dir))
    for m in creep[:150]:
        est.push(m)
    want = est.sync_state()

    def saved():
        try:
            rows = [r for r in json.loads(state.read_text())["trains"] if r["train"] == "T1"]
        except (OSError, ValueError):
            return None
        fine = rows[0]["sync"]["fine"] if rows else None
        return (
            fine
            and len(fine["hist"]) == len(want["fine"]["hist"])
            and abs(fine["a"] - want["fine"]["a"]) < 1e-9
            and rows
        )

    rows = wait_until(saved, 10, "the state file with T1's synchronisation")
    first.popen.kill()  # SIGKILL: no on_stop, only what the tick wrote
    first.popen.wait(10)
    gone(bus, fleet, "lsq", "l1")
    t_kill = time.monotonic()
    second = spawn.railgrip("lsq", zenoh_router, *args, tag="lsq2")
    alive(bus, fleet, "lsq", "l1", second)
    wait_until(lambda: pub.matching_status.matching, 10, "the new lsq subscribed")
    t_back = time.monotonic()
    for m in creep[160:]:  # 150..159 were lost while lsq was down
        pub.put(encode(m))
    ref = offline(creep[160:], run_dir, rows[0]["sync"])  # the library, from the same state
    wait_until(lambda: len(adhesion) == 20 + len(ref), 20, "the estimates after the restart")
    after = adhesion.messages()[20:]
    assert after[0].seq == 0
    dt = (after[0].t_ns - creep[160].t0_ns) / 1e9
    assert dt <= 5.0  # the first window after the restart, already synchronised:
    assert after[0].adhesion_class == "vlow" and after[0].confidence > 0.9
    assert abs(after[0].features["sync_offset_m"] - TRAINS["T1"][3]) < 1.0
    # and exactly the library restarted from the same state
    assert len(ref) == len(after) == 19  # every 5th frame from the 50th on
    for m, r in zip(after, ref, strict=True):
        assert_same(m, r, tol=1e-9)
    st = stats(bus, fleet, "lsq", "l1")
    assert st.extra["sync_restored"] == 1 and st.rejected == {}
    print(
        f"\nlsq restart: {t_back - t_kill:.1f} s from kill to subscribed, first estimate "
        f"classified after {dt:.2f} s of data"
    )
    pub.undeclare()
    adhesion.close()


# --------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------


def test_bad_input_is_counted_by_reason_in_lsq_and_aggregator_and_later_input_processed(
    zenoh_router, bus, spawn, run_dir
):
    fleet = "net3"
    tracks = tracks_args(run_dir)
    creep = creep_of(run_dir, "T2", fleet)
    adhesion = Collector(bus, adhesion_key(fleet, "T2"))
    lsq_proc = spawn.railgrip(
        "lsq",
        zenoh_router,
        "--fleet",
        fleet,
        "--instance",
        "l1",
        *tracks,
        "--stats-interval",
        "0.5",
        tag="lsq",
    )
    agg = spawn.railgrip(
        "aggregator",
        zenoh_router,
        "--fleet",
        fleet,
        "--instance",
        "a1",
        *tracks,
        "--stats-interval",
        "0.5",
        tag="agg",
    )
    alive(bus, fleet, "lsq", "l1", lsq_proc)
    alive(bus, fleet, "aggregator", "a1", agg)
    cpub = publisher(bus, creep_key(fleet, "T2"))
    for m in creep[:60]:
        cpub.put(encode(m))
    for payload in bad_payloads(creep[60]).values():
        cpub.put(payload)
    cpub.put(encode(creep[59]))  # duplicate
    cpub.put(encode(creep[30]))  # out of order
    for m in creep[60:100] + creep[103:]:  # a gap of 3
        cpub.put(encode(m))
    # one estimate every 5th good frame from the 50th on (the 5 s window; 247 frames from
    # there, the gap included)
    wait_until(lambda: len(adhesion) == 50, 20, "the estimates of the good frames")
    wait_until(lambda: stats(bus, fleet, "aggregator", "a1").received == 50, 10, "aggregated")
    got = adhesion.messages()
    assert [m.seq for m in got] == list(range(50))
    assert got[-1].adhesion_class == "good"
    # the aggregator: bad payloads directly on an adhesion key, then good ones
    est = got[-1]
    apub = publisher(bus, adhesion_key(fleet, "X"))
    x = [dataclasses.replace(est, train="X", seq=k) for k in range(4)]
    apub.put(encode(x[0]))
    apub.put(encode(x[0]))  # duplicate
    apub.put(b"\x93not a map")
    apub.put(encode(dataclasses.replace(x[1], route="nowhere")))  # unknown route
    apub.put(encode(x[3]))  # a gap of 1: seq 2 never came
    wait_until(lambda: stats(bus, fleet, "aggregator", "a1").received == 55, 10, "bad ones")
    # a message is counted received on arrival, rejected once the worker has read it
    wait_until(lambda: n_rejected(bus, fleet, "aggregator", "a1") >= 3, 10, "rejected")
    wait_until(lambda: n_rejected(bus, fleet, "lsq", "l1") >= 8, 10, "lsq's rejected")
    lsq_st = stats(bus, fleet, "lsq", "l1")
    assert lsq_st.rejected == {
        "malformed": 1,
        "schema_version": 1,
        "missing_field": 1,
        "non_finite": 1,
        "bad_value": 1,
        "wrong_type": 1,
        "duplicate": 1,
        "out_of_order": 1,
    }
    assert lsq_st.gaps == 3 and lsq_st.extra["gaps_marked"] == 1
    agg_st = stats(bus, fleet, "aggregator", "a1")
    assert agg_st.rejected == {"malformed": 1, "unknown_route": 1, "duplicate": 1}
    assert agg_st.gaps == 1
    # the good ones went into the picture: X's two estimates beside T2's
    segs = picture(bus, fleet)
    assert segs and {s.route for s in segs} == {"alt"}
    assert {t for s in segs for t in s.trains} == {"T2", "X"}
    for pub in (cpub, apub):
        pub.undeclare()
    adhesion.close()
    assert isinstance(est, AdhesionEstimate)


@pytest.mark.e2e
def test_the_shipped_step_recording_through_the_default_pipeline(zenoh_router, bus, spawn):
    """recordings/step_full.mcap (dry, very low from 15 s, 5 m odometry offset, 0.5 % scale
    error) replayed through trackstore, kbf, lsq and aggregator started as `railgrip up`
    starts them (no arguments: the track store and the aggregator read recordings/): the
    adhesion estimates equal the library on the same recording, and the picture places the
    very low adhesion where the train was at 15 s."""

    rec = Path(__file__).resolve().parents[2] / "recordings"
    fleet, train = "ref1", "ref-step"
    adhesion = Collector(bus, f"railgrip/{fleet}/train/*/adhesion")
    procs = {
        name: spawn.railgrip(name, zenoh_router, "--fleet", fleet, "--instance", "i1", tag=name)
        for name in ("trackstore", "kbf", "lsq", "aggregator")
    }
    for name, proc in procs.items():
        alive(bus, fleet, name, "i1", proc)
    rep = spawn.railgrip(
        "replay", zenoh_router, str(rec / "step_full.mcap"), "--fast", "--fleet", fleet, tag="rep"
    )
    assert rep.popen.wait(STARTUP_S) == 0, rep.stderr
    with RecordingReader(rec / "step_full.mcap") as r:
        n_frames = sum(1 for _ in r.messages(include_truth=False))
    ts = TrackSet.load(rec / "step_full.track.npz")
    creep = creep_of(rec.parent / "recordings", "step_full", fleet)
    creep = [dataclasses.replace(c, train=train) for c in creep]
    est = chain.make_estimator(chain.load_classifier(), lambda route, x: ts[route].d_at(x))
    ref = [r for m in creep if (r := est.push(m)) is not None]
    wait_until(lambda: len(adhesion) >= len(ref), 60, f"{len(ref)} adhesion estimates")
    got = adhesion.messages(adhesion_key(fleet, train))
    assert n_frames == 300 and len(got) == len(ref)
    for m, r in zip(got, ref, strict=True):
        assert_same(m, r, tol=1e-9)
    wait_until(lambda: stats(bus, fleet, "aggregator", "i1").received >= len(ref), 10, "all in")
    segs = [s for s in picture(bus, fleet) if s.route == "ref"]
    bad = [s for s in segs if s.adhesion_class in ("low", "vlow")]
    x_step = 50.0 + 20.0 * 15.0 + 9.3  # [m] front wheelset at the step (true chainage)
    assert bad, [(s.from_m, s.adhesion_class) for s in segs]
    assert abs(min(s.from_m for s in bad) - x_step) <= 50.0
    before = [s.adhesion_class for s in segs if s.to_m <= x_step - 50.0]
    # nothing low before the step; the first ~12 s (sync acquisition + window) are unknown
    assert "good" in before and set(before) <= {"good", "unknown"}, before
    adhesion.close()
