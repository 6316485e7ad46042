r"""Interpretation: adhesion features -> class (good / low / vlow / unknown), mu, confidence.

Calibrated from simulation, not hand-set (docs/MODEL.md "Interpretation"): ``railgrip calibrate``
simulates the Mk.3 over a grid of speeds, irregularity scales, adhesion levels and seeds,
runs the Kalman-Bucy filter and :class:`railgrip.estimation.adhesion.AdhesionEstimator`
on the noisy measurements, and stores, for each cell of a grid of speeds and irregularity
excitations (the three scales) and each class, the mean and covariance of the feature vector
(quadratic discriminant analysis). The calibration is a JSON data file
(``railgrip/data/calibration_mk3.json``).

Classes are the ones the physics can separate in normal running: *good* (dry or wet: same
initial creep slope, no saturation, paper Figure 2), *low* and *vlow*.

At run time, for a window at speed V whose front wheelset moved laterally by ``e`` RMS (the
excitation the track gave it), the class-conditional Gaussians are interpolated linearly in
V and in log e between the nearest grid cells (clamped at the grid's ends; a window whose
speed changes takes the mean of its samples' interpolations, so that the calibration follows
the measured speed sample by sample), and

.. math::

    P(c \mid \phi) \propto \mathcal{N}(\phi; \mu_c(V), \Sigma_c(V))

with equal priors.

Curves and braking change every class's features (a steady creepage partly saturates even
dry rail; a brake's longitudinal creepage takes lateral stiffness from wet rail), so the
calibration may carry two more axes, the *conditions* (docs/NOTES.md "Normal service"):

* ``curve_creepage`` [-]: the front wheelset's steady creepage in the curve, the magnitude
  of :math:`(s_x, s_y)` of the linear model settled at the track's curvature and cant and
  the train's speed (:meth:`railgrip.estimation.adhesion.CurvingBias.creepage`), 0 on
  straight track;
* ``braking_mps2`` [m/s^2]: the deceleration the train brakes with, measured from its speed
  samples (the Mk.3 coach is a trailer: accelerating loads none of its wheels), 0 at
  constant speed.

Each sample of a window then has weights in the (curve creepage, braking, speed) grid
(trilinear, clamped at the speed grid's ends; outside the condition grids the answer is
``unknown``, up to ``TOP_SLACK`` above a top node counting as the node, the speed's too), the
window takes their mean, and the Gaussians are the weighted sums of the cells'. The
straight, constant-speed cells are the (0, 0) condition: a straight window at
constant speed is classified exactly as without the conditions. A cell may be uncalibrated
(the calibration did not run there); a window with weight on one is ``unknown``.

The reported class is the most probable one, ``confidence`` its
posterior, and ``mu_estimate`` the posterior-weighted mean of the true friction coefficient
seen in each class's calibration runs. The answer is ``unknown`` (confidence 0, mu None)
when the speed or a condition is outside the calibrated range or on an uncalibrated cell,
a feature is missing, the excitation
(RMS lateral displacement of the front wheelset) is below the smallest calibrated one, the
feature vector is an outlier for every class (squared Mahalanobis distance above the
chi-square point, 1 - 1e-7), or no class reaches ``min_confidence``: the features of two classes
overlap at this excitation and the level cannot be told. A window is low or vlow only where
good adhesion does not explain it as well: with ``reject_good_d2`` set, the answer is
``unknown`` unless the squared Mahalanobis distance of the features to the good class's
Gaussian exceeds it. Where the contact does not saturate (slow trains on half-scale track)
the friction fit is only a lower bound and the features of dry and low rail lie together;
the posterior of the tails between the calibrated Gaussians can still pass
``min_confidence`` there, and this test turns such windows into ``unknown``.

*Resolution.* A feature read on a grid has a spread of at least a grid step, whatever the
calibration runs show: the friction fit's mu0 lies on
:data:`railgrip.estimation.mufit.MU_GRID`, and the curve and braking runs of one level fit
the same node in nearly every window. With ``resolution`` (a standard deviation per feature
name, stored units) each class's variance of that feature is at least its square in the
condition cells (the straight, constant-speed cells keep the calibration's Gaussians), so
that a window one or two nodes off a class's fit (a window partly over a patch, a patch
shorter than the window) is no outlier to every class for it.

*Slides.* A braking window this set cannot class (no class calibrated on its cells, its
features missing, or an outlier to every class: where the calibration's low and very low
runs slid, their features are missing and those classes uncalibrated, so a partial slide's
features lie far from every class left) takes ``slide_fallback``'s evidence of a slide
(:meth:`Classifier.slide`) where it has one.

Two feature sets, ``with_track`` (grey-box, needs synchronised track data) and
``without_track`` (AR(2) of the estimated moment only), each with its own calibration.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numba
import numpy as np
from scipy.stats import chi2

from railgrip.errors import ConfigError, ParameterError
from railgrip.records import CLASSIFIER_CLASSES, LOW_CLASSES

#: feature names of each feature set (keys of AdhesionEstimate.features)
FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "with_track": ("f22", "log_mu_fit", "log_saturation"),
    "without_track": ("pole_freq_hz_avg", "pole_damping_avg"),
}
#: scale of each feature in the stored statistics (f22 in MN keeps covariances well-scaled)
FEATURE_UNITS: dict[str, float] = {"f22": 1e6}
DEFAULT_PATH = Path(__file__).resolve().parents[1] / "data" / "calibration_mk3.json"
FORMAT = "railgrip-calibration/3"
#: formats :class:`Classifier` reads (2: speed x excitation only, the (0, 0) condition)
READABLE_FORMATS = ("railgrip-calibration/2", FORMAT)
#: the condition axes of a calibration, in the order of its cells' first two indices
CONDITIONS = ("curve_creepage", "braking_mps2")
#: [-] relative margin above the top node of the speed grid and of each condition grid that
#: still counts as the node: all three come from the measured speed, whose odometer scale
#: error (wheel wear, up to ~1 %, ASSUMPTION) lifts a train at exactly the top speed, the
#: top node's deceleration or a curve's creepage node just above it; beyond the margin the
#: window is unknown
TOP_SLACK = 0.02
#: why a window is unknown (:meth:`Classifier.decide`), in the order the tests run
UNKNOWN_REASONS = (
    "speed",
    "condition",
    "uncalibrated",
    "excitation",
    "missing",
    "outlier",
    "ambiguous",
    "good_gate",
)


def feature_vector(features: dict, names: tuple[str, ...]) -> np.ndarray | None:
    """The named features as a vector (in stored units), or None if any is missing."""
    out = []
    for n in names:
        if n == "log_mu_fit":
            v = features.get("mu_fit")
            v = math.log(v) if v is not None and v > 0 else None
        elif n == "log_saturation":  # offset keeps the unsaturated (~0) case finite
            v = features.get("saturation")
            v = math.log(v + 0.01) if v is not None and v > -0.01 else None
        else:
            v = features.get(n)
        if v is None or not math.isfinite(v):
            return None
        out.append(float(v) / FEATURE_UNITS.get(n, 1.0))
    return np.array(out)


class AdhesionClassifier(Protocol):
    """What :class:`railgrip.estimation.adhesion.AdhesionEstimator` asks of a classifier.

    ``classify(features, speed_mps)`` takes one window's features (the names of
    ``AdhesionEstimate.features``; a value is None where it could not be computed) and the
    window's speed [m/s] (one number, or its samples: the speed the window was measured at,
    sample by sample); where the window is in a curve or braking the estimator adds the
    :data:`CONDITIONS` as keywords, their values sample by sample. It returns ``(class,
    mu_estimate, confidence)``: a class of :data:`railgrip.records.ADHESION_CLASSES`, the
    friction coefficient [-] or None, and a confidence in [0, 1]. :class:`Classifier` is
    the calibrated one (:func:`railgrip.estimation.chain.load_classifier`).
    """

    def classify(
        self, features: Mapping[str, float | None], speed_mps: float | np.ndarray, **conditions
    ) -> tuple[str, float | None, float]: ...


@dataclass(frozen=True)
class ClassModel:
    """Gaussians of one class on the calibration grid's cells (curve creepage x braking x
    speed, flattened in that order) x excitation; NaN in an uncalibrated cell."""

    mean: np.ndarray  # (n_cells, n_exc, k)
    cov: np.ndarray  # (n_cells, n_exc, k, k)
    mu_true: float  # mean true friction coefficient in the class's calibration runs [-]


@numba.njit(cache=True)
def _bracket(grid, v):  # pragma: no cover - compiled
    """Indices and weight of linear interpolation in a sorted grid, clamped at the ends."""
    n = grid.shape[0]
    if v <= grid[0]:
        return 0, 0, 0.0
    if v >= grid[n - 1]:
        return n - 1, n - 1, 0.0
    j = np.searchsorted(grid, v) - 1
    return j, j + 1, (v - grid[j]) / (grid[j + 1] - grid[j])


@numba.njit(cache=True)
def _cell_weights(cgrid, bgrid, speeds, C, B, V, w):  # pragma: no cover - compiled
    """``w`` (n_c * n_b * n_speeds,): the mean over the samples of each one's trilinear
    interpolation weights in the (curve creepage ``C``, braking ``B``, speed ``V``) grid,
    flattened in that order (each axis clamped at its ends). One condition cell (straight,
    constant speed): the speed weights alone, the two of a constant speed's bracket; for a
    window whose speed or conditions change, the calibration follows them sample by
    sample."""
    w[:] = 0.0
    nb, nv = bgrid.shape[0], speeds.shape[0]
    for q in range(V.shape[0]):
        c0, c1, wc = _bracket(cgrid, C[q])
        b0, b1, wb = _bracket(bgrid, B[q])
        v0, v1, wv = _bracket(speeds, V[q])
        for ic, fc in ((c0, 1.0 - wc), (c1, wc)):
            if fc == 0.0:
                continue
            for ib, fb in ((b0, 1.0 - wb), (b1, wb)):
                if fb == 0.0:
                    continue
                base = (ic * nb + ib) * nv
                w[base + v0] += fc * fb * (1.0 - wv)
                w[base + v1] += fc * fb * wv
    w /= V.shape[0]


@numba.njit(cache=True)
def _speed_weights(speeds, V, w):  # pragma: no cover - compiled
    """:func:`_cell_weights` at the (0, 0) condition: ``w`` (n_speeds,) the mean over the
    samples ``V`` of each one's linear interpolation weights in the speed grid."""
    z = np.zeros(1)
    _cell_weights(z, z, speeds, np.zeros(V.shape[0]), np.zeros(V.shape[0]), V, w)


@numba.njit(cache=True)
def _qda(wsp, log_exc, means, covs, lx, phi, post):  # pragma: no cover - compiled
    """Posteriors (into ``post``) and the smallest squared Mahalanobis distance of ``phi``.

    ``means`` (n_classes, n_cells, n_exc, k), ``covs`` (..., k, k): each class's Gaussian
    is the weighted sum over the cells (``wsp``, :func:`_cell_weights`; one sample at one
    condition: between the two speed cells around it), then interpolated linearly in log
    excitation ``lx`` (the cells' log excitations weighted alike), equal priors.
    Covariances are positive definite (sample covariances plus a diagonal floor, and convex
    combinations of them): Cholesky.
    """
    ns = wsp.shape[0]
    e = np.zeros(log_exc.shape[1])
    for i in range(ns):
        if wsp[i] != 0.0:
            e += wsp[i] * log_exc[i]
    order = np.argsort(e)
    j0, j1, we = _bracket(e[order], lx)
    j0, j1 = order[j0], order[j1]
    nc, k = means.shape[0], means.shape[3]
    logp = np.empty(nc)
    d2min = np.inf
    L = np.zeros((k, k))
    z = np.empty(k)
    for c in range(nc):
        m0 = np.zeros(k)
        m1 = np.zeros(k)
        c0 = np.zeros((k, k))
        c1 = np.zeros((k, k))
        for i in range(ns):
            wi = wsp[i]
            if wi != 0.0:
                m0 += wi * means[c, i, j0]
                m1 += wi * means[c, i, j1]
                c0 += wi * covs[c, i, j0]
                c1 += wi * covs[c, i, j1]
        diff = phi - ((1 - we) * m0 + we * m1)
        cov = (1 - we) * c0 + we * c1
        logdet = 0.0
        for i in range(k):  # cov = L L^T, then L z = diff
            for j in range(i + 1):
                acc = cov[i, j]
                for q in range(j):
                    acc -= L[i, q] * L[j, q]
                if i == j:
                    L[i, i] = np.sqrt(acc)
                    logdet += 2.0 * np.log(L[i, i])
                else:
                    L[i, j] = acc / L[j, j]
            acc = diff[i]
            for q in range(i):
                acc -= L[i, q] * z[q]
            z[i] = acc / L[i, i]
        d2 = 0.0
        for i in range(k):
            d2 += z[i] * z[i]
        d2min = min(d2min, d2)
        logp[c] = -0.5 * d2 - 0.5 * logdet
    top = logp.max()
    tot = 0.0
    for c in range(nc):
        post[c] = np.exp(logp[c] - top)
        tot += post[c]
    for c in range(nc):
        post[c] /= tot
    return d2min


def warm_up() -> None:
    """Load the compiled posterior (:func:`_qda`) before the first window needs it."""
    post = np.empty(1)
    w = np.empty(2)
    z = np.zeros(1)
    _cell_weights(z, z, np.array([1.0, 2.0]), z, z, np.array([1.5]), w)
    _qda(w, np.zeros((2, 2)), np.zeros((1, 2, 2, 1)), np.ones((1, 2, 2, 1, 1)), 0.0, z, post)


class Classifier:
    """Calibrated quadratic discriminant over one feature set (see the module docstring)."""

    def __init__(
        self,
        calibration: dict,
        feature_set: str = "with_track",
        min_confidence: float = 0.9,
        reject_good_d2: float | None = None,
        slide_fallback: Classifier | None = None,
        resolution: Mapping[str, float] | None = None,
    ):
        if calibration.get("format") not in READABLE_FORMATS:
            raise ConfigError(
                f"calibration format {calibration.get('format')!r} is not {FORMAT!r}; "
                "regenerate it with `railgrip calibrate`"
            )
        if feature_set not in calibration["sets"]:
            raise ConfigError(f"calibration has no feature set {feature_set!r}")
        cal = calibration["sets"][feature_set]
        if not cal["classes"] or not set(cal["classes"]) <= set(CLASSIFIER_CLASSES):
            raise ConfigError(
                f"calibration set {feature_set!r} has classes {sorted(cal['classes'])}, "
                f"expected some of {list(CLASSIFIER_CLASSES)}; regenerate it with "
                "`railgrip calibrate`"
            )
        self.feature_set = feature_set
        self.names = tuple(cal["features"])
        k = len(self.names)
        self.speeds = np.array(calibration["speeds_mps"], dtype=float)
        cond = calibration.get("conditions") or {}
        #: the condition grids (module docstring); [0] where the calibration has no such axis
        self.grids = {c: np.array(cond.get(c, [0.0]), dtype=float) for c in CONDITIONS}
        for c, g in self.grids.items():
            if g.ndim != 1 or g.size == 0 or g[0] != 0.0 or np.any(np.diff(g) <= 0):
                raise ConfigError(
                    f"calibration condition {c} must be an increasing grid from 0, got {g.tolist()}"
                )
        shape = (*(g.size for g in self.grids.values()), self.speeds.size)
        self.n_cells = int(np.prod(shape))
        # the stored arrays' leading axes: (curve, braking, speed), or speed alone
        lead = shape if cond else (self.speeds.size,)
        n_exc = len(_first_list(calibration["excitation_m"], len(lead)))
        exc = _nan(calibration["excitation_m"], (*lead, n_exc))
        #: (n_cells, n_exc) log of the RMS front-wheelset displacement of each grid cell
        self.log_exc = np.log(exc.reshape(self.n_cells, n_exc))
        self.min_excitation = float(calibration["min_excitation_m"])
        self.min_confidence = float(min_confidence)
        self.models = {}
        for c, m in cal["classes"].items():
            mean = _nan(m["mean"], (*lead, n_exc, k)).reshape(self.n_cells, n_exc, k)
            cov = _nan(m["cov"], (*lead, n_exc, k, k)).reshape(self.n_cells, n_exc, k, k)
            self.models[c] = ClassModel(mean, cov, float(m["mu_true"]))
        self._classes = tuple(self.models)
        #: (n_classes, n_cells) the cells each class has statistics for (a class that gives
        #: no features under a condition, e.g. rail so slippery that braking slides the
        #: axle, has none there and takes no part in a window weighted on such a cell)
        self.calibrated = np.stack(
            [
                np.all(np.isfinite(self.log_exc), axis=1)
                & np.all(np.isfinite(m.mean), axis=(1, 2))
                & np.all(np.isfinite(m.cov), axis=(1, 2, 3))
                for m in self.models.values()
            ]
        )
        self._outlier = float(chi2.ppf(1 - 1e-7, len(self.names)))
        if reject_good_d2 is not None and not (
            isinstance(reject_good_d2, int | float) and reject_good_d2 > 0
        ):
            raise ConfigError(f"reject_good_d2 must be None or > 0, got {reject_good_d2!r}")
        #: a window is low / vlow only if its squared Mahalanobis distance to the good class
        #: is above this (None: no such test; module docstring)
        self.reject_good_d2 = None if reject_good_d2 is None else float(reject_good_d2)
        #: where this set cannot class a braking window (no class calibrated on its cells, no
        #: features: the synchronisation lost in a slide, or an outlier to every class),
        #: this classifier's (the without-track set's) evidence of a slide: :meth:`slide`
        self.slide_fallback = slide_fallback
        # uncalibrated cells carry harmless numbers (never weighted for their class)
        eye = np.broadcast_to(np.eye(k), (self.n_cells, n_exc, k, k))
        self._means = np.stack(
            [
                np.where(ok[:, None, None], m.mean, 0.0)
                for ok, m in zip(self.calibrated, self.models.values(), strict=True)
            ]
        )
        self._covs = np.stack(
            [
                np.where(ok[:, None, None, None], m.cov, eye)
                for ok, m in zip(self.calibrated, self.models.values(), strict=True)
            ]
        )
        #: [stored units] the smallest standard deviation of each named feature in the
        #: condition cells (module docstring, "Resolution")
        self.resolution = dict(resolution or {})
        for name, sd in self.resolution.items():
            if name not in self.names:
                continue  # the other feature set's
            if not (isinstance(sd, int | float) and math.isfinite(sd) and sd > 0):
                raise ConfigError(f"resolution of {name} must be a number > 0, got {sd!r}")
            i = self.names.index(name)
            cond = slice(self.speeds.size, None)  # every cell but the (0, 0) condition's
            var = self._covs[:, cond, :, i, i]
            self._covs[:, cond, :, i, i] = np.maximum(var, float(sd) ** 2)
        self._log_exc = np.where(np.isfinite(self.log_exc), self.log_exc, 0.0)
        self._good: Classifier | None = None
        if "good" in self.models and len(self.models) > 1:
            self._good = self._only("good")

    def _only(self, c: str) -> Classifier:
        """This classifier with class ``c`` alone: its :meth:`posterior`'s distance is the
        squared Mahalanobis distance to ``c``'s Gaussian."""
        sub = copy.copy(self)
        i = self._classes.index(c)
        sub.models = {c: self.models[c]}
        sub._classes = (c,)
        sub._means = np.ascontiguousarray(self._means[i : i + 1])
        sub._covs = np.ascontiguousarray(self._covs[i : i + 1])
        sub.calibrated = self.calibrated[i : i + 1]
        sub._good = None
        return sub

    @classmethod
    def load(cls, path: str | Path = DEFAULT_PATH, **kw) -> Classifier:
        return cls(read_calibration(path), **kw)

    def _in_speed_grid(self, v: np.ndarray) -> bool:
        """Whether the speed samples ``v`` [m/s] lie in the speed grid: from 1e-9 below its
        first node to :data:`TOP_SLACK` above its last."""
        return bool(
            v.size
            and self.speeds[0] - 1e-9 <= v.min()
            and v.max() <= self.speeds[-1] * (1.0 + TOP_SLACK)
        )

    def weights(self, V, **conditions) -> np.ndarray | None:
        """(n_cells,) the window's mean interpolation weights over the grid's cells, for its
        speed samples ``V`` [m/s] and the :data:`CONDITIONS` sample by sample (one number or
        one per sample; absent: 0); None where a value lies outside its grid (the speed
        grid from 1e-9 below its first node, each grid to :data:`TOP_SLACK` above its top
        node, where a value counts as the node)."""
        v = np.atleast_1d(np.asarray(V, dtype=float))
        if not self._in_speed_grid(v):
            return None
        vals = []
        for c in CONDITIONS:
            x = conditions.get(c)
            if x is None:  # absent: 0 throughout, inside every grid
                vals.append(np.zeros(v.shape))
                continue
            x = np.broadcast_to(np.asarray(x, float), v.shape)
            g = self.grids[c]
            top = g[-1] * (1.0 + TOP_SLACK)
            if not (np.all(np.isfinite(x)) and x.min() >= -1e-12 and x.max() <= top):
                return None
            vals.append(np.ascontiguousarray(x))
        w = np.empty(self.n_cells)
        _cell_weights(
            self.grids[CONDITIONS[0]], self.grids[CONDITIONS[1]], self.speeds, *vals, v, w
        )
        return w

    def posterior(self, phi: np.ndarray, V, log_exc: float, **conditions):
        """Class posteriors and the smallest squared Mahalanobis distance.

        ``V`` [m/s]: the window's speed, one number or its samples; ``conditions`` as
        :meth:`weights`. Each class's mean and covariance are the cells' weighted by
        :meth:`weights`, then interpolated in log excitation between the nearest cells
        (:func:`_qda`, compiled: this runs for every window of every train). Raises
        ParameterError where :meth:`weights` is None or weighs an uncalibrated cell."""
        w = self.weights(V, **conditions)
        active = None if w is None else self._active(w)
        if active is None or not active.any():
            raise ParameterError("the window lies outside the calibrated cells")
        return self._posterior(phi, w, log_exc, active)

    def _active(self, w: np.ndarray) -> np.ndarray:
        """(n_classes,) the classes calibrated on every cell that ``w`` weighs."""
        return ~np.any(~self.calibrated & (w != 0.0), axis=1)

    def _posterior(self, phi, w, log_exc, active):
        if active.all():
            classes, means, covs = self._classes, self._means, self._covs
        else:
            i = np.flatnonzero(active)
            classes = tuple(self._classes[j] for j in i)
            means, covs = np.ascontiguousarray(self._means[i]), np.ascontiguousarray(self._covs[i])
        post = np.empty(len(classes))
        d2min = _qda(
            w, self._log_exc, means, covs, float(log_exc), np.asarray(phi, dtype=float), post
        )
        return dict(zip(classes, post.tolist(), strict=True)), d2min

    def classify(self, features: dict, speed_mps, **conditions) -> tuple[str, float | None, float]:
        """(class, mu_estimate, confidence) for one window's features; ``speed_mps`` [m/s]
        its speed, one number or the window's samples, ``conditions`` its
        :data:`CONDITIONS` (absent: 0), each within the calibrated range."""
        return self.decide(features, speed_mps, **conditions)[:3]

    def decide(
        self, features: dict, speed_mps, **conditions
    ) -> tuple[str, float | None, float, str | None]:
        """:meth:`classify`'s answer and, where it is unknown, why (one of
        :data:`UNKNOWN_REASONS`; None for a class, "slide" for the low of
        :attr:`slide_fallback`'s :meth:`slide`)."""
        v = np.atleast_1d(np.asarray(speed_mps, dtype=float))
        if not self._in_speed_grid(v):
            return "unknown", None, 0.0, "speed"
        w = self.weights(v, **conditions)
        if w is None:
            return "unknown", None, 0.0, "condition"
        active = self._active(w)
        if not active.any():
            return self._slid(features, v, conditions, "uncalibrated")
        exc = features.get("excitation_m")
        if exc is None or not exc >= self.min_excitation:
            return "unknown", None, 0.0, "excitation"
        phi = feature_vector(features, self.names)
        if phi is None:
            return self._slid(features, v, conditions, "missing")
        post, d2 = self._posterior(phi, w, math.log(exc), active)
        if d2 > self._outlier:
            return self._slid(features, v, conditions, "outlier")
        best = max(post, key=post.get)
        mu = sum(p * self.models[c].mu_true for c, p in post.items())
        if post[best] < self.min_confidence:
            return "unknown", None, 0.0, "ambiguous"
        if best in LOW_CLASSES and self.reject_good_d2 is not None and self._good is not None:
            if "good" not in post:  # good not calibrated here: it cannot be rejected
                return "unknown", None, 0.0, "good_gate"
            _, d2_good = self._good._posterior(phi, w, math.log(exc), np.ones(1, dtype=bool))
            if not d2_good > self.reject_good_d2:  # good adhesion explains the window too
                return "unknown", None, 0.0, "good_gate"
        return best, mu, post[best], None

    def _slid(self, features: dict, v: np.ndarray, conditions: dict, reason: str):
        """A braking window this set cannot class (``reason``: no class calibrated on its
        cells, its features missing, or an outlier to every class): :attr:`slide_fallback`'s
        :meth:`slide` where it finds one, else unknown for ``reason``."""
        b = conditions.get("braking_mps2")
        if self.slide_fallback is not None and b is not None and np.max(b) > 0.0:
            got = self.slide_fallback.slide(features, v, **conditions)
            if got is not None:
                return got
        return "unknown", None, 0.0, reason

    def slide(self, features: dict, speed_mps, **conditions):
        """("low", mu, confidence, "slide") where this classifier's features say the window's
        axle slides, else None: low and very low together reach ``min_confidence`` (braking
        slides both alike: their features cannot tell them apart, only that adhesion is
        below what the brake asks), the features are no outlier and lie beyond
        ``reject_good_d2`` of good adhesion. ``mu`` is the posterior-weighted mean of the
        two classes' friction."""
        v = np.atleast_1d(np.asarray(speed_mps, dtype=float))
        w = self.weights(v, **conditions)
        exc = features.get("excitation_m")
        phi = feature_vector(features, self.names)
        if w is None or phi is None or exc is None or not exc >= self.min_excitation:
            return None
        active = self._active(w)
        names = [c for c, a in zip(self._classes, active, strict=True) if a]
        if "good" not in names or not set(LOW_CLASSES) & set(names):
            return None
        post, d2 = self._posterior(phi, w, math.log(exc), active)
        p_low = sum(p for c, p in post.items() if c in LOW_CLASSES)
        if d2 > self._outlier or p_low < self.min_confidence:
            return None
        gate = self.reject_good_d2
        if gate is not None:
            _, d2_good = self._good._posterior(phi, w, math.log(exc), np.ones(1, dtype=bool))
            if not d2_good > gate:
                return None
        mu = sum(p * self.models[c].mu_true for c, p in post.items() if c in LOW_CLASSES) / p_low
        return "low", mu, min(1.0, p_low), "slide"  # the sum may round above 1


def _nan(x, shape: tuple[int, ...]) -> np.ndarray:
    """A nested list as an array of ``shape``, None (an uncalibrated cell in JSON) at any
    depth as NaN."""
    if x is None:
        return np.full(shape, np.nan)
    if not shape:
        return np.asarray(float(x))
    if len(x) != shape[0]:
        raise ConfigError(f"calibration: an array of {len(x)} where {shape[0]} belong")
    return np.stack([_nan(v, shape[1:]) for v in x])


def _first_list(x, depth: int):
    """The first list ``depth`` levels into a nested list (skipping None cells)."""
    if depth == 0:
        return x
    for v in x:
        if v is not None:
            got = _first_list(v, depth - 1)
            if got is not None:
                return got
    return None


def read_calibration(path: str | Path = DEFAULT_PATH) -> dict:
    """The calibration document of file ``path`` (a ConfigError naming it if unreadable)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(
            f"cannot read calibration {path}: {exc}; regenerate it with `railgrip calibrate`"
        ) from None


def fit_calibration(
    samples: dict[str, list[list[dict[str, list[np.ndarray]]]]],
    excitation: list[list[float]],
    mu_true: dict[str, float],
    speeds: list[float],
    min_excitation_m: float,
    meta: dict,
) -> dict:
    """Build the calibration document from feature samples.

    ``samples[feature_set][i_speed][i_exc][class]`` lists feature vectors of one grid cell
    (a speed and an irregularity scale); ``excitation[i_speed][i_exc]`` is the cell's typical
    RMS front-wheelset displacement [m]. Every cell needs ``k + 2`` samples of every class.
    """
    doc = {
        "format": FORMAT,
        "speeds_mps": list(speeds),
        "excitation_m": excitation,
        "min_excitation_m": min_excitation_m,
        "meta": meta,
        "sets": {},
    }
    for fs, grid in samples.items():
        classes = {}
        for c in CLASSIFIER_CLASSES:
            means = [[None] * len(grid[0]) for _ in grid]
            covs = [[None] * len(grid[0]) for _ in grid]
            for i, row in enumerate(grid):
                for j, cell in enumerate(row):
                    X = np.array(cell[c])
                    k = len(FEATURE_SETS[fs])
                    if X.ndim != 2 or X.shape[0] < k + 2:
                        raise ConfigError(f"calibration: too few samples for {fs}/{i}/{j}/{c}")
                    # a floor on the spread keeps a near-deterministic feature from making
                    # the discriminant overconfident (1 % of its magnitude)
                    floor = np.diag((0.01 * np.abs(X.mean(axis=0)) + 1e-6) ** 2)
                    means[i][j] = X.mean(axis=0).tolist()
                    covs[i][j] = (np.cov(X, rowvar=False) + floor).tolist()
            classes[c] = {"mean": means, "cov": covs, "mu_true": mu_true[c]}
        doc["sets"][fs] = {"features": list(FEATURE_SETS[fs]), "classes": classes}
    return doc
