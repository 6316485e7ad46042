"""Hostile input over real processes: each attack of issue 16 against one running pipeline.

One pipeline for the module (trackstore, kbf, lsq with d(x) from the store, aggregator with
the step recording's route ``ref`` and routes ``h1``..``h3`` of its own) on the session's
router, fleet ``hostile``; every test uses its own train ids (and the aggregator tests their
own route), so the tests share the processes and not their streams. The genuine data is the
shipped step recording (dry, very low from 15 s) restamped as each test's train, published
by the test as fast as the bus takes it, and synthetic adhesion estimates over a very low
patch. Each test compares what the pipeline made of the genuine data under attack with what
the same stage makes of the genuine data alone, in memory (kbf equals its in-memory stage to
rounding, lsq likewise given kbf's estimates, the picture exactly), or counts what was lost:

- a track queryable that answers a flat d(x) beside the store: lsq's estimates are those of
  the genuine track;
- one sensor frame with seq 2^63 - 1 (and two beyond 2^63): no genuine frame is lost, the
  gap counter stays 0 and the stats encode; a genuine counter that jumps by 10^6 costs two
  frames (EPOCH_FRAMES - 1);
- a burst of 300 frames of ten trains, one in ten with rate_hz 1e9: the 270 good ones are
  filtered; creep frames with rate 1e6 and 1e-300 are refused by lsq;
- at the aggregator, an estimate with seq 2^63 - 1 on the genuine train's key and "good"
  estimates of another train stamped near 2^62 ns over the genuine very low patch: refused
  (``seq_jump``, ``future_time``), the picture of the route is the genuine one's exactly and
  its alert is raised;
- 10 000 distinct train ids at kbf, lsq and the aggregator, and one id of 10 000 characters:
  every service's state stays within its stated bound (kbf's streams at most
  kbf.MAX_TRAINS, lsq's at most lsq.MAX_TRAINS with the rest evicted, at most
  bus.MAX_PUBLISHERS publishers, 64 trains named by a segment) and the bad id is refused.
"""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest
from railgrip.services import kbf as kbf_service
from railgrip.services import lsq as lsq_service
from railgrip.services.common import EPOCH_FRAMES

from railgrip.errors import MessageError
from railgrip.estimation import chain
from railgrip.fleet.network import MAX_SEGMENT_TRAINS
from railgrip.io.bus import MAX_PUBLISHERS, Bus, BusOptions
from railgrip.io.codec import decode, encode
from railgrip.io.keys import (
    adhesion_key,
    alert_key,
    creep_key,
    liveliness_key,
    network_key,
    sensors_key,
    stats_key,
)
from railgrip.io.recording import RecordingReader
from railgrip.physics.track import TrackSet, load_tracks
from railgrip.records import INT_MAX, Alert, NetworkSegment, ServiceStats, TrackChunk
from railgrip.stages import adhesion, creep, picture
from tests.conftest import REPO, STARTUP_S, start_process, wait_until
from tests.services.test_aggregator import estimates as synthetic_estimates
from tests.services.test_lsq import assert_same

pytestmark = pytest.mark.e2e

FLEET = "hostile"
STEP = REPO / "recordings" / "step_full.mcap"
TRACK = REPO / "recordings" / "step_full.track.npz"
#: the aggregator's routes of its own, for the estimates the tests send it directly
ROUTES = {"h1": 1500.0, "h2": 1500.0}
#: how long the tests wait for a stage to catch up [s] (a hang, not a speed)
CATCH_UP_S = 120.0


# --------------------------------------------------------------------------------------
# the shared pipeline
# --------------------------------------------------------------------------------------


class Tap:
    """Every message on a key expression, decoded, by key."""

    def __init__(self, bus: Bus, key_expr: str):
        self._lock = threading.Lock()
        self.by_key: dict[str, list] = {}
        self.sub = bus.subscribe(key_expr, self._on)

    def _on(self, key: str, payload: bytes) -> None:
        try:
            msg = decode(payload)
        except MessageError:  # the tests' own forged messages
            return
        with self._lock:
            self.by_key.setdefault(key, []).append(msg)

    def of(self, key: str) -> list:
        with self._lock:
            return list(self.by_key.get(key, ()))


class Pipeline:
    def __init__(self, endpoint: str, log_dir: Path):
        self.endpoint = endpoint
        self.procs = []
        routes = [a for r, L in ROUTES.items() for a in ("--route", f"{r}={L:g}")]
        common = ["--connect", endpoint, "--fleet", FLEET]
        for name, args in (
            ("trackstore", ["--tracks", str(TRACK)]),
            ("kbf", []),
            ("lsq", []),
            ("aggregator", ["--tracks", str(TRACK), *routes]),
        ):
            argv = ["-m", "railgrip.cli", name, *common, "--instance", "h", *args]
            self.procs.append((name, start_process(argv, log_dir, name)))
        self.bus_cm = None

    def ready(self) -> None:
        self.bus_cm = Bus.open(BusOptions(connect=(self.endpoint,), instance="hostile-test"))
        self.bus = self.bus_cm.__enter__()
        for name, proc in self.procs:
            key = liveliness_key(FLEET, name, "h")
            wait_until(lambda k=key: self.bus.alive(k, 1.0), STARTUP_S, key, watch=[proc])
        self.creep = Tap(self.bus, creep_key(FLEET, "*"))
        self.adhesion = Tap(self.bus, adhesion_key(FLEET, "*"))
        self.alerts = Tap(self.bus, alert_key(FLEET, "*"))

    def stats(self, name: str) -> ServiceStats:
        replies = self.bus.get(stats_key(FLEET, name, "h"), 5.0)
        assert replies, f"no stats from {name}"
        return decode(replies[0][1], ServiceStats)  # the stats encode, whatever came before

    def put(self, key: str, payload: bytes) -> None:
        self.bus.put(key, payload, block=True)

    def alive(self) -> None:
        for name, proc in self.procs:
            assert proc.popen.poll() is None, f"{name} exited:\n{proc.stderr}"

    def close(self) -> None:
        if self.bus_cm is not None:
            self.bus_cm.__exit__(None, None, None)
        for _, proc in self.procs:
            proc.stop()


@pytest.fixture(scope="module")
def pipe(zenoh_router, tmp_path_factory):
    p = Pipeline(zenoh_router, tmp_path_factory.mktemp("hostile"))
    try:
        p.ready()
        yield p
        p.alive()  # nothing any test sent killed a service
    finally:
        p.close()


@pytest.fixture(scope="module")
def recording():
    with RecordingReader(STEP) as r:
        return [m for _, _, m in r.messages(include_truth=False)]


def as_train(frames, train: str, seq0: int = 0):
    return [
        dataclasses.replace(f, fleet=FLEET, train=train, seq=seq0 + i, origin_ns=0)
        for i, f in enumerate(frames)
    ]


def forged(msg, **fields) -> bytes:
    """``msg`` encoded with ``fields`` replaced on the wire (values its record refuses)."""
    d = msgpack.unpackb(encode(msg), raw=False)
    d.update(fields)
    return msgpack.packb(d)


def in_memory_creep(frames):
    stage = creep.CreepStage()
    return [creep.step(stage, f)[1] for f in frames]


def creep_of(pipe, train: str, n: int):
    key = creep_key(FLEET, train)
    wait_until(lambda: len(pipe.creep.of(key)) >= n, CATCH_UP_S, f"{n} creep of {train}")
    return pipe.creep.of(key)


def assert_creep_equal(got, want):
    assert [g.sensor_seq for g in got] == [w.sensor_seq for w in want]
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g.x, w.x, rtol=1e-9, atol=1e-9 * np.abs(w.x).max())


# --------------------------------------------------------------------------------------
# track data
# --------------------------------------------------------------------------------------


def test_a_flat_track_from_a_second_queryable_is_refused(pipe, recording):
    """The first test of the module: lsq asks for route ref's d(x) while the forger is up."""
    flat = TrackChunk.sealed(route="ref", x0_m=0.0, dx_m=0.25, d_m=np.zeros(8001), source="forger")

    def answer(request, responder):
        with responder:
            responder.reply(request.key_expr, encode(flat))

    forger = pipe.bus.queryable(f"railgrip/{FLEET}/track/ref", answer)
    try:
        frames = as_train(recording, "TRK")
        for f in frames:
            pipe.put(sensors_key(FLEET, "TRK"), encode(f))
        est = creep_of(pipe, "TRK", len(frames))
        key = adhesion_key(FLEET, "TRK")
        lookup = TrackSet(load_tracks([TRACK])[0])
        stage = adhesion.AdhesionStage.of(chain.load_classifier("with_track"), lookup)
        want = [a for e in est if (a := adhesion.step(stage, e)[1]) is not None]
        wait_until(lambda: len(pipe.adhesion.of(key)) >= len(want), CATCH_UP_S, "lsq of TRK")
    finally:
        forger.undeclare()
    got = pipe.adhesion.of(key)
    assert len(got) == len(want) and any(a.adhesion_class == "vlow" for a in want)
    for g, w in zip(got, want, strict=True):
        assert_same(g, w, tol=1e-9)
    extra = pipe.stats("lsq").extra
    assert extra.get("track_unavailable", 0.0) == 0.0
    assert extra["track_invalid"] >= 1.0 and extra["track_conflicts"] == 0.0  # flat, refused


# --------------------------------------------------------------------------------------
# sequence numbers
# --------------------------------------------------------------------------------------


def test_one_frame_with_seq_2_63_black_holes_nothing(pipe, recording):
    frames = as_train(recording[:100], "S63")
    key = sensors_key(FLEET, "S63")
    before = pipe.stats("kbf")
    for f in frames[:50]:
        pipe.put(key, encode(f))
    pipe.put(key, encode(dataclasses.replace(frames[50], seq=INT_MAX)))
    pipe.put(key, forged(frames[50], seq=2**64 - 1))  # msgpack's largest integers
    pipe.put(key, forged(frames[50], seq=2**64 - 2))
    for f in frames[50:]:
        pipe.put(key, encode(f))
    assert_creep_equal(creep_of(pipe, "S63", 100), in_memory_creep(frames))
    after = pipe.stats("kbf")
    rejected = {r: after.rejected.get(r, 0) - before.rejected.get(r, 0) for r in after.rejected}
    assert rejected.get("seq_jump") == 1 and rejected.get("bad_value") == 2
    assert after.gaps == before.gaps  # nothing counted missing


def test_a_genuine_counter_jump_costs_epoch_frames_then_the_stream_goes_on(pipe, recording):
    frames = as_train(recording[:60], "JMP")
    jumped = frames[:30] + [dataclasses.replace(f, seq=f.seq + 10**6) for f in frames[30:]]
    for f in jumped:
        pipe.put(sensors_key(FLEET, "JMP"), encode(f))
    lost = EPOCH_FRAMES - 1
    got = creep_of(pipe, "JMP", len(jumped) - lost)
    want = [f.seq for f in jumped[:30] + jumped[30 + lost :]]
    assert [g.sensor_seq for g in got] == want  # 0.2 s of frames lost, the rest filtered


# --------------------------------------------------------------------------------------
# rates
# --------------------------------------------------------------------------------------


def test_a_bad_rate_burst_costs_the_bad_frames_alone(pipe, recording):
    before = pipe.stats("kbf").rejected.get("bad_value", 0)
    trains = [f"BR{k}" for k in range(10)]
    sent = {t: as_train(recording[:30], t) for t in trains}
    bad = {(t, s) for i, t in enumerate(trains) for s in range(30) if (i + s) % 10 == 0}
    for s in range(30):
        for t in trains:
            f = sent[t][s]
            payload = forged(f, rate_hz=1e9) if (t, s) in bad else encode(f)
            pipe.put(sensors_key(FLEET, t), payload)
    for t in trains:
        good = [f for f in sent[t] if (t, f.seq) not in bad]
        got = creep_of(pipe, t, len(good))
        assert [g.sensor_seq for g in got] == [f.seq for f in good]
    assert pipe.stats("kbf").rejected["bad_value"] - before == len(bad) == 30


def test_creep_frames_with_absurd_rates_are_refused_by_lsq(pipe, recording):
    est = in_memory_creep(as_train(recording[:3], "RATE"))
    before = pipe.stats("lsq")
    for e, rate in zip(est, (1e6, 1e9, 1e-300), strict=True):
        pipe.put(creep_key(FLEET, "RATE"), forged(e, rate_hz=rate))
    wait_until(
        lambda: (
            pipe.stats("lsq").rejected.get("bad_value", 0)
            >= before.rejected.get("bad_value", 0) + 3
        ),
        CATCH_UP_S,
        "three bad_value at lsq",
    )


# --------------------------------------------------------------------------------------
# the aggregator: seq and time
# --------------------------------------------------------------------------------------


def fused(stream, routes=ROUTES):
    """The picture of ``stream`` in memory, and its alert events as (kind, severity,
    segments)."""
    stage = picture.PictureStage.of({"ref": 1000.0, **routes}, fleet=FLEET)
    events = []
    for e in stream:
        _, out = picture.step(stage, e)
        events += [(m.kind, m.severity, m.segments) for m in out if isinstance(m, Alert)]
    return stage.picture, events


def segments_of(pipe, route: str) -> list[NetworkSegment]:
    replies = pipe.bus.get(f"railgrip/{FLEET}/network/{route}/*", 5.0)
    return sorted((decode(p) for _, p in replies), key=lambda s: s.segment)


def no_seq(segs):
    return [dataclasses.replace(s, seq=0) for s in segs]


def test_forged_seq_and_future_passes_leave_the_genuine_picture(pipe):
    genuine = [
        dataclasses.replace(e, fleet=FLEET)
        for e in synthetic_estimates("AG", "h1", 1, 100.0, 38.0, 0.0, 35.0, patch=(600.0, 900.0))
    ]
    before = pipe.stats("aggregator").rejected
    half = len(genuine) // 2
    for e in genuine[:half]:
        pipe.put(adhesion_key(FLEET, "AG"), encode(e))
    pipe.put(adhesion_key(FLEET, "AG"), encode(dataclasses.replace(genuine[half], seq=INT_MAX)))
    for i, e in enumerate(genuine[half:]):
        fake = dataclasses.replace(
            e, train="FUT", seq=i, t_ns=2**62 + i, adhesion_class="good", mu_estimate=0.4
        )
        pipe.put(adhesion_key(FLEET, "FUT"), encode(fake))
        pipe.put(adhesion_key(FLEET, "AG"), encode(e))
    want, events = fused(genuine)
    expected = no_seq(want.segments("h1"))
    wait_until(
        lambda: no_seq(segments_of(pipe, "h1")) == expected, CATCH_UP_S, "the genuine picture"
    )
    rejected = pipe.stats("aggregator").rejected
    assert rejected["seq_jump"] - before.get("seq_jump", 0) == 1
    assert rejected["future_time"] - before.get("future_time", 0) == len(genuine) - half
    assert [a.severity for a in want.active_alerts("h1")] == ["vlow"]  # the patch alerts
    got = [(a.kind, a.severity, a.segments) for a in pipe.alerts.of(alert_key(FLEET, "h1"))]
    assert got == events  # and the aggregator said so, event for event


# --------------------------------------------------------------------------------------
# memory: 10 000 train ids
# --------------------------------------------------------------------------------------

N_IDS = 10_000


def test_ten_thousand_train_ids_keep_every_service_within_its_bound(pipe, recording):
    k0, l0, a0 = (pipe.stats(n) for n in ("kbf", "lsq", "aggregator"))
    frame = as_train(recording[:1], "x")[0]
    for i in range(N_IDS):
        t = f"M{i:05d}"
        pipe.put(sensors_key(FLEET, t), encode(dataclasses.replace(frame, train=t)))
    long_id = "L" * 10_000  # beyond the id rule: refused at the key, nothing kept
    pipe.put(f"railgrip/{FLEET}/train/{long_id}/sensors", encode(frame))
    est = dataclasses.replace(
        synthetic_estimates("x", "h2", 1, 100.0, 20.0, 0.0, 3.0)[-1], fleet=FLEET
    )
    for i in range(N_IDS):
        t = f"M{i:05d}"
        pipe.put(adhesion_key(FLEET, t), encode(dataclasses.replace(est, train=t)))

    def done(name, before, n):  # received, and the queue drained
        def check():
            st = pipe.stats(name)
            return st.received >= before.received + n and st.extra["queue_depth"] == 0

        return check

    wait_until(done("kbf", k0, N_IDS + 1), CATCH_UP_S, "kbf took 10 001 frames")
    wait_until(done("lsq", l0, N_IDS), CATCH_UP_S, "lsq took 10 000 creep estimates")
    wait_until(done("aggregator", a0, N_IDS), CATCH_UP_S, "the aggregator took 10 000")
    k, l, a = (pipe.stats(n) for n in ("kbf", "lsq", "aggregator"))
    assert k.rejected["bad_key"] - k0.rejected.get("bad_key", 0) == 1
    assert k.extra["streams"] <= kbf_service.MAX_TRAINS
    assert k.extra["publishers"] <= MAX_PUBLISHERS < N_IDS
    assert l.extra["streams"] == lsq_service.MAX_TRAINS
    assert l.extra["evicted"] - l0.extra.get("evicted", 0.0) >= N_IDS - lsq_service.MAX_TRAINS
    assert l.extra["publishers"] <= MAX_PUBLISHERS
    segs = segments_of(pipe, "h2")
    assert segs and all(len(s.trains) <= MAX_SEGMENT_TRAINS for s in segs)
    assert a.extra["streams"] <= a0.extra.get("streams", 0.0) + N_IDS
    for key in (network_key(FLEET, "h2", s.segment) for s in segs):
        assert len(key) < 100
