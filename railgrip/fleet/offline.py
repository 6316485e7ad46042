"""The whole chain in one process, without a bus: what ``railgrip fleet run --offline`` runs.

The same steps as the services, on the same frames, in the order the aggregator sees them:

- frames: each train's samples cut into 10-sample :class:`railgrip.records.SensorFrame`
  records per simulation chunk, from the train's first sample in the chunk, as
  ``railgrip fleet simulate`` writes them (:func:`railgrip.io.frames.frames`): ``seq``
  contiguous per train, times in integer nanoseconds
  (``t0_ns = round(chunk t0 * 1e9) + round(i0 * 1e9 / rate)``);
- kbf: the creep stage (:func:`railgrip.stages.creep.step`), frame by frame;
- lsq: the adhesion stage (:func:`railgrip.stages.adhesion.step`) with the with-track
  classifier and d(x) from the scenario's tracks (a :class:`TrackSet`);
- aggregator: the picture stage (:func:`railgrip.stages.picture.step`, the operational
  fusion on segments of ``segment_m``), the answers of every train of a chunk in stream-time
  order (the time of a window's newest sample, then train order), each step's records kept
  in order as the aggregator publishes them, the alert events stamped with ``wall_ns()``.

The simulation's noise draws depend on the chunk length (:mod:`railgrip.fleet.simulate`):
the picture equals the pipeline's on a folder simulated with the same ``chunk_s`` (20 s,
the default of both). ``tests/e2e/test_fleet.py`` checks that the two pictures agree.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from railgrip.estimation.chain import load_classifier
from railgrip.fleet.network import CHAIN_M, NetworkPicture
from railgrip.fleet.scenario import Scenario
from railgrip.fleet.simulate import simulate_fleet
from railgrip.physics.track import TrackSet
from railgrip.records import Alert, NetworkSegment, SensorFrame
from railgrip.stages import adhesion, creep, picture

__all__ = ["OfflineRun", "offline_run"]

#: samples per sensor frame (what ``railgrip fleet simulate`` writes)
FRAME = 10


@dataclass
class OfflineRun:
    """The picture at the end, and every record the aggregator would have published, in
    order: :class:`NetworkSegment` (a segment's published state changed) and :class:`Alert`
    (an event of an alert's life)."""

    picture: NetworkPicture
    outputs: list[NetworkSegment | Alert] = field(default_factory=list)
    #: adhesion estimates folded into the picture
    observations: int = 0
    #: the adhesion estimates by class
    classes: collections.Counter = field(default_factory=collections.Counter)
    #: the lsq stage's event counts (gaps_marked, no_calibration, ...)
    lsq: collections.Counter = field(default_factory=collections.Counter)


def offline_run(
    sc: Scenario,
    *,
    segment_m: float = CHAIN_M,
    chunk_s: float = 20.0,
    progress: Callable[[float, float], None] | None = None,
    wall_ns: Callable[[], int] = time.time_ns,
) -> OfflineRun:
    """Run the scenario through the chain (module docstring)."""
    tracks = sc.tracks()
    kbf = creep.CreepStage()
    lsq = adhesion.AdhesionStage.of(load_classifier("with_track"), TrackSet(tracks))
    period_ns = 1e9 / sc.rate_hz
    fusion = picture.PictureStage.of(
        {r.id: r.length_m for r in sc.routes}, segment_m, fleet=sc.fleet
    )
    run = OfflineRun(fusion.picture, lsq=lsq.counts)
    seqs: dict[str, int] = {}  # the next sensor frame's seq of each train
    for chunk in simulate_fleet(sc, tracks, chunk_s=chunk_s, progress=progress):
        answers = []
        for c in chunk:
            tid = c.train.id
            n = c.measured.shape[0]
            t0_ns = round(c.t0_s * 1e9)
            for k in range(0, n, FRAME):
                sl = slice(k, min(k + FRAME, n))
                seq = seqs.get(tid, 0)
                seqs[tid] = seq + 1
                frame = SensorFrame(
                    fleet=sc.fleet,
                    train=tid,
                    seq=seq,
                    t0_ns=t0_ns + round(k * period_ns),
                    rate_hz=sc.rate_hz,
                    route=c.train.route,
                    direction=c.train.direction,
                    chainage_m=c.chainage_tag_m[sl],
                    speed_mps=c.speed_tag_mps[sl],
                    y=c.measured[sl],
                    vehicle="mk3",
                    sensors=c.train.sensors,
                )
                _, est = creep.step(kbf, frame)
                _, r = adhesion.step(lsq, est)
                if r is not None:
                    answers.append((r.t_ns / 1e9, c.index, tid, r))
        answers.sort(key=lambda a: (a[0], a[1]))
        for _, _, _, r in answers:
            run.observations += 1
            run.classes[r.adhesion_class] += 1
            fusion, out = picture.step(fusion, r, wall_ns())
            run.outputs += out
    return run
