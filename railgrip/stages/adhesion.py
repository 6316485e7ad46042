"""Creep estimates + track -> adhesion estimates: the post-processing stage (the ``lsq`` box).

Per train (keyed by ``(fleet, train)``) one :class:`railgrip.estimation.adhesion.AdhesionEstimator`
(position synchronisation, grey-box and friction fits with the track, AR(2) fit, classifier)
made by the stage's ``make`` (:meth:`AdhesionStage.of`: :func:`chain.make_estimator` with a
classifier and a track lookup), and the bookkeeping of its creep stream:

- every creep estimate updates the train's windows; an answer (an
  :class:`railgrip.records.AdhesionEstimate`) comes every ``chain.REPORT_EVERY_S`` once the
  window has filled, ``seq`` contiguous from 0 per train for the life of the stage;
- a creep estimate is marked as following a gap when samples are missing before it:
  ``sensor_seq`` did not follow the previous one's (sensor frames lost upstream, or the
  sensor stream restarted), or ``seq`` jumped (creep estimates lost) or restarted (``seq`` 0
  after a higher one: kbf restarted). The estimator is kept (the train is the same), only
  its windows see the gap. Counted as ``gaps_marked``;
- a track lookup that fails (TrackError: unknown route, chainage outside the data, no data
  fetched) is counted as ``track_unavailable`` (one per failed lookup) and the estimator
  carries on without d(x);
- ``restore`` holds synchronisation states (:meth:`AdhesionEstimator.sync_state`) to apply
  when their train's first creep estimate arrives (counted as ``sync_restored``);
- the classifier follows the creep estimate's sensor set (``CreepEstimate.sensors``,
  :func:`classifier_for`): ``make``'s classifier comes from a calibration fitted on the
  ideal set (:data:`CALIBRATED_SETS`), so a train on any other set gets
  :class:`Uncalibrated` in its place: every answer unknown (confidence 0, no mu, the
  features still computed), counted as ``no_calibration`` per answer and logged once per
  train. A train whose estimates change set gets a fresh estimator (``sensors_changed``:
  its windows held the other set's estimates).

The track is a :class:`railgrip.physics.track.TrackLookup` given to ``make``, read only
inside :func:`step`. Where d(x) comes from elsewhere (the track store over the bus), fetch
:meth:`AdhesionStage.track_span` of the creep estimate before stepping it: the step itself
never waits.
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from railgrip.errors import ParameterError
from railgrip.estimation import chain
from railgrip.estimation.adhesion import AdhesionEstimator
from railgrip.estimation.classify import AdhesionClassifier
from railgrip.physics.track import TrackLookup
from railgrip.records import UNKNOWN, AdhesionEstimate, CreepEstimate
from railgrip.sensorsets import DEFAULT_SENSORS, SENSOR_SETS

__all__ = [
    "CALIBRATED_SETS",
    "NO_CALIBRATION",
    "AdhesionStage",
    "TrainAdhesion",
    "Uncalibrated",
    "classifier_for",
    "step",
]

_log = logging.getLogger(__name__)

#: the sensor sets (railgrip.sensorsets) with a calibration: the shipped
#: ``calibration_mk3.json`` and every file of ``railgrip calibrate`` are fitted on runs of the
#: ideal set, so the classifier loaded from one (:func:`chain.load_classifier`) is that set's.
#: Another set's features lie elsewhere (docs/NOTES.md "Inertial sensors": with track, the
#: grey-box features change sign; without, the AR(2) damping moves by up to 0.5) and the
#: ideal set's Gaussians would misread them.
CALIBRATED_SETS: tuple[str, ...] = ("ideal",)
#: the counter (and the logged reason) of an answer left unknown for want of a calibration
NO_CALIBRATION = "no_calibration"


class Uncalibrated:
    """The classifier of a sensor set without a calibration: every window unknown, no mu,
    confidence 0 (:data:`NO_CALIBRATION`)."""

    reason = NO_CALIBRATION

    def __init__(self, sensors: str):
        self.sensors = sensors

    def classify(self, features, speed_mps, **conditions) -> tuple[str, float | None, float]:
        return UNKNOWN, None, 0.0

    def __repr__(self) -> str:
        return f"Uncalibrated({self.sensors!r})"


def classifier_for(
    sensors: str, calibrated: AdhesionClassifier | None
) -> AdhesionClassifier | None:
    """The classifier of a train on sensor set ``sensors`` given ``calibrated``, a classifier
    of a calibration fitted on the ideal set (None: AR(2) features only, nothing classified
    on any set): ``calibrated`` for a set of :data:`CALIBRATED_SETS`, else
    :class:`Uncalibrated` (never the ideal set's Gaussians on another set's features)."""
    if sensors not in SENSOR_SETS:
        raise ParameterError(f"unknown sensor set {sensors!r}; one of {', '.join(SENSOR_SETS)}")
    if calibrated is None or sensors in CALIBRATED_SETS:
        return calibrated
    return Uncalibrated(sensors)


@dataclass
class TrainAdhesion:
    """One train's estimator and the creep stream it has seen."""

    estimator: AdhesionEstimator
    #: seq and sensor_seq of the last creep estimate processed
    creep_seq: int | None = None
    sensor_seq: int | None = None
    #: the sensor set of its creep estimates
    sensors: str = DEFAULT_SENSORS

    @property
    def calibrated(self) -> bool:
        """False when its answers are unknown for want of its set's calibration."""
        return not isinstance(self.estimator.classifier, Uncalibrated)


@dataclass
class AdhesionStage:
    """Per-train estimators keyed by ``(fleet, train)``, and how to make a new one.

    ``make()`` returns a fresh estimator (its classifier the ideal set's; :func:`step` puts
    the train's set's in its place). ``count(name, n)`` receives the event counts
    (``gaps_marked``, ``track_unavailable``, ``sync_restored``, ``no_calibration``,
    ``sensors_changed``; the lsq service passes its Engine's ``count``, by default they add
    up in ``counts``).
    """

    make: Callable[[], AdhesionEstimator]
    trains: dict[tuple[str, str], TrainAdhesion] = field(default_factory=dict)
    restore: dict[tuple[str, str], dict] = field(default_factory=dict)
    counts: collections.Counter = field(default_factory=collections.Counter)
    count: Callable[[str, int], None] | None = None

    def __post_init__(self):
        if self.count is None:
            counts = self.counts

            def count(name: str, n: int = 1) -> None:
                counts[name] += n

            self.count = count

    @classmethod
    def of(
        cls, classifier: AdhesionClassifier | None = None, track: TrackLookup | None = None
    ) -> AdhesionStage:
        """A stage whose estimators are :func:`chain.make_estimator` with ``classifier`` and
        ``track`` (None: AR(2) features only)."""
        return cls(make=lambda: chain.make_estimator(classifier, track))

    def train(self, fleet: str, train: str, sensors: str = DEFAULT_SENSORS) -> TrainAdhesion:
        """The train's entry, made (and its saved synchronisation applied) on first sight or
        when its sensor set changes, its classifier that of its set (:func:`classifier_for`)."""
        key = (fleet, train)
        ta = self.trains.get(key)
        if ta is not None and ta.sensors != sensors:
            self.count("sensors_changed", 1)
            _log.info("%s/%s: sensor set %s -> %s, a fresh estimator", *key, ta.sensors, sensors)
            ta = None
        if ta is None:
            e = self.make()
            e.classifier = classifier_for(sensors, e.classifier)
            ta = TrainAdhesion(e, sensors=sensors)
            if not ta.calibrated:
                _log.warning(
                    "%s/%s: sensor set %r has no calibration (calibrated: %s); its adhesion "
                    "estimates are unknown (%s)",
                    *key,
                    sensors,
                    ", ".join(CALIBRATED_SETS),
                    NO_CALIBRATION,
                )
            saved = self.restore.pop(key, None)
            if saved is not None:
                ta.estimator.restore_sync(saved)
                self.count("sync_restored", 1)
            self.trains[key] = ta
        return ta

    def forget(self, fleet: str, train: str) -> None:
        """Drop a train's estimator (a fresh one, synchronising again, on its next estimate)."""
        self.trains.pop((fleet, train), None)
        self.restore.pop((fleet, train), None)

    def track_span(self, est: CreepEstimate) -> tuple[float, float] | None:
        """The chainage range [m] of ``est.route`` whose d(x) :func:`step` of ``est`` may read
        (:meth:`AdhesionEstimator.track_span`), or None when the estimator has no track."""
        return self.train(est.fleet, est.train, est.sensors).estimator.track_span(est)

    def sync_states(self) -> dict[tuple[str, str], dict]:
        """Every train's current synchronisation (trains without a lock keep a restored one)."""
        out = dict(self.restore)
        for key, ta in self.trains.items():
            s = ta.estimator.sync_state()
            if s is not None:
                out[key] = s
        return out


def step(stage: AdhesionStage, est: CreepEstimate) -> tuple[AdhesionStage, AdhesionEstimate | None]:
    """Post-process one creep estimate -> ``(stage, the train's answer or None)`` (no answer
    until the train's window has filled, then one every ``chain.REPORT_EVERY_S``)."""
    ta = stage.train(est.fleet, est.train, est.sensors)
    gap = ta.creep_seq is not None and (
        est.seq != ta.creep_seq + 1 or est.sensor_seq != ta.sensor_seq + 1
    )
    if gap:
        stage.count("gaps_marked", 1)
    e = ta.estimator
    errors_before = e.track_errors
    answer = e.push(est, gap=gap)
    ta.creep_seq, ta.sensor_seq = est.seq, est.sensor_seq
    if e.track_errors != errors_before:
        stage.count("track_unavailable", e.track_errors - errors_before)
    if answer is not None and answer.estimating and not ta.calibrated:
        stage.count(NO_CALIBRATION, 1)
    return stage, answer
