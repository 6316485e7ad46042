"""The operational estimation chain: one KBF design, one post-processing setup, everywhere.

The services (kbf, lsq), the calibration (``railgrip calibrate``), the offline processing of
a recording and the fleet run all take their filter and estimator from here, so that what
was calibrated is what runs.

* Sensor noise assumed in operation: :meth:`railgrip.physics.sensors.SensorNoise.realistic`
  (10 um / 10 urad on displacements and yaw angles, ten times that on rates). ASSUMPTION.
* Kalman-Bucy filter: the paper's structure (eq. 13-32) with R matched to that noise
  (``KBFTuning.matched``) and the force-state intensity ``Q_FORCE`` (ours; the paper's 1e9
  with its R = 1e-8 is for noise-free data). Measured on the 12 paper cases at 100 Hz:
  R^2 of M_FF 0.987-0.998 and of F_FF 0.946-0.990 with 1e10, against 0.54-0.91 / <0.7 with
  the paper's Q at this noise (docs/NOTES.md).
* Post-processing: 5 s windows, 2 s averages (section 5), synchronisation on, an answer
  every ``REPORT_EVERY_S``; below ``EstimatorConfig.min_speed_mps`` (5 m/s) not estimating.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np

from railgrip.errors import ParameterError
from railgrip.estimation.adhesion import AdhesionEstimator, EstimatorConfig
from railgrip.estimation.classify import AdhesionClassifier
from railgrip.estimation.kbf import KBFTuning, SteadyStateKBF, design_filter
from railgrip.estimation.mufit import MU_GRID
from railgrip.physics.params import DEFAULT_SETUP
from railgrip.physics.sensors import SensorNoise
from railgrip.physics.track import GeometryLookup, TrackLookup

OPERATIONAL_NOISE = SensorNoise.realistic()
Q_FORCE = 1e10  # [N^2/s, (N m)^2/s] force-state intensity for the operational filter
# [s] interval between two adhesion estimates of a train in the streaming chain (lsq
# service, fleet offline chain). The 5 s window advances 10 % between two answers; every
# frame still updates the windows, so the answers are those an every-frame estimator gives
# at the same frames (the calibration uses every frame). Five times fewer messages for the
# lsq encoder, the router and the aggregator than one answer per 10-sample frame.
REPORT_EVERY_S = 0.5
ESTIMATOR_CONFIG = EstimatorConfig(report_every_s=REPORT_EVERY_S)
# Posterior a window's class needs (else unknown). Measured on scenarios/autumn.toml
# (offline chain): 0.90 -> 2 false alarms (8.2 per 1000 train-km), 0.97 -> 1 (4.1), 0.99 -> 1;
# demo.toml unchanged (0); recall 1.0 throughout.
MIN_CONFIDENCE = 0.97
# Squared Mahalanobis distance to the good class a low / vlow window needs (else unknown:
# good adhesion explains it as well; railgrip.estimation.classify). Measured on generated
# scenarios of the tuning seeds 1-6 (railgrip fleet generate; offline chain, 5 s windows):
# the windows classed low / vlow over an active patch (more than 20 % of the span on it, 2069
# windows) lie at 67.5 or more from the good class in 99 % (median 1080); those away from any
# patch (7, all on half-scale track at 19-32 m/s) at 13-43. 55 sits in that gap.
REJECT_GOOD_D2 = 55.0
# The smallest standard deviation of a feature's Gaussian in the calibration's condition
# cells (curves, braking), in stored units (railgrip.estimation.classify, "Resolution"): the
# friction fit's log mu0 is read on MU_GRID, one step of ln 1.133 = 0.125 apart, and the
# curve runs of one level fit the same node in every window (low: the 1 % floor, sd 0.029),
# so that a window partly over a patch, one or two nodes off, was an outlier to every class.
# Measured on the service profile's tuning seeds 1-8 (offline chain, cached estimates; with
# the slide evidence of braking outliers, Classifier._slid): docs/NOTES.md "Fleet picture in
# service". The straight constant-speed cells keep their Gaussians.
FEATURE_RESOLUTION = {"log_mu_fit": float(np.log(MU_GRID[1] / MU_GRID[0]))}


def operational_tuning(rate_hz: float = 100.0) -> KBFTuning:
    """Q and R of the operational filter at ``rate_hz``."""
    return KBFTuning.matched(OPERATIONAL_NOISE, rate_hz, q_force=Q_FORCE)


def operational_filter(rate_hz: float = 100.0, sensors: str = "ideal") -> SteadyStateKBF:
    """The sampled steady-state filter the kbf service runs for a frame's sensor set
    (:mod:`railgrip.sensorsets`; cached per rate and set, the same object however called):
    ``ideal`` the paper's design with the operational tuning, ``inertial``
    :data:`railgrip.estimation.inertial.OPERATIONAL`."""
    return _operational_filter(float(rate_hz), sensors)


@lru_cache(maxsize=8)
def _operational_filter(rate_hz: float, sensors: str) -> SteadyStateKBF:
    if sensors == "inertial":
        from railgrip.estimation.inertial import operational_filter as inertial_filter

        return inertial_filter(rate_hz)
    if sensors != "ideal":
        raise ParameterError(f"no operational filter for sensor set {sensors!r}")
    return design_filter(DEFAULT_SETUP, operational_tuning(rate_hz), rate_hz)


def make_estimator(
    classifier: AdhesionClassifier | None = None,
    track: TrackLookup | None = None,
    *,
    every_frame: bool = False,
    geometry: GeometryLookup | None = None,
) -> AdhesionEstimator:
    """A fresh per-train post-processor with the operational configuration.

    ``every_frame`` answers every frame instead of every ``REPORT_EVERY_S`` (calibration
    and accuracy statistics, which want every window; the answers are otherwise the same).
    ``geometry``: curvature and cant by route and chainage (default: ``track.geometry``
    where the lookup has one, as a :class:`railgrip.physics.track.TrackSet` does).
    """
    config = replace(ESTIMATOR_CONFIG, report_every_s=0.0) if every_frame else ESTIMATOR_CONFIG
    return AdhesionEstimator(classifier, track, config, DEFAULT_SETUP, geometry)


def load_classifier(feature_set: str = "with_track", path=None) -> AdhesionClassifier:
    """The classifier of calibration file ``path`` (default: the shipped
    ``railgrip/data/calibration_mk3.json``): a
    :class:`railgrip.estimation.classify.Classifier` of feature set ``feature_set``; the
    with-track one falls back on the without-track set's evidence of a slide where it
    cannot class a braking window (``Classifier.slide``; docs/NOTES.md "Normal service"),
    if the calibration has braking cells; both take :data:`FEATURE_RESOLUTION`."""
    from railgrip.estimation.classify import DEFAULT_PATH, Classifier, read_calibration

    doc = read_calibration(DEFAULT_PATH if path is None else path)
    kw = {
        "min_confidence": MIN_CONFIDENCE,
        "reject_good_d2": REJECT_GOOD_D2,
        "resolution": FEATURE_RESOLUTION,
    }
    fallback = None
    braking = (doc.get("conditions") or {}).get("braking_mps2", [0.0])
    if feature_set == "with_track" and len(braking) > 1 and "without_track" in doc["sets"]:
        fallback = Classifier(doc, feature_set="without_track", **kw)
    return Classifier(doc, feature_set=feature_set, slide_fallback=fallback, **kw)


def initial_state(f: SteadyStateKBF, y_first: np.ndarray) -> np.ndarray:
    """Warm start for a new train: the states its channels measure directly from its first
    measurement (the ideal set: every kinematic state), the rest and the forces 0."""
    return f.initial_state(1, np.asarray(y_first, dtype=float)[:, None])[:, 0]


def warm_up() -> None:
    """Load the numba-compiled kernels the estimator uses, so that a fresh lsq process does
    not stall its first frames on them (first calls, measured: the friction fit's ~170 ms,
    the ring buffers, AR(2) poles, d(x), the moment scan and the posterior 2-9 ms each)."""
    from railgrip.estimation.classify import warm_up as warm_classifier
    from railgrip.estimation.lsq import (
        AR2Window,
        GreyBoxWindow,
        MovingAverage,
        SlidingLeastSquares,
        ar2_features,
    )
    from railgrip.estimation.mufit import fit_mu
    from railgrip.estimation.sync import refine_offset_by_moment
    from railgrip.physics.track import Track

    z = np.zeros(4)
    fit_mu(z, z, z, z, z, 20.0, z + 1.0, z + 1.0)
    sls = SlidingLeastSquares(2, 3)
    sls.push(np.ones((4, 2)), np.ones(4))
    sls.push(np.ones((1, 2)), np.ones(1))
    sls.solution()
    MovingAverage(2).push_many(np.ones(3))
    ar2_features(0.5, 0.1, 100.0)
    r = np.arange(1.0, 5.0)
    AR2Window(window=3, average=2).push(r)
    GreyBoxWindow.from_setup(window=3, average=2).push(r, r, r, r, r, r, z, 20.0 + r)
    track = Track("warm-up", 0.0, 0.1, np.sin(np.arange(200.0)))
    track.d_at(np.array([0.5]))
    x = np.linspace(8.0, 12.0, 50)
    refine_offset_by_moment(x, np.cos(x), np.sin(2 * x), np.cos(3 * x), track.d_at)
    warm_classifier()
