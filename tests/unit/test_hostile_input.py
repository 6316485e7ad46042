"""Hostile input, in memory: every size a message can state is bounded, sequence and time
guards recover, counters saturate, state per train is bounded and evicted.

The same attacks over real processes: tests/e2e/test_hostile.py.
"""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
from railgrip.services.common import (
    EPOCH_FRAMES,
    MAX_SEQ_JUMP,
    TIME_SLACK_S,
    Engine,
    SeqTracker,
)

from railgrip import records
from railgrip.errors import MessageError
from railgrip.io import codec, keys
from railgrip.records import (
    ID_MAX_LEN,
    INT_MAX,
    MAX_FRAME_SAMPLES,
    MAX_ITEMS,
    AdhesionEstimate,
    SensorFrame,
    ServiceStats,
)


def sensor(n: int = 10, **kw) -> SensorFrame:
    base = dict(
        fleet="f",
        train="T1",
        seq=0,
        t0_ns=0,
        rate_hz=100.0,
        route="r",
        direction=1,
        chainage_m=np.arange(n) * 0.2,
        speed_mps=np.full(n, 20.0),
        y=np.zeros((n, 14)),
        vehicle="mk3",
    )
    base.update(kw)
    return SensorFrame(**base)


def adhesion(**kw) -> AdhesionEstimate:
    base = dict(
        fleet="f",
        train="T1",
        seq=0,
        route="r",
        direction=1,
        t_ns=10**9,
        window_s=5.0,
        from_m=0.0,
        to_m=100.0,
        speed_mps=20.0,
        adhesion_class="good",
        mu_estimate=0.2,
        confidence=0.9,
        features={},
    )
    base.update(kw)
    return AdhesionEstimate(**base)


def reason(fn, *a, **kw) -> str:
    with pytest.raises(MessageError) as info:
        fn(*a, **kw)
    return info.value.reason


# -- ids: one rule for records and keys ------------------------------------------------------


@pytest.mark.parametrize(
    "bad", ["x" * (ID_MAX_LEN + 1), "a b", "ü", "@admin", "a,b", "a=b", "", "a/b", "a*"]
)
def test_one_id_rule_for_records_and_keys(bad):
    assert reason(sensor, train=bad) == "bad_value"
    assert reason(keys.sensors_key, "f", bad) == "bad_key"
    assert records.ID_RE.fullmatch(bad) is None


def test_longest_id_and_alert_ids_pass():
    longest = "T" * ID_MAX_LEN
    assert sensor(train=longest).train == longest
    assert keys.sensors_key("f", longest).split("/")[3] == longest
    assert records.ID_RE.fullmatch("route-1.a:17+x")


# -- sizes ------------------------------------------------------------------------------------


def test_integers_fit_a_signed_word():
    assert sensor(seq=INT_MAX).seq == INT_MAX
    assert reason(sensor, seq=INT_MAX + 1) == "bad_value"
    assert reason(sensor, t0_ns=2**64) == "bad_value"
    stats = dict(fleet="f", service="s", instance="i", seq=0, t_ns=0, uptime_s=0.0)
    stats.update(received=0, published=0)
    assert reason(ServiceStats, **stats, rejected={"x": 2**64}) == "bad_value"
    assert reason(ServiceStats, **{**stats, "received": 2**63}) == "bad_value"


@pytest.mark.parametrize("rate", [1e-300, 0.5, 500.1, 1e6, 1e9])
def test_rate_outside_its_declared_range(rate):
    assert reason(sensor, rate_hz=rate) == "bad_value"


def test_rate_ends_of_the_range():
    lo, hi = records.RATE_HZ_RANGE
    assert sensor(rate_hz=lo).rate_hz == lo and sensor(rate_hz=hi).rate_hz == hi


def test_frame_samples_and_window_bounded():
    assert sensor(n=MAX_FRAME_SAMPLES).n == MAX_FRAME_SAMPLES
    assert reason(sensor, n=MAX_FRAME_SAMPLES + 1) == "bad_shape"
    assert reason(adhesion, window_s=records.MAX_WINDOW_S * 2) == "bad_value"


def test_maps_lists_and_strings_bounded():
    many = {f"k{i}": 1.0 for i in range(MAX_ITEMS + 1)}
    assert reason(adhesion, features=many) == "bad_shape"
    assert reason(adhesion, features={"k" * (records.MAX_TEXT_LEN + 1): 1.0}) == "bad_value"
    assert reason(sensor, vehicle="v" * (records.MAX_TEXT_LEN + 1)) == "bad_value"


def test_payload_above_the_bound_refused_unread(monkeypatch):
    payload = codec.encode(sensor())
    monkeypatch.setattr(codec, "MAX_PAYLOAD_BYTES", len(payload) - 1)
    assert reason(codec.decode, payload) == "too_large"
    monkeypatch.setattr(codec, "MAX_PAYLOAD_BYTES", len(payload))
    assert codec.decode(payload) == sensor()


def test_huge_wire_integers_are_bad_values_not_crashes():
    d = msgpack.unpackb(codec.encode(sensor()), raw=False)
    d["seq"] = 2**64 - 1  # msgpack's largest
    assert reason(codec.decode, msgpack.packb(d)) == "bad_value"


# -- sequence and time guards that recover ---------------------------------------------------

FRAME_NS = 100_000_000  # a 10-sample frame at 100 Hz


def kinds(tracker, seqs, times=None, key="k"):
    times = times or [s * FRAME_NS for s in seqs]
    return [tracker.check(key, s, t, 0, FRAME_NS).kind for s, t in zip(seqs, times, strict=True)]


def test_one_far_seq_is_rejected_and_the_stream_goes_on():
    t = SeqTracker()
    kinds(t, range(10))
    assert t.check("k", 2**63 - 1, 10 * FRAME_NS, 0, FRAME_NS).kind == "seq_jump"
    assert kinds(t, range(10, 20)) == ["ok"] * 10  # not one genuine frame lost
    assert t.last("k") == 19


def test_a_real_counter_jump_is_a_new_epoch_after_epoch_frames():
    t = SeqTracker()
    kinds(t, range(5))
    far = [5 + 10**6 + i for i in range(EPOCH_FRAMES + 1)]
    got = kinds(t, far, [(5 + i) * FRAME_NS for i in range(len(far))])
    assert got == ["seq_jump"] * (EPOCH_FRAMES - 1) + ["epoch", "ok"]


def test_a_counter_that_steps_back_goes_on_after_epoch_frames():
    t = SeqTracker()
    kinds(t, range(100))
    got = kinds(t, [50, 51, 52, 53], [(100 + i) * FRAME_NS for i in range(4)])
    assert got == ["out_of_order"] * (EPOCH_FRAMES - 1) + ["epoch", "ok"]


def test_forged_consecutive_frames_cost_the_genuine_stream_epoch_frames_at_most():
    t = SeqTracker()
    kinds(t, range(10))
    forged = [2**62 + i for i in range(EPOCH_FRAMES)]
    assert kinds(t, forged, [10 * FRAME_NS] * EPOCH_FRAMES)[-1] == "epoch"  # took the stream
    genuine = kinds(t, range(10, 20))
    assert genuine[: EPOCH_FRAMES - 1] == ["out_of_order"] * (EPOCH_FRAMES - 1)
    assert genuine[EPOCH_FRAMES - 1 :] == ["epoch"] + ["ok"] * (10 - EPOCH_FRAMES)


def test_a_time_far_ahead_is_a_time_jump_and_the_stream_goes_on():
    t = SeqTracker()
    kinds(t, range(10))
    assert t.check("k", 10, 2**62, 0, FRAME_NS).kind == "time_jump"
    assert kinds(t, range(10, 15)) == ["ok"] * 5
    # a gap of frames moves time with it: allowed, whatever the slack
    n = MAX_SEQ_JUMP
    assert t.check("k", 15 + n, (15 + n) * FRAME_NS, 0, FRAME_NS).kind == "gap"


def test_time_may_run_ahead_with_the_receivers_clock():
    t = SeqTracker()
    t.check("k", 0, 0, 0, FRAME_NS)
    ahead = int((TIME_SLACK_S + 10) * 1e9)
    assert t.check("k", 1, ahead, 0, FRAME_NS).kind == "time_jump"
    assert t.check("k", 1, ahead, int(1e9), FRAME_NS).kind == "ok"  # 1 s later, 100x allowed


def test_streams_beyond_the_bound_go_least_recent_first():
    t = SeqTracker(max_streams=2)
    for k in ("a", "b", "a", "c"):
        t.check(k, 0 if t.last(k) is None else t.last(k) + 1)
    assert t.over() and t.oldest()[0] == "b"


# -- the engine: counters saturate, panics are counted, streams evicted ------------------------


class Panic(BaseException):
    """What zenoh's PanicException is: a BaseException that is not an exit request."""


def engine(step=None, **kw):
    published = []
    e = Engine(
        "t",
        "f",
        "0",
        step=step or (lambda s, m: (s, [(keys.creep_key(m.fleet, m.train), b"x")])),
        state=kw.pop("state", None),
        publish=kw.pop("publish", lambda k, d: published.append(k)),
        decoder=lambda k, p: codec.decode(p),
        **kw,
    )
    return e, published


def feed(e, frame):
    e.feed(keys.sensors_key(frame.fleet, frame.train), codec.encode(frame))


def test_gap_counter_cannot_overflow_and_stats_encode():
    e, out = engine()
    feed(e, sensor(seq=0))
    feed(e, sensor(seq=INT_MAX, t0_ns=FRAME_NS))  # the frame of the issue: rejected
    assert e.rejected["seq_jump"] == 1 and e.gaps == 0
    e.gaps = INT_MAX - 1  # as after years of gaps
    feed(e, sensor(seq=5, t0_ns=5 * FRAME_NS))
    stats = e.snapshot()
    assert stats.gaps == INT_MAX and len(out) == 2
    assert codec.decode(codec.encode(stats)) == stats


def test_a_panic_in_step_or_put_is_counted_and_the_service_goes_on():
    calls = []

    def step(s, m):
        calls.append(m.seq)
        if m.seq == 1:
            raise Panic("zenoh panicked")
        return s, [(keys.creep_key(m.fleet, m.train), b"x")]

    e, out = engine(step)
    for i in range(3):
        feed(e, sensor(seq=i, t0_ns=i * FRAME_NS))
    assert calls == [0, 1, 2] and e.rejected["internal_error"] == 1 and len(out) == 2

    def publish(key, data):
        raise Panic("key too long")

    e, _ = engine(publish=publish)
    feed(e, sensor())
    feed(e, sensor(seq=1))
    assert e.extra["publish_failed"] == 2

    def interrupt(s, m):
        raise KeyboardInterrupt

    e, _ = engine(interrupt)
    with pytest.raises(KeyboardInterrupt):
        feed(e, sensor())


def test_a_decoder_bug_is_an_internal_error_not_a_dead_worker():
    e, _ = engine()
    e._decoder = lambda k, p: 1 / 0
    e.feed("k", b"")
    assert e.rejected["internal_error"] == 1


def test_streams_are_evicted_least_recent_first_and_when_idle():
    now = [0]
    gone = []
    e, _ = engine(
        evict=lambda s, k: gone.append(k.split("/")[3]),
        max_streams=2,
        idle_s=10.0,
        mono_ns=lambda: now[0],
    )
    for name in ("A", "B", "A", "C"):
        feed(e, sensor(train=name, seq=e.seq.last(keys.sensors_key("f", name)) or 0))
    assert gone == ["B"] and e.snapshot().extra["streams"] == 2
    now[0] = int(11e9)
    feed(e, sensor(train="D"))
    assert gone == ["B", "A", "C"] and e.extra["evicted"] == 3
    assert e.snapshot().extra["streams"] == 1


def test_an_evicted_train_estimator_is_freed_at_once_not_by_the_cycle_collector():
    """lsq's state stays at its bound only if an evicted train's estimator is freed when it is
    dropped: one held in a reference cycle waits for a full collection (over the pipeline
    lsq grew by 210 MB where its 1000 trains hold 127 MB)."""
    import gc
    import weakref

    from railgrip.estimation import chain
    from railgrip.physics.track import Track, TrackSet
    from railgrip.stages import adhesion, creep

    d = np.random.default_rng(0).normal(0.0, 1.5e-3, 8001)  # Table 3 full-scale std
    lookup = TrackSet([Track(route="r", x0_m=-1000.0, dx_m=0.25, d_m=d, meta={})])
    stage = adhesion.AdhesionStage.of(chain.load_classifier("with_track"), lookup)
    rng = np.random.default_rng(1)
    est = creep.step(creep.CreepStage(), sensor(y=rng.normal(0.0, 1e-3, (10, 14))))[1]
    gc.collect()
    gc.disable()
    try:
        adhesion.step(stage, est)
        estimator = weakref.ref(stage.trains[("f", "T1")].estimator)
        assert estimator()._d_of_x is not None  # started: the closure over the track exists
        stage.forget("f", "T1")
        assert estimator() is None
    finally:
        gc.enable()


# -- a batch keeps its good frames ----------------------------------------------------------


def test_a_bad_frame_in_a_kbf_batch_costs_that_frame_alone(monkeypatch):
    from railgrip.estimation import chain
    from railgrip.stages import creep

    real = chain.operational_filter

    def filter_for(rate_hz, sensors="ideal"):
        if rate_hz == 250.0:
            raise np.linalg.LinAlgError("Riccati solve failed")  # as rate 1e-300 did
        return real(rate_hz, sensors)

    monkeypatch.setattr(chain, "operational_filter", filter_for)
    rng = np.random.default_rng(1)
    frames = []
    for seq in range(3):
        for k in range(10):
            y = rng.normal(0.0, 1e-3, (10, 14))
            rate = 250.0 if k % 10 == 3 else 100.0  # one train in ten is bad
            frames.append(sensor(train=f"T{k}", seq=seq, t0_ns=seq * FRAME_NS, y=y, rate_hz=rate))
    errors = []
    batch = creep.filter_frames(creep.CreepStage(), frames, lambda i, exc: errors.append(i))
    alone = creep.CreepStage()
    one_by_one = []
    for fr in frames:
        try:
            one_by_one.append(creep.step(alone, fr)[1])
        except MessageError:
            pass
    assert sorted(errors) == [i for i, fr in enumerate(frames) if fr.rate_hz == 250.0]
    assert len(batch) == len(one_by_one) == 27
    for a, b in zip(batch, one_by_one, strict=True):  # the batched kernel: to rounding
        assert (a.train, a.seq, a.sensor_seq) == (b.train, b.seq, b.sensor_seq)
        np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-9 * np.abs(b.x).max())


# -- the fleet clock: no sender outranks the future -------------------------------------------


def test_fleet_clock_refuses_the_far_future_and_clamps_the_near():
    from railgrip.fleet import clock as fc

    c = fc.FleetClock()
    for i in range(5):  # two genuine trains, 0.5 s apart, in real time
        for name in ("G1", "G2"):
            assert c.admit(name, 100.0 + 0.5 * i, 1000.0 + 0.5 * i) == 100.0 + 0.5 * i
    now = c.now(1002.0)
    assert now == pytest.approx(102.0)
    assert reason(c.admit, "X", 2**62 / 1e9, 1002.0) == "future_time"
    assert "X" not in c.trains
    assert c.admit("Y", now + 600.0, 1002.0) == pytest.approx(now + fc.SLACK_S)
    assert c.counts["clamped"] == 1
    assert c.admit("Z", now - 30.0, 1002.0) == now - 30.0  # behind: as it is
    assert c.expire(1002.0 + fc.IDLE_S + 1.0) == 4 and not c.trains


def test_fleet_clock_follows_a_fast_replay():
    from railgrip.fleet import clock as fc

    c = fc.FleetClock()
    for i in range(200):  # 8x real time: 0.5 s of stream every 1/16 s of wall clock
        t = 0.5 * i
        assert c.admit("G", t, i / 16.0) == t
    assert c.counts["clamped"] == 0


def test_forged_future_passes_leave_the_picture_as_it_was():
    from railgrip.fleet import clock as fc
    from railgrip.stages import picture

    def run(forge: bool):
        st = picture.PictureStage.of({"r": 2000.0}, fleet="f")
        st.clock = fc.FleetClock()
        refused = 0
        for i in range(60):
            t_ns = int((100 + 0.5 * i) * 1e9)
            x0 = 10.0 * i
            est = adhesion(t_ns=t_ns, seq=i, from_m=x0, to_m=x0 + 100.0, adhesion_class="vlow")
            est = dataclasses.replace(est, mu_estimate=0.03)
            picture.step(st, est, wall_ns=int((1000 + 0.5 * i) * 1e9))
            if forge and i >= 1:  # once the genuine train has been heard
                fake = dataclasses.replace(
                    est, train="F", t_ns=2**62 + i, adhesion_class="good", mu_estimate=0.3
                )
                try:
                    picture.step(st, fake, wall_ns=int((1000 + 0.5 * i) * 1e9))
                except MessageError as exc:
                    refused += exc.reason == "future_time"
        return st.picture.segments("r"), refused

    genuine, _ = run(False)
    attacked, refused = run(True)
    assert refused == 59 and [s.adhesion_class for s in genuine]
    assert attacked == genuine


def test_a_segment_names_the_latest_trains_only():
    from railgrip.fleet.network import MAX_SEGMENT_TRAINS, operational_picture

    pic = operational_picture({"r": 1000.0}, fleet="f")
    for i in range(3 * MAX_SEGMENT_TRAINS):
        pic.observe(adhesion(train=f"T{i}", t_ns=int(i * 1e9), from_m=0.0, to_m=50.0))
    s = pic._segs["r"][0]
    assert s.trains == [f"T{i}" for i in range(2 * MAX_SEGMENT_TRAINS, 3 * MAX_SEGMENT_TRAINS)]
    assert s.n_passes == 3 * MAX_SEGMENT_TRAINS


# -- track data: validated, refreshed ---------------------------------------------------------


def chunk_reply(d, route="r", key=None, x0=0.0, dx=0.25):
    from railgrip.io.trackclient import Reply
    from railgrip.records import TrackChunk

    msg = TrackChunk.sealed(route=route, x0_m=x0, dx_m=dx, d_m=np.asarray(d, float), source="t")
    return Reply(key or keys.track_key("f", route), codec.encode(msg))


def track_d(seed=0, n=8001):
    return np.random.default_rng(seed).normal(0.0, 1.5e-3, n)  # Table 3 full scale std


def test_flat_huge_or_misplaced_track_replies_are_refused():
    from railgrip.errors import TrackError
    from railgrip.io.trackclient import TrackClient

    cases = [
        (chunk_reply(np.zeros(8001)), "flat irregularity"),
        (chunk_reply(np.full(8001, 0.2)), "irregularity of 0.2 m"),
        (chunk_reply(track_d(), x0=50_000.0), "asked for 0..2000 m"),
        (chunk_reply(track_d(), key="railgrip/f/track/other"), "came on"),
    ]
    for reply, text in cases:
        client = TrackClient(lambda s, t, r=reply: [r], "f")
        with pytest.raises(TrackError, match=text):
            client.lookup("r", np.array([100.0]))
        assert client.invalid == 1


def test_disagreeing_track_replies_are_refused_and_the_good_one_taken_alone():
    from railgrip.errors import TrackError
    from railgrip.io.trackclient import TrackClient

    genuine, forged = chunk_reply(track_d(0)), chunk_reply(track_d(1))
    client = TrackClient(lambda s, t: [genuine, forged], "f")
    with pytest.raises(TrackError, match="track_conflict"):
        client.lookup("r", np.array([100.0]))
    alone = TrackClient(lambda s, t: [genuine, chunk_reply(np.zeros(8001))], "f")
    assert alone.lookup("r", np.array([0.25]))[0] == track_d(0)[1]


def test_a_chunk_whose_samples_fail_its_checksum_is_refused_counted_and_not_cached():
    from railgrip.errors import TrackError
    from railgrip.io.trackclient import Reply, TrackClient

    genuine = chunk_reply(track_d(0))
    wire = msgpack.unpackb(genuine.payload)
    d = np.frombuffer(wire["d_m"]["data"], "<f8").copy()
    d[1000] += 1e-4  # one sample changed on the way (0.1 mm, a plausible irregularity)
    wire["d_m"]["data"] = d.tobytes()
    tampered = Reply(genuine.key, msgpack.packb(wire, use_bin_type=True))
    served = [tampered]
    client = TrackClient(lambda s, t: list(served), "f", clock=lambda: 0.0, retry_s=0.0)
    with pytest.raises(TrackError, match="checksum mismatch"):
        client.lookup("r", np.array([250.0]))
    assert client.invalid == 1 and client.cached == [] and client.version("r") is None
    assert client.counts() == {
        "track_queries": 1.0,
        "track_invalid": 1.0,
        "track_conflicts": 0.0,
        "track_refreshed": 0.0,
    }
    served[:] = [genuine]  # the genuine reply is taken on the next ask
    assert client.lookup("r", np.array([250.0]))[0] == track_d(0)[1000]
    assert client.invalid == 1 and len(client.cached) == 1


def test_a_route_is_fetched_again_when_the_store_version_changes_only():
    from railgrip.io.trackclient import TrackClient

    now = [0.0]
    served = [chunk_reply(track_d(0))]
    client = TrackClient(lambda s, t: list(served), "f", clock=lambda: now[0], refresh_s=30.0)
    client.fetch("r", 0.0, 10.0)
    assert client.cached_lookup("r", np.array([0.25]))[0] == track_d(0)[1]
    now[0] = 31.0  # a version check, the same version: nothing fetched again
    client.fetch("r", 0.0, 10.0)
    assert client.queries == 2 and client.refreshed == 0
    served[:] = [chunk_reply(track_d(2))]  # the store's data changed
    now[0] = 60.0  # before the next check the cache is used as it is
    client.fetch("r", 0.0, 10.0)
    assert client.cached_lookup("r", np.array([0.25]))[0] == track_d(0)[1] and client.queries == 2
    now[0] = 62.0  # the check sees the new version: the route is dropped and fetched again
    client.fetch("r", 0.0, 10.0)
    assert client.cached_lookup("r", np.array([0.25]))[0] == track_d(2)[1]
    assert client.refreshed == 1 and client.queries == 4
    served[:] = []  # the store went away: the cached chunk stays
    now[0] = 100.0
    client.fetch("r", 0.0, 10.0)
    assert client.cached_lookup("r", np.array([0.25]))[0] == track_d(2)[1]
    assert client.refreshed == 1 and client.queries == 5


# -- scenario and pipeline files --------------------------------------------------------------

BINARY = bytes(range(256)) * 4


def test_a_binary_scenario_or_pipeline_is_a_one_line_error(tmp_path, capsys):
    from railgrip.cli import main

    binary = tmp_path / "b.toml"
    binary.write_bytes(BINARY)
    for argv in (
        ["up", str(binary), "--dry-run"],
        ["fleet", "simulate", str(binary), "--out", str(tmp_path / "o")],
    ):
        assert main(argv) == 2
        out, err = capsys.readouterr()
        assert err.count("\n") == 1 and "not UTF-8 text" in err, err
        assert "Traceback" not in out + err


def scenario_text(**over) -> str:
    doc = {
        "duration_s": "60.0",
        "route": '[[route]]\nid = "r"\nlength_m = 2000.0\n',
        "train": '[[train]]\nid = "T1"\nroute = "r"\nspeed_mps = 20.0\n',
    }
    doc.update(over)
    return f"duration_s = {doc['duration_s']}\n{doc['route']}{doc['train']}"


@pytest.mark.parametrize(
    "over, text",
    [
        ({"route": '[[route]]\nid = "r"\nlength_m = 1e9\n'}, "must be 500..500000 m"),
        ({"duration_s": "1e9"}, "at most 86400 s"),
        ({"train": '[[train]]\nid = "T 1"\nroute = "r"\nspeed_mps = 20.0\n'}, "key-safe id"),
        (
            {
                "train": "".join(
                    f'[[train]]\nid = "T{i}"\nroute = "r"\nspeed_mps = 20.0\n' for i in range(1001)
                )
            },
            "1001 trains; a scenario has at most 1000",
        ),
    ],
)
def test_scenario_limits(over, text):
    from railgrip.errors import ConfigError
    from railgrip.fleet import scenario

    scenario.loads(scenario_text())  # the base is good
    with pytest.raises(ConfigError, match=text):
        scenario.loads(scenario_text(**over))


def test_pipeline_limits(tmp_path):
    from railgrip.errors import ConfigError
    from railgrip.orchestrate.launch import MAX_WORKERS, load_pipeline

    p = tmp_path / "p.toml"
    p.write_text(f'[[service]]\nname = "kbf"\nworkers = {MAX_WORKERS + 1}\n')
    with pytest.raises(ConfigError, match=f"workers must be an integer 1..{MAX_WORKERS}"):
        load_pipeline(p)
    p.write_text('[[service]]\nname = "kbf"\n' * 65)
    with pytest.raises(ConfigError, match="65 services; a pipeline has at most 64"):
        load_pipeline(p)
    p.write_bytes(b"#" * (2 * 1024 * 1024))
    with pytest.raises(ConfigError, match="is over"):
        load_pipeline(p)


def test_fleet_clock_of_a_large_fleet_is_the_same_median_cached():
    from railgrip.fleet import clock as fc

    c = fc.FleetClock()
    n = fc.CACHE_FROM * 2
    for i in range(fc.MIN_ESTIMATES):  # n trains in real time, train k k seconds behind
        for k in range(n):
            c.admit(f"T{k}", 1000.0 - k + i, 50.0 + i)
    wall = 50.0 + fc.MIN_ESTIMATES - 1
    median = 1000.0 + fc.MIN_ESTIMATES - 1 - (n - 1 - (n - 1) // 2)
    assert c.now(wall) == pytest.approx(median)
    assert c.now(wall + 0.1) == pytest.approx(median + 0.1)  # carried at the median's rate
    assert reason(c.admit, "F", median + fc.REJECT_S + 1.0, wall + 0.1) == "future_time"


def test_the_live_view_keeps_the_latest_trains_only():
    from railgrip.services import web

    pic = web.Picture()
    for i in range(web.TRAINS_KEEP + 5):
        pic.fold({"type": "train", "train": f"T{i}", "t_s": float(i)})
    pic.fold({"type": "train", "train": "T5", "t_s": 9999.0})  # heard again: kept
    assert len(pic.trains) == web.TRAINS_KEEP and "T4" not in pic.trains
    pic.fold({"type": "train", "train": "NEW", "t_s": 9999.0})
    assert len(pic.trains) == web.TRAINS_KEEP
    assert "T5" in pic.trains and "T6" not in pic.trains  # T5 was heard after T6


def test_fleet_clock_keeps_a_leading_trains_lead_but_not_a_runaway():
    from railgrip.fleet import clock as fc

    c = fc.FleetClock()
    for i in range(20):  # A's replay began 200 s before B's (stream and wall); both real time
        w = 100.0 + 0.5 * i
        assert c.admit("A", 200.0 + 0.5 * i, w) == 200.0 + 0.5 * i  # kept: not clamped
        if i >= 5:
            assert c.admit("B", 0.5 * i, w) == 0.5 * i
    assert c.counts["clamped"] == 0 and c.now(110.0) == pytest.approx(9.5, abs=0.6)
    for i in range(20):  # C: starts level with B, then claims 100 s of stream a message
        w = 110.0 + 0.5 * i
        c.admit("B", 10.0 + 0.5 * i, w)
        c.admit("A", 210.0 + 0.5 * i, w)
        rank = c.admit("C", 10.0 + 100.0 * i, w)
    # C is the median of three then: it climbs at most to the leading genuine train's present
    # and SLACK_S beyond (the spread of the genuine clocks bounds what one liar gains)
    assert rank <= 210.0 + 0.5 * 19 + fc.SLACK_S + 1e-9 < 10.0 + 100.0 * 19
