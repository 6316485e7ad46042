"""The lsq service's step and its Engine, in memory (no zenoh).

Creep estimates come from a short simulation (dry, then very low from 15 s, operational
sensor noise, a 7 m odometry offset) through the operational Kalman-Bucy filter; through
``step`` they give exactly what ``chain.make_estimator`` gives offline on the same frames,
with d(x) from a track file or from the track store's chunks fetched before each step;
interleaved trains do not disturb each other; every bad input is rejected with its reason and
later good frames are processed; gaps and stream restarts are marked; a missing track is
counted and the estimates carry on without it; the synchronisation survives a restart
through the state file (on_stop / on_start of the real Service on an in-memory bus).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import numpy as np
import pytest
from railgrip.services import lsq
from railgrip.services.common import Engine
from railgrip.services.trackstore import StoreState, local_query

from railgrip.errors import ConfigError, ParameterError
from railgrip.estimation import chain
from railgrip.estimation.adhesion import AdhesionEstimator
from railgrip.estimation.kbf import estimate
from railgrip.io.codec import decode, encode
from railgrip.io.keys import adhesion_key, creep_key
from railgrip.io.trackclient import REFRESH_S, TrackClient
from railgrip.physics.sensors import Odometry
from railgrip.physics.track import TrackSet
from railgrip.records import AdhesionEstimate, CreepEstimate, SensorFrame
from railgrip.reproduce.runs import X_START_M, Case, case_track, run_cases
from tests.services.wire import pack, wire

FLEET = "t"
OFFSET_M = 7.0  # [m] odometry offset of the simulated trains
ORIGIN_NS = 1_700_000_000_000_000_000


def creep_stream(run, train: str, offset_m: float) -> list[CreepEstimate]:
    """The creep estimates kbf would publish for a simulated run (10-sample frames)."""
    f = chain.operational_filter(100.0)
    X = estimate(f, run.measured[None])[0]
    c = run.case
    _, x_tag, v_tag = Odometry(offset_m, 0.0).tag(run.result.s_m[0], c.speed_mps, X_START_M, 1)
    out = []
    for k, i in enumerate(range(0, X.shape[0], 10)):
        sl = slice(i, i + 10)
        out.append(
            CreepEstimate(
                fleet=FLEET,
                train=train,
                seq=k,
                t0_ns=i * 10_000_000,
                rate_hz=100.0,
                route="paper",
                direction=1,
                chainage_m=x_tag[sl],
                speed_mps=v_tag[sl],
                x=X[sl],
                sensor_seq=k,
                origin_ns=ORIGIN_NS + k,
            )
        )
    return out


@pytest.fixture(scope="module")
def sim():
    """Two trains on the same track: T1 dry then very low from 15 s, T2 dry throughout."""
    cases = [Case("full", "dry", (15.0, "vlow")), Case("full", "dry")]
    runs = run_cases(cases, duration_s=30.0, noise=chain.OPERATIONAL_NOISE, noise_seed=3)
    track = case_track(cases[0])
    return {
        "track": track,
        "T1": creep_stream(runs[0], "T1", OFFSET_M),
        "T2": creep_stream(runs[1], "T2", -4.0),
    }


@pytest.fixture(scope="module")
def classifier():
    return chain.load_classifier("with_track")


def lookup_of(track):
    ts = TrackSet([track])

    def lookup(route, x):
        return ts[route].d_at(x)

    return lookup


def offline(msgs, classifier, lookup, gaps=()):
    """``chain.make_estimator`` over the frames, as a library user would run it."""
    est = chain.make_estimator(classifier, lookup)
    out = []
    for i, m in enumerate(msgs):
        r = est.push(m, gap=i in gaps)
        if r is not None:
            out.append(r)
    return out


def engine(state) -> tuple[Engine, list]:
    published: list = []
    e = Engine(
        "lsq",
        FLEET,
        "test",
        step=lsq.step,
        state=state,
        publish=lambda k, p: published.append((k, decode(p))),
        decoder=lsq.decode_estimate,
    )
    state.stage.count = e.count
    return e, published


def feed(e: Engine, msgs) -> None:
    for m in msgs:
        e.feed(creep_key(m.fleet, m.train), encode(m))


def assert_same(a: AdhesionEstimate, r: AdhesionEstimate, tol: float = 1e-12) -> None:
    """Two estimates of the same window alike but for rounding: floats to ``tol`` relative
    (the stream's fleet, train, seq and origin_ns are not compared; in one process the
    step's estimates are the offline estimator's exactly: ``a == r``)."""

    def close(x, y):
        if x is None or y is None:
            return x is None and y is None
        return abs(x - y) <= tol * max(1.0, abs(y))

    same = ("route", "direction", "t_ns", "window_s", "adhesion_class")
    assert [getattr(a, n) for n in same] == [getattr(r, n) for n in same]
    for name in ("from_m", "to_m", "speed_mps", "mu_estimate", "confidence"):
        assert close(getattr(a, name), getattr(r, name)), name
    assert a.features.keys() == r.features.keys()
    for k, v in r.features.items():
        assert close(a.features[k], v), (k, a.features[k], v)


# --------------------------------------------------------------------------------------
# step = the offline library
# --------------------------------------------------------------------------------------


def test_step_equals_the_offline_estimator_with_trains_interleaved(sim, classifier):
    lookup = lookup_of(sim["track"])
    e, published = engine(lsq.new_state(classifier, lookup))
    t1, t2 = sim["T1"], sim["T2"]
    for a, b in zip(t1, t2, strict=True):  # interleaved, as on the bus
        feed(e, [a, b])
    assert e.rejected == {} and e.gaps == 0
    for train, msgs in (("T1", t1), ("T2", t2)):
        got = [m for k, m in published if k == adhesion_key(FLEET, train)]
        ref = offline(msgs, classifier, lookup)
        # one every REPORT_EVERY_S (5 frames) once the 5 s window has filled
        assert len(got) == len(ref) == 50
        assert [m.seq for m in got] == list(range(len(got)))
        for m, r in zip(got, ref, strict=True):
            assert m == r
            assert (m.fleet, m.train) == (FLEET, train)
        # origin_ns is the one of the creep estimate each result came from
        assert [m.origin_ns for m in got] == [c.origin_ns for c in msgs[50::5]]
    # what the estimates say: T1 very low after the step (the window past 15 s), T2 good
    t1_last = [m for k, m in published if k.endswith("/T1/adhesion")][-10:]
    t2_last = [m for k, m in published if k.endswith("/T2/adhesion")][-10:]
    assert {m.adhesion_class for m in t1_last} == {"vlow"}
    assert {m.adhesion_class for m in t2_last} == {"good"}
    assert all(abs(m.features["sync_offset_m"] - OFFSET_M) < 1.0 for m in t1_last)
    # failed lookups (the coarse search reaching before the start of the data) are counted
    errors = sum(tl.estimator.track_errors for tl in e.state.stage.trains.values())
    assert e.extra["track_unavailable"] == errors <= 2


def test_track_store_chunks_fetched_before_each_step_give_the_same_estimates(
    sim, classifier, tmp_path
):
    path = tmp_path / "tracks.npz"
    TrackSet([sim["track"]]).save(path)
    store = StoreState.load([path])
    asking = [False]  # set while the service fetches: the step itself never asks the store
    answer = local_query(store)

    def query(sel, timeout_s):
        assert asking[0], f"the step asked the store for {sel}"
        return answer(sel, timeout_s)

    # 200 m chunks: the run spans several; a fixed clock: a failed fetch is not retried
    client = TrackClient(query, FLEET, chunk_m=200.0, clock=lambda: 0.0)

    def fetch(route, from_m, to_m):
        asking[0] = True
        try:
            client.fetch(route, from_m, to_m)
        finally:
            asking[0] = False

    state = lsq.new_state(classifier, client.cached_lookup)
    state.fetch = fetch
    e, published = engine(state)
    feed(e, sim["T1"])
    ref = offline(sim["T1"], classifier, lookup_of(sim["track"]))
    assert len(published) == len(ref) == 50
    # d(x) interpolated on a chunk (a slice of the route's grid) rounds differently (~1e-16);
    # the grey-box fit amplifies it (f11: 1.5e-12 measured)
    for (_, m), r in zip(published, ref, strict=True):
        assert_same(m, r, tol=1e-9)
    # the lookups that failed are the offline ones (before the start of the data), no more
    est = e.state.stage.trains[(FLEET, "T1")].estimator
    ref_est = chain.make_estimator(classifier, lookup_of(sim["track"]))
    for m in sim["T1"]:
        ref_est.push(m)
    assert e.extra["track_unavailable"] == est.track_errors == ref_est.track_errors
    # each chunk asked for once, and one outside the data (out_of_range) once
    assert client.queries == len(client.cached) + 1


def test_a_track_store_restarted_on_a_changed_file_is_taken_up_without_restarting_lsq(
    sim, classifier, tmp_path
):
    path = tmp_path / "tracks.npz"
    old = sim["track"]
    TrackSet([old]).save(path)
    serving = [local_query(StoreState.load([path]))]
    now = [0.0]
    client = TrackClient(
        lambda sel, t: serving[0](sel, t), FLEET, chunk_m=200.0, clock=lambda: now[0]
    )
    read: list[tuple[np.ndarray, np.ndarray]] = []  # (x, d) of every lookup the estimator made

    def lookup(route, x):
        d = client.cached_lookup(route, x)
        read.append((np.asarray(x, dtype=float).copy(), np.asarray(d).copy()))
        return d

    state = lsq.new_state(classifier, lookup)
    state.fetch = client.fetch
    e, _ = engine(state)
    half = len(sim["T1"]) // 2
    feed(e, sim["T1"][:half])
    # d(x) interpolated on a chunk rounds differently from the whole route's (~1e-16)
    assert read and all(np.allclose(d, old.d_at(x), rtol=1e-12, atol=1e-15) for x, d in read)
    # the store is restarted on a changed file (the profile mirrored); the same lsq goes on
    new = dataclasses.replace(old, d_m=-old.d_m)
    TrackSet([new]).save(path)
    serving[0] = local_query(StoreState.load([path]))
    now[0] = REFRESH_S + 1.0  # its next version check
    read.clear()
    feed(e, sim["T1"][half:])
    assert client.refreshed == 1
    assert read and all(np.allclose(d, new.d_at(x), rtol=1e-12, atol=1e-15) for x, d in read)


def test_no_track_runs_the_ar2_estimator_only(sim):
    cl = chain.load_classifier("without_track")
    e, published = engine(lsq.new_state(cl, None))
    feed(e, sim["T2"][:80])
    ref = offline(sim["T2"][:80], cl, None)
    assert len(published) == len(ref) == 6
    for (_, m), r in zip(published, ref, strict=True):
        assert m == r
        assert m.features["f22"] is None and m.features["z0"] is not None


# --------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------


def bad_payloads(m: CreepEstimate) -> dict[str, bytes]:
    """One payload per decode rejection reason, built from a good creep estimate."""
    version = wire(m)
    version["schema"] = "railgrip.CreepEstimate/3"
    missing = wire(m)
    del missing["sensor_seq"]
    nan = wire(m)
    x = np.frombuffer(nan["x"]["data"], dtype="<f8").copy()
    x[5] = np.nan
    nan["x"]["data"] = x.tobytes()
    bad_dir = wire(m)
    bad_dir["direction"] = 0
    sensor = SensorFrame(
        fleet=m.fleet,
        train=m.train,
        seq=m.seq,
        t0_ns=m.t0_ns,
        rate_hz=m.rate_hz,
        route=m.route,
        direction=m.direction,
        chainage_m=m.chainage_m,
        speed_mps=m.speed_mps,
        y=np.zeros((m.n, 14)),
        vehicle="mk3",
    )
    return {
        "malformed": b"\x93not a map",
        "schema_version": pack(version),
        "missing_field": pack(missing),
        "non_finite": pack(nan),
        "bad_value": pack(bad_dir),
        "wrong_type": encode(sensor),
    }


def test_bad_inputs_are_rejected_with_their_reason_and_later_frames_processed(sim, classifier):
    lookup = lookup_of(sim["track"])
    msgs = sim["T1"][:120]
    e, published = engine(lsq.new_state(classifier, lookup))
    key = creep_key(FLEET, "T1")
    feed(e, msgs[:60])
    for reason, payload in bad_payloads(msgs[60]).items():
        e.feed(key, payload)
        assert e.rejected[reason] == 1, reason
    e.feed(key, encode(msgs[59]))  # duplicate
    e.feed(key, encode(msgs[40]))  # out of order
    e.feed(creep_key(FLEET, "T9"), encode(msgs[60]))  # T1's estimate on T9's key
    feed(e, msgs[60:100])
    feed(e, msgs[103:120])  # a gap: 100..102 never came
    assert e.rejected == {
        "malformed": 1,
        "schema_version": 1,
        "missing_field": 1,
        "non_finite": 1,
        "bad_value": 1,
        "wrong_type": 1,
        "duplicate": 1,
        "out_of_order": 1,
        "key_mismatch": 1,
    }
    assert e.gaps == 3
    assert e.state.stage.counts == {} and e.extra["gaps_marked"] == 1
    # the accepted frames give exactly the offline results, the gap marked where it was
    accepted = msgs[:100] + msgs[103:120]
    ref = offline(accepted, classifier, lookup, gaps={100})
    assert len(published) == len(ref) == 14
    for (_, m), r in zip(published, ref, strict=True):
        assert m == r
    assert [m.seq for _, m in published] == list(range(14))
    # without the gap mark the windows would differ: the mark is what the estimator saw
    unmarked = offline(accepted, classifier, lookup)
    assert unmarked[-1].features["z0"] != ref[-1].features["z0"]


def test_an_unknown_route_is_counted_and_estimates_carry_on_without_track(sim, classifier):
    lookup = lookup_of(sim["track"])
    other = [dataclasses.replace(m, route="elsewhere") for m in sim["T2"][:70]]
    e, published = engine(lsq.new_state(classifier, lookup))
    feed(e, other)
    assert e.rejected == {}
    # each failed lookup is counted (the coarse acquisition tries once per 30 m run)
    assert (
        e.extra["track_unavailable"] == e.state.stage.trains[(FLEET, "T2")].estimator.track_errors
    )
    assert e.extra["track_unavailable"] >= 1
    assert len(published) == 4
    for _, m in published:  # AR(2) features only, so the with-track classifier abstains
        assert m.route == "elsewhere" and m.adhesion_class == "unknown"
        assert m.features["z0"] is not None and m.features["f22"] is None
        assert m.features["sync_offset_m"] is None


def test_a_creep_stream_restart_keeps_the_estimator_and_marks_a_gap(sim, classifier):
    lookup = lookup_of(sim["track"])
    msgs = sim["T1"][:150]
    e, published = engine(lsq.new_state(classifier, lookup))
    feed(e, msgs[:100])
    est = e.state.stage.trains[(FLEET, "T1")].estimator
    # kbf restarted: its creep seq starts at 0 again, the sensor frames continue (2 lost)
    restarted = [dataclasses.replace(m, seq=i) for i, m in enumerate(msgs[102:150])]
    feed(e, restarted)
    assert e.rejected == {} and e.extra["seq_restarts"] == 1
    assert e.state.stage.trains[(FLEET, "T1")].estimator is est
    assert e.extra["gaps_marked"] == 1
    ref = offline(msgs[:100] + msgs[102:150], classifier, lookup, gaps={100})
    assert len(published) == len(ref)
    for (_, m), r in zip(published, ref, strict=True):
        assert m == r
    assert [m.seq for _, m in published] == list(range(len(ref)))  # contiguous across it


# --------------------------------------------------------------------------------------
# Synchronisation across a restart
# --------------------------------------------------------------------------------------


def first_classified(state, msgs):
    """(seconds of data, estimate) of the first classified estimate from ``msgs``."""
    for m in msgs:
        state, out = lsq.step(state, m)
        for _, a in out or []:
            if a.adhesion_class != "unknown":
                return (a.t_ns - msgs[0].t0_ns) / 1e9, a
    return math.inf, None


def test_the_estimator_sync_hook_round_trips(sim, classifier):
    lookup = lookup_of(sim["track"])
    est = chain.make_estimator(classifier, lookup)
    assert est.sync_state() is None  # nothing yet
    for m in sim["T1"][:150]:
        est.push(m)
    s = est.sync_state()
    assert s["route"] == "paper" and s["direction"] == 1
    assert abs(s["fine"]["a"] - OFFSET_M) < 0.5 and len(s["fine"]["hist"]) >= 3
    assert json.loads(json.dumps(s)) == s  # JSON-serialisable
    new = chain.make_estimator(classifier, lookup)
    new.restore_sync(s)
    assert new.sync_state() is None  # applied when the next frame starts it
    new.push(sim["T1"][160])
    assert new.synchronised and new.sync_state()["fine"] == s["fine"]
    # another route starts afresh
    other = chain.make_estimator(classifier, lookup)
    other.restore_sync(s)
    other.push(dataclasses.replace(sim["T1"][160], route="paper2"))
    assert not other.synchronised
    bad_states = [
        {},
        {"route": "paper", "direction": 2, "fine": s["fine"]},
        {"route": "paper", "direction": 1, "fine": {"a": "x"}},
        {"route": "paper", "direction": 1, "fine": {**s["fine"], "a": math.nan}},
    ]
    for bad in bad_states:
        with pytest.raises(ParameterError, match="not a synchronisation state"):
            AdhesionEstimator().restore_sync(bad)


def args_for(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    lsq.configure(parser)
    return parser.parse_args([*argv, "--fleet", FLEET, "--instance", "mem"])


def test_state_file_round_trip_through_on_stop_and_on_start(sim, tmp_path, fake_bus):
    tracks = tmp_path / "tracks.npz"
    TrackSet([sim["track"]]).save(tracks)
    state_file = tmp_path / "lsq.json"
    args = args_for("--tracks", str(tracks), "--state", str(state_file))
    key = creep_key(FLEET, "T1")
    msgs = sim["T1"]

    svc = lsq.build(args).start(fake_bus)
    for m in msgs[:150]:
        fake_bus.deliver(key, encode(m))
    assert svc.stop() == 0
    doc = json.loads(state_file.read_text())
    assert doc["format"] == lsq.STATE_FORMAT
    assert [(r["fleet"], r["train"]) for r in doc["trains"]] == [(FLEET, "T1")]
    assert abs(doc["trains"][0]["sync"]["fine"]["a"] - OFFSET_M) < 0.5
    n_before = len(fake_bus.on(adhesion_key(FLEET, "T1")))
    assert n_before == 20

    # restarted: frames 150..159 were lost while it was down
    svc = lsq.build(args).start(fake_bus)
    assert svc.engine.state.stage.restore.keys() == {(FLEET, "T1")}
    t0 = msgs[160].t0_ns
    for m in msgs[160:]:
        fake_bus.deliver(key, encode(m))
    assert svc.stop() == 0
    after = [decode(p) for _, p in fake_bus.on(adhesion_key(FLEET, "T1"))[n_before:]]
    assert svc.engine.extra["sync_restored"] == 1 and svc.engine.rejected == {}
    first = after[0]
    assert first.seq == 0  # a new process: the stream restarts
    # re-converged as soon as the 5 s window has filled: classified, the offset kept
    assert (first.t_ns - t0) / 1e9 <= 5.0
    assert first.adhesion_class == "vlow" and first.confidence > 0.9
    assert abs(first.features["sync_offset_m"] - OFFSET_M) < 1.0
    # without the state the same frames need the coarse acquisition first
    dt, late = first_classified(
        lsq.new_state(chain.load_classifier(), lookup_of(sim["track"])), msgs[160:]
    )
    assert dt > 10.0 and late.adhesion_class == "vlow"
    print(
        f"\nlsq restart: classified after {(first.t_ns - t0) / 1e9:.2f} s of data with the "
        f"state file, {dt:.2f} s without"
    )


def test_a_damaged_state_file_is_ignored_with_a_warning(sim, tmp_path, fake_bus, caplog):
    tracks = tmp_path / "tracks.npz"
    TrackSet([sim["track"]]).save(tracks)
    state_file = tmp_path / "lsq.json"
    state_file.write_text('{"format": "railgrip.LsqSync/1", "trains": [{"fleet": "t"}]}')
    svc = lsq.build(args_for("--tracks", str(tracks), "--state", str(state_file)))
    with caplog.at_level("WARNING", logger="railgrip.service.lsq"):
        svc.start(fake_bus)
    assert svc.engine.state.stage.restore == {}
    assert "is damaged" in caplog.text and "starting without it" in caplog.text
    assert svc.stop() == 0
    assert json.loads(state_file.read_text()) == {"format": lsq.STATE_FORMAT, "trains": []}


# --------------------------------------------------------------------------------------
# Cost
# --------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------
# The shared state folder of sharded workers (--state-dir)
# --------------------------------------------------------------------------------------


def sync_of(offset_m: float) -> dict:
    return {
        "route": "R",
        "direction": 1,
        "fine": {"a": offset_m, "b": 0.0, "x_ref": 0.0, "hist": []},
    }


def test_the_state_folder_hands_each_train_over_with_its_freshest_sync(tmp_path):
    # worker 0 held A and B; worker 1 held B later (a fresher entry) and died holding it
    mine0 = {"A", "B"}
    w0 = lsq.SyncDir(tmp_path, 0, FLEET)
    st0 = lsq.new_state()
    st0.stage.restore.update({(FLEET, "A"): sync_of(1.0), (FLEET, "B"): sync_of(2.0)})
    w0.stamps.update({(FLEET, "A"): 10, (FLEET, "B"): 10})
    w0.save(st0)
    lsq.write_json_atomic(
        tmp_path / "1.json",
        {
            "format": lsq.STATE_FORMAT,
            "trains": [{"fleet": FLEET, "train": "B", "t_ns": 20, "sync": sync_of(3.0)}],
        },
    )
    # worker 2 takes B and C (C has no state anywhere); worker 0 keeps A
    w2 = lsq.SyncDir(tmp_path, 2, FLEET)
    st2 = w2.handover(lsq.new_state(), lambda t: t in {"B", "C"})
    assert st2.stage.restore == {(FLEET, "B"): sync_of(3.0)}  # the newer of 0's and 1's
    # worker 0 releases B: it leaves its stage, stays in its file (written at once)
    st0 = w0.handover(st0, lambda t: t in mine0 - {"B"})
    assert set(st0.stage.restore) == {(FLEET, "A")}
    assert lsq.load_sync_stamped(w0.path)[(FLEET, "B")] == (10, sync_of(2.0))
    assert lsq.load_sync(w0.path) == {(FLEET, "A"): sync_of(1.0), (FLEET, "B"): sync_of(2.0)}
    # a damaged file in the folder is skipped, the others still read
    (tmp_path / "9.json").write_text("{")
    assert w2.freshest()[(FLEET, "A")] == (10, sync_of(1.0))


def test_state_dir_needs_a_shard_and_is_made_in_an_existing_folder(tmp_path):
    with pytest.raises(ConfigError, match="--shard"):
        lsq.build(args_for("--no-track", "--state-dir", str(tmp_path)))
    with pytest.raises(ConfigError, match="does not exist"):
        lsq.build(args_for("--no-track", "--shard", "0/2", "--state-dir", str(tmp_path / "x/y")))
    lsq.build(args_for("--no-track", "--shard", "0/2", "--state-dir", str(tmp_path / "x")))
    assert (tmp_path / "x").is_dir()


def test_a_train_on_a_set_without_calibration_is_unknown_and_counted(sim, classifier):
    lookup = lookup_of(sim["track"])
    msgs = [dataclasses.replace(m, sensors="inertial") for m in sim["T1"][:250]]
    e, published = engine(lsq.new_state(classifier, lookup))
    feed(e, msgs)  # over the wire: CreepEstimate/2 with its set
    ideal = offline(sim["T1"][:250], classifier, lookup)
    assert {r.adhesion_class for r in ideal} >= {"good", "vlow"}
    answers = [m for _, m in published]
    assert len(answers) == len(ideal) > 0
    assert all(m.adhesion_class == "unknown" and m.confidence == 0.0 for m in answers)
    assert e.extra["no_calibration"] == sum(m.estimating for m in answers) > 0
