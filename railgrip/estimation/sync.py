r"""Position synchronisation of stored track irregularity with a running train.

The grey-box fit (eq. 39) needs the lateral irregularity :math:`d(x)` at the wheelset's true
chainage to about 0.5 m: the correlation of :math:`d'` falls to ~0.66 at 1 m offset and
~0.16 at 2 m (docs/MODEL.md, "Post-processing"). Position tags come from odometry,

.. math::

    x_\mathrm{tag} = x_\mathrm{true} + \mathrm{offset}_0 + e_s \, s,

with a start offset, a scale error :math:`e_s` [-] and the distance travelled :math:`s` [m],
so the error drifts by metres per kilometre.

Sign convention
---------------
``offset`` [m] is tagged minus true position: :math:`x_\mathrm{tag} = x_\mathrm{true} +
\mathrm{offset}`, i.e. :math:`x_\mathrm{true} \approx x_\mathrm{tag} - \mathrm{offset}`. A
positive offset means odometry reads ahead of the train.

Method
------
:func:`estimate_offset` resamples the measured front-wheelset lateral displacement
:math:`y` (sampled at tagged positions) and :math:`d` onto a uniform distance grid
(default 0.05 m), passes both through the same Gaussian-derivative filter (default
:math:`\sigma` = 1.0 m: a band-pass peaking at 6.3 m wavelength that removes offsets and long
wavelengths and suppresses what is shorter than ~2 m), and computes the normalised
cross-correlation

.. math::

    \rho(\delta) = \frac{\sum_k a_k\, b(u_k - \delta)}
                        {\|a\| \, \|b(\cdot - \delta)\|}

over candidate offsets :math:`\delta` (numerator by FFT or direct correlation, the
denominators by running sums), then refines the peak by a parabola through the three
grid points around it.

Prefilter choice, measured on 150 m windows (20 seeds, 0.1 mm noise): on a white
3-120 m track the half-maximum width of the correlation peak is 1.7 m raw, 1.35 m
derivative (sigma 0.5 m), 1.8 m derivative (sigma 1 m); on a track with docs/MODEL.md's red PSD
it is 15 m raw against 2.8 m / 3.9 m, so only the derivative gives a distinct peak there
(peak-to-sidelobe 3-8 against 1.2-2). The location error is a few mm for all when y is an
exact copy; when y is a zero-phase 10 m low-passed copy (the wheelset's kinematic wavelength
is ~9.5 m) sigma 1 m gives 0.03-0.05 m std against 0.045-0.07 m at sigma 0.5 m, hence the
default.

Bias
----
On a train the wheelset follows :math:`d(x)` through the vehicle dynamics, so :math:`y` is a
filtered, slightly lagged copy of :math:`d`, and the correlation peak sits at
``offset + lag``. ``bias_m`` [m] is that lag (positive when :math:`y(x) \approx d(x -
\mathrm{bias})`, i.e. y lags d); it is subtracted from the peak. It defaults to 0 and is to be
calibrated from simulation for the vehicle type; it may depend on speed (a time lag
:math:`\tau` is a distance :math:`V\tau`), so a caller can set it per speed band.

Quality
-------
An estimate is ``ok`` when the peak correlation reaches ``min_corr``, its
peak-to-sidelobe ratio (peak over the largest correlation outside the main lobe, which
ends at the first local minimum on each side but at most ``lobe_max_m`` from the peak)
reaches ``min_psr``, the peak is not on the edge
of the search range and the irregularity in the window has a standard deviation of at least
``min_excitation_m``. Otherwise callers should ignore it; when there is nothing to correlate
(unexcited track, flat y, too short a window) ``offset_m`` is NaN.

:class:`OffsetTracker` runs this along a train's stream: wide acquisition, narrow tracking
around a drift model (offset + scale error), outlier gating and re-acquisition.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import correlate

from railgrip.errors import ParameterError, TrackError
from railgrip.estimation.lsq import solve_normal

#: d(x) as a vectorised callable, or as a uniform table (x0 [m], dx [m], d [m] array).
TrackProfile = Callable[[np.ndarray], np.ndarray] | tuple[float, float, np.ndarray]


@dataclass(frozen=True)
class OffsetEstimate:
    """Result of :func:`estimate_offset`.

    Attributes
    ----------
    offset_m : float
        Tagged minus true position [m] after subtracting ``bias_m`` (NaN if nothing to
        correlate).
    peak_corr : float
        Normalised correlation at the peak [-].
    quality : float
        ``peak_corr * (1 - 1/psr)`` clipped to [0, 1] [-]; 0 when not computable.
    psr : float
        Peak-to-sidelobe ratio [-].
    ok : bool
        Whether callers should use the estimate (see the module notes).
    reason : str
        Empty when ok, else why not.
    raw_offset_m : float
        Correlation peak before the bias correction [m].
    excitation_m : float
        Standard deviation of d over the compared stretch [m].
    span_m : float
        Tagged length of the measured window [m].
    """

    offset_m: float
    peak_corr: float
    quality: float
    psr: float
    ok: bool
    reason: str
    raw_offset_m: float
    excitation_m: float
    span_m: float


def _bad(reason: str, excitation: float = math.nan, span: float = math.nan) -> OffsetEstimate:
    nan = math.nan
    return OffsetEstimate(nan, nan, 0.0, nan, False, reason, nan, excitation, span)


def track_sampler(d_of_x: TrackProfile) -> Callable[[np.ndarray], np.ndarray]:
    """A vectorised ``d(x)`` [m] from a callable or a uniform table ``(x0, dx, d)``.

    The table is interpolated linearly; asking outside it raises
    :class:`~railgrip.errors.TrackError`.
    """
    if callable(d_of_x):
        return lambda x: np.asarray(d_of_x(x), dtype=float)
    try:
        x0, dx, d = d_of_x
        x0, dx = float(x0), float(dx)
        d = np.asarray(d, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(
            "d_of_x must be a callable d(x) or a table (x0_m, dx_m, d_m array)"
        ) from None
    if not (dx > 0 and d.ndim == 1 and d.size >= 2):
        raise ParameterError(f"track table needs dx > 0 and >= 2 samples, got dx={dx}, {d.shape}")
    x1 = x0 + dx * (d.size - 1)
    grid = x0 + dx * np.arange(d.size)

    def sample(x):
        x = np.asarray(x, dtype=float)
        if x.size and (x.min() < x0 - 1e-9 * dx or x.max() > x1 + 1e-9 * dx):
            raise TrackError(
                f"track data cover {x0:.2f}..{x1:.2f} m but {x.min():.2f}..{x.max():.2f} m was "
                "asked for; load a longer stretch or narrow the offset search"
            )
        return np.interp(x, grid, d)

    return sample


def _prefilter(v: np.ndarray, prefilter: str, sigma: float) -> np.ndarray:
    if prefilter == "derivative":
        return gaussian_filter1d(v, sigma, order=1, mode="nearest")
    if prefilter == "smooth":
        return gaussian_filter1d(v, sigma, order=0, mode="nearest")
    return v


def _check_options(
    grid_m: float, search_m: float, smooth_m: float, psr_span_m: float, prefilter: str
) -> None:
    if not (grid_m > 0 and search_m >= 0 and smooth_m >= 0 and psr_span_m >= 0):
        raise ParameterError(
            f"need grid_m > 0 and search_m, smooth_m, psr_span_m >= 0; got {grid_m}, "
            f"{search_m}, {smooth_m}, {psr_span_m}"
        )
    if prefilter not in ("derivative", "smooth", "none"):
        raise ParameterError(f"prefilter must be derivative, smooth or none, got {prefilter!r}")


def _finite_samples(x_tag, y_meas) -> tuple[np.ndarray, np.ndarray]:
    """The samples whose tag and displacement are both finite, as flat arrays [m]."""
    x = np.asarray(x_tag, dtype=float).ravel()
    y = np.asarray(y_meas, dtype=float).ravel()
    if x.shape != y.shape:
        raise ParameterError(f"x_tag and y_meas differ in length: {x.shape} vs {y.shape}")
    good = np.isfinite(x) & np.isfinite(y)
    return x[good], y[good]


def _merge_repeated_tags(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples sorted by position, those sharing a tag (standstill) averaged."""
    xu, inv = np.unique(x, return_inverse=True)
    return xu, np.bincount(inv, weights=y) / np.bincount(inv)


def _measured_on_grid(
    xu: np.ndarray, yu: np.ndarray, h: float, n_all: int, margin: int, prefilter: str, sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """The grid ``u`` [m] of ``n_all`` points of step ``h`` from the first tag, and the
    measured displacement resampled on it, prefiltered, cut to the ``n_all - 2 margin``
    points the filter's edges leave intact and centred (``a``)."""
    n = n_all - 2 * margin
    u = xu[0] + h * np.arange(n_all)
    a_full = _prefilter(np.interp(u, xu, yu), prefilter, sigma)
    a = a_full[margin : margin + n]
    return u, a - a.mean()


def _lag_range(search_m: float, psr_span_m: float, h: float) -> tuple[float, int]:
    """Half-width S [m] of the correlated lags and their number less one, J: the lags are
    ``center - S + k h``, k = 0..J, at least ``max(search_m, psr_span_m)`` either side."""
    S = max(float(search_m), float(psr_span_m))
    J = int(math.ceil(2.0 * S / h))
    return J * h / 2.0, J


def _normalised_correlation(a: np.ndarray, a_norm: float, b: np.ndarray) -> np.ndarray:
    """rho_j = sum_k a_k b_{j+k} / (|a| |b_{j..j+n-1} - mean|) for j = 0..len(b) - len(a),
    the numerator by :func:`scipy.signal.correlate`, the denominators by running sums; 0
    where that stretch of b is constant."""
    n = a.size
    num = correlate(b, a, mode="valid")  # num_j = sum_k a_k b_{j+k}, j = 0..J
    cs = np.concatenate([[0.0], np.cumsum(b)])
    cs2 = np.concatenate([[0.0], np.cumsum(b * b)])
    sb = cs[n:] - cs[:-n]
    sbb = cs2[n:] - cs2[:-n]
    var_b = np.maximum(sbb - sb * sb / n, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(var_b > 0.0, num / (np.sqrt(var_b) * a_norm), 0.0)


def _search_peak(
    rho: np.ndarray, deltas: np.ndarray, center_m: float, search_m: float, h: float
) -> tuple[int, bool]:
    """Index of the largest correlation within ``search_m`` of ``center_m`` and whether it
    lies on the edge of that range with the correlation still rising beyond it."""
    J = rho.size - 1
    inside = np.abs(deltas - center_m) <= search_m + 1e-9 * h
    idx = np.flatnonzero(inside)
    k = int(idx[np.argmax(rho[idx])])
    edge = (k == idx[0] and (k == 0 or rho[k - 1] > rho[k])) or (
        k == idx[-1] and (k == J or rho[k + 1] > rho[k])
    )
    return k, edge


def _refine_peak(rho: np.ndarray, k: int) -> tuple[float, float]:
    """Peak correlation and its position relative to grid point ``k`` [grid steps] from the
    parabola through the three points around it (``rho[k]`` and 0 at the ends, or where the
    three points do not curve down)."""
    peak, frac = float(rho[k]), 0.0
    if 0 < k < rho.size - 1:
        c_m, c_0, c_p = rho[k - 1], rho[k], rho[k + 1]
        den = c_m - 2.0 * c_0 + c_p
        if den < 0.0:
            frac = float(np.clip(0.5 * (c_m - c_p) / den, -0.5, 0.5))
            peak = float(c_0 - 0.25 * (c_m - c_p) * frac)
    return peak, frac


def _peak_to_sidelobe(rho: np.ndarray, k: int, peak: float, lobe_max_m: float, h: float) -> float:
    """``peak`` over the largest correlation outside the main lobe, which runs from the peak
    ``k`` down to the first local minimum on each side, at most ``lobe_max_m`` away; inf when
    nothing outside the lobe is positive."""
    J = rho.size - 1
    dr = np.diff(rho)
    cap = int(round(lobe_max_m / h))
    right = np.flatnonzero(dr[k:] >= 0.0)
    hi = min(k + int(right[0]) if right.size else J, k + cap)
    left = np.flatnonzero(dr[:k][::-1] <= 0.0)
    lo = max(k - int(left[0]) if left.size else 0, k - cap)
    side = np.concatenate([rho[:lo], rho[hi + 1 :]])
    sidelobe = float(side.max()) if side.size else 0.0
    return peak / sidelobe if sidelobe > 0.0 else math.inf


def _rejections(edge: bool, peak: float, psr: float, min_corr: float, min_psr: float) -> list[str]:
    """Why an estimate is not ``ok`` (empty when it is)."""
    reasons = []
    if edge:
        reasons.append("peak at the edge of the search range")
    if not peak >= min_corr:
        reasons.append(f"peak correlation {peak:.2f} < min_corr = {min_corr}")
    if not psr >= min_psr:
        reasons.append(f"peak-to-sidelobe ratio {psr:.2f} < min_psr = {min_psr}")
    return reasons


def estimate_offset(
    x_tag,
    y_meas,
    d_of_x: TrackProfile,
    search_m: float = 30.0,
    *,
    center_m: float = 0.0,
    bias_m: float = 0.0,
    grid_m: float = 0.05,
    prefilter: str = "derivative",
    smooth_m: float = 1.0,
    psr_span_m: float = 15.0,
    lobe_max_m: float = 5.0,
    min_corr: float = 0.5,
    min_psr: float = 2.0,
    min_excitation_m: float = 1e-4,
    min_span_m: float = 20.0,
) -> OffsetEstimate:
    r"""Offset of the position tags from the true chainage by cross-correlation with d(x).

    Parameters
    ----------
    x_tag : (n,) array
        Tagged chainage of each sample [m] (odometry; any direction of travel).
    y_meas : (n,) array
        Front-wheelset lateral displacement at those samples [m].
    d_of_x : callable or (x0, dx, d)
        Lateral irregularity at true chainage [m]; see :func:`track_sampler`. It must cover
        the window shifted by ``center_m +/- max(search_m, psr_span_m)``.
    search_m : float
        Half-width of the offset search around ``center_m`` [m].
    center_m : float
        Expected offset (e.g. predicted by :class:`OffsetTracker`) [m].
    bias_m : float
        Lag of y behind d from the vehicle dynamics [m], subtracted from the peak (module
        notes); 0 until calibrated.
    grid_m : float
        Uniform distance grid [m].
    prefilter : {"derivative", "smooth", "none"}
        Filter applied to both signals: Gaussian derivative, Gaussian smoothing, or none.
    smooth_m : float
        Gaussian standard deviation of the prefilter [m].
    psr_span_m : float
        The correlation is computed over at least +/- this around ``center_m`` [m], so that a
        narrow search still has sidelobes to compare its peak with.
    lobe_max_m : float
        The main lobe ends at the first local minimum on each side of the peak but at most
        this far from it [m]; a peak broader than that is not distinct.
    min_corr, min_psr : float
        Acceptance thresholds on the peak correlation and the peak-to-sidelobe ratio [-].
    min_excitation_m : float
        Minimum standard deviation of d over the compared stretch [m].
    min_span_m : float
        Minimum tagged length of the window [m].

    Returns
    -------
    OffsetEstimate
        ``offset_m`` with :math:`x_\mathrm{true} \approx x_\mathrm{tag} - \mathrm{offset}`.
    """
    _check_options(grid_m, search_m, smooth_m, psr_span_m, prefilter)
    sample_d = track_sampler(d_of_x)
    x, y = _finite_samples(x_tag, y_meas)
    if x.size < 3:
        return _bad("fewer than 3 finite samples")
    xu, yu = _merge_repeated_tags(x, y)
    span = float(xu[-1] - xu[0])
    if span < min_span_m:
        return _bad(f"window spans {span:.1f} m < min_span_m = {min_span_m} m", span=span)

    # The measured displacement on a uniform grid, prefiltered; the filter spoils ``margin``
    # points at each end, so the n points between them are compared.
    h = float(grid_m)
    sigma = smooth_m / h if prefilter != "none" else 0.0
    margin = int(math.ceil(4.0 * sigma)) + 1 if sigma > 0 else 0
    n_all = int(math.floor(span / h)) + 1
    n = n_all - 2 * margin
    if n < 3:
        return _bad("window too short for the prefilter", span=span)
    u, a = _measured_on_grid(xu, yu, h, n_all, margin, prefilter, sigma)
    a_norm = float(np.sqrt(a @ a))

    # d over every lag: delta_j = center + S - j h, j = 0..J, at
    # b_i = d(u_margin - delta_0 + (i - margin) h), prefiltered alike.
    S, J = _lag_range(search_m, psr_span_m, h)
    d_raw = sample_d(u[margin] - (center_m + S) + h * (np.arange(n + J + 2 * margin) - margin))
    excitation = float(np.std(d_raw))
    if not excitation >= min_excitation_m:
        return _bad(
            f"irregularity std {excitation:.2e} m < min_excitation_m = {min_excitation_m:.1e} m",
            excitation,
            span,
        )
    if not a_norm > 0.0:
        return _bad("measured displacement is flat after prefiltering", excitation, span)
    b = _prefilter(d_raw, prefilter, sigma)[margin : margin + n + J]

    # Ascending offsets: delta_k = center - S + k h.
    rho = _normalised_correlation(a, a_norm, b)[::-1]
    deltas = center_m - S + h * np.arange(J + 1)
    k, edge = _search_peak(rho, deltas, center_m, search_m, h)
    peak, frac = _refine_peak(rho, k)
    raw = float(deltas[k] + frac * h)
    psr = _peak_to_sidelobe(rho, k, peak, lobe_max_m, h)
    quality = float(np.clip(peak * (1.0 - 1.0 / psr), 0.0, 1.0)) if psr > 0 else 0.0
    reasons = _rejections(edge, peak, psr, min_corr, min_psr)
    return OffsetEstimate(
        offset_m=raw - bias_m,
        peak_corr=peak,
        quality=quality,
        psr=psr,
        ok=not reasons,
        reason="; ".join(reasons),
        raw_offset_m=raw,
        excitation_m=excitation,
        span_m=span,
    )


@dataclass(frozen=True)
class TrackedOffset:
    """One accepted offset estimate in :class:`OffsetTracker`'s history.

    ``x_tag_m`` window centre [m, tagged]; ``offset_m`` [m]; ``quality`` [-] (fit weight).
    """

    x_tag_m: float
    offset_m: float
    quality: float


class OffsetTracker:
    r"""Track the odometry offset of one train as it runs, frame by frame.

    Every ``update_every_m`` of tagged travel the offset is re-estimated by
    :func:`estimate_offset` over the last ``window_m`` of data. The first acquisition
    searches +/- ``acquire_search_m`` around ``initial_offset_m``; once locked, the search is
    +/- ``track_search_m`` around the drift model's prediction, and the window's positions
    are first de-warped by the current rate estimate so that the scale error does not smear
    the correlation peak. The drift model is

    .. math::

        \mathrm{offset}(x_\mathrm{tag}) = a + b\,(x_\mathrm{tag} - x_\mathrm{ref}),

    fitted by quality-weighted least squares to the accepted estimates of the last
    ``history_m`` (``b`` [-] is the odometry scale error; with fewer than 3 estimates or less
    than ``min_fit_span_m`` between them only ``a`` is fitted and ``b`` keeps its last value).
    A tracking estimate that is not ``ok`` or differs from the prediction by more than
    ``gate_m`` is rejected as an outlier; after ``max_misses`` consecutive rejections the
    tracker re-acquires with the wide search (and restarts the history, keeping ``b``).

    Parameters
    ----------
    d_of_x : callable or (x0, dx, d)
        Lateral irregularity at true chainage [m] (see :func:`track_sampler`).
    window_m, update_every_m : float
        Correlation window and re-estimation interval, in tagged distance [m].
    acquire_search_m, track_search_m : float
        Half-widths of the acquisition and tracking searches [m].
    initial_offset_m : float
        Centre of the first acquisition [m].
    bias_m : float
        Dynamics lag of y behind d [m], passed to :func:`estimate_offset` (calibrated from
        simulation; default 0).
    gate_m : float
        Outlier gate around the prediction [m].
    max_misses : int
        Consecutive rejections before re-acquiring.
    history_m, min_fit_span_m : float
        Extent of the drift fit's history and the span needed to fit the rate [m].
    max_samples : int
        Cap on buffered samples (a train standing still keeps adding samples at one tag).
    **estimate_kwargs
        Passed on to :func:`estimate_offset` (e.g. ``smooth_m``, ``min_psr``).

    Notes
    -----
    Sign convention as in the module: :meth:`aligned` returns
    :math:`x_\mathrm{tag} - \mathrm{offset}(x_\mathrm{tag})`, the estimated true chainage.
    Feed it the position tags of the wheelset whose displacement ``y`` is (e.g. the front
    wheelset's, vehicle chainage + c + L); a constant error there is absorbed in the offset.
    """

    def __init__(
        self,
        d_of_x: TrackProfile,
        *,
        window_m: float = 150.0,
        update_every_m: float = 30.0,
        acquire_search_m: float = 40.0,
        track_search_m: float = 3.0,
        initial_offset_m: float = 0.0,
        bias_m: float = 0.0,
        gate_m: float = 1.0,
        max_misses: int = 5,
        history_m: float = 500.0,
        min_fit_span_m: float = 50.0,
        max_samples: int = 100_000,
        **estimate_kwargs,
    ):
        for name, v in (
            ("window_m", window_m),
            ("update_every_m", update_every_m),
            ("acquire_search_m", acquire_search_m),
            ("track_search_m", track_search_m),
            ("gate_m", gate_m),
            ("history_m", history_m),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"OffsetTracker {name} must be finite and > 0, got {v!r}")
        if not (isinstance(max_misses, int) and max_misses >= 1):
            raise ParameterError(f"max_misses must be an integer >= 1, got {max_misses!r}")
        self._sample = track_sampler(d_of_x)
        self.window_m = float(window_m)
        self.update_every_m = float(update_every_m)
        self.acquire_search_m = float(acquire_search_m)
        self.track_search_m = float(track_search_m)
        self.initial_offset_m = float(initial_offset_m)
        self.bias_m = float(bias_m)
        self.gate_m = float(gate_m)
        self.max_misses = max_misses
        self.history_m = float(history_m)
        self.min_fit_span_m = float(min_fit_span_m)
        self.max_samples = int(max_samples)
        self.estimate_kwargs = estimate_kwargs
        self._x = np.empty(0)
        self._y = np.empty(0)
        self._last_update_x = math.nan
        self._history: deque[TrackedOffset] = deque()
        self._a = math.nan
        self._b = 0.0
        self._x_ref = 0.0
        self.misses = 0
        self.n_accepted = 0
        self.n_rejected = 0
        self.n_acquisitions = 0

    # -- state --------------------------------------------------------------------------
    @property
    def acquired(self) -> bool:
        """True once an offset has been accepted."""
        return math.isfinite(self._a)

    @property
    def locked(self) -> bool:
        """Acquired and not currently losing track (fewer than ``max_misses`` misses)."""
        return self.acquired and self.misses < self.max_misses

    @property
    def rate(self) -> float:
        """Estimated odometry scale error: offset change per tagged metre [-]."""
        return self._b

    @property
    def history(self) -> tuple[TrackedOffset, ...]:
        """Accepted estimates used by the drift fit, oldest first."""
        return tuple(self._history)

    def offset_at(self, x_tag):
        """Offset [m] predicted by the drift model at tagged chainage ``x_tag`` [m].

        NaN before the first acquisition.
        """
        x = np.asarray(x_tag, dtype=float)
        return self._a + self._b * (x - self._x_ref)

    def aligned(self, x_tag):
        """Estimated true chainage [m] of tagged chainage ``x_tag`` [m] (NaN before lock)."""
        x = np.asarray(x_tag, dtype=float)
        return x - self.offset_at(x)

    # -- updates ------------------------------------------------------------------------
    def push(self, x_tag, y_meas) -> OffsetEstimate | None:
        """Add a frame of samples; return the offset estimate made now, if one was due.

        Parameters
        ----------
        x_tag : (m,) array
            Tagged chainage of the samples [m].
        y_meas : (m,) array
            Wheelset lateral displacement [m].
        """
        x = np.asarray(x_tag, dtype=float).ravel()
        y = np.asarray(y_meas, dtype=float).ravel()
        if x.shape != y.shape:
            raise ParameterError(f"x_tag and y_meas differ in length: {x.shape} vs {y.shape}")
        good = np.isfinite(x) & np.isfinite(y)
        if not good.any():
            return None
        x, y = x[good], y[good]
        now = float(x[-1])
        self._x = np.concatenate([self._x, x])
        self._y = np.concatenate([self._y, y])
        keep = np.abs(self._x - now) <= self.window_m
        keep[: max(0, keep.size - self.max_samples)] = False
        self._x, self._y = self._x[keep], self._y[keep]
        if math.isnan(self._last_update_x):
            self._last_update_x = float(self._x[0])
        if abs(now - self._last_update_x) < self.update_every_m:
            return None
        if float(self._x.max() - self._x.min()) < 0.9 * self.window_m:
            return None
        self._last_update_x = now
        return self._update()

    def _update(self) -> OffsetEstimate:
        x, y = self._x, self._y
        xc = 0.5 * float(x.min() + x.max())
        acquiring = not self.locked
        if self.acquired:
            center = float(self.offset_at(xc))
            xw = x - self._b * (x - xc)  # de-warp by the current scale-error estimate
        else:
            center = self.initial_offset_m
            xw = x
        search = self.acquire_search_m if acquiring else self.track_search_m
        est = estimate_offset(
            xw,
            y,
            self._sample,
            search,
            center_m=center,
            bias_m=self.bias_m,
            **self.estimate_kwargs,
        )
        accept = est.ok and (acquiring or abs(est.offset_m - center) <= self.gate_m)
        if not accept:
            self.misses += 1
            self.n_rejected += 1
            return est
        if acquiring:
            self._history.clear()
            self.n_acquisitions += 1
        self.misses = 0
        self.n_accepted += 1
        self._history.append(TrackedOffset(xc, est.offset_m, max(est.quality, 1e-3)))
        while self._history and abs(self._history[0].x_tag_m - xc) > self.history_m:
            self._history.popleft()
        self._fit(xc)
        return est

    def _fit(self, x_ref: float) -> None:
        h = self._history
        self._x_ref = x_ref
        self._a, self._b = fit_offset_line(
            np.array([e.x_tag_m for e in h]) - x_ref,
            np.array([e.offset_m for e in h]),
            np.array([e.quality for e in h]),
            self._b,
            self.min_fit_span_m,
        )


def fit_offset_line(u, o, w, b_prev: float, min_span_m: float) -> tuple[float, float]:
    """Drift model ``offset = a + b u`` by weighted least squares over offset estimates.

    ``u`` [m] positions relative to the reference, ``o`` [m] offsets, ``w`` weights. With
    fewer than 3 estimates or a span below ``min_span_m`` only ``a`` is fitted: the weighted
    mean of the offsets carried to the reference with the previous rate ``b_prev``.
    """
    u, o, w = (np.asarray(v, dtype=float) for v in (u, o, w))
    if u.size >= 3 and float(u.max() - u.min()) >= min_span_m:
        X = np.column_stack([np.ones_like(u), u])
        theta = solve_normal((X * w[:, None]).T @ X, (X * w[:, None]).T @ o)[0]
        return float(theta[0]), float(theta[1])
    return float(np.sum(w * (o - b_prev * u)) / np.sum(w)), float(b_prev)


@dataclass(frozen=True)
class MomentFit:
    """Result of :func:`refine_offset_by_moment`.

    ``delta_m`` [m]: correction to add to the aligned chainage; ``gain`` [-]: fraction of the
    moment's variance (beyond what y and psi' explain) that d explains at the peak; ``ok``.
    """

    delta_m: float
    gain: float
    ok: bool


def refine_offset_by_moment(
    x_m: np.ndarray,
    y: np.ndarray,
    psi_dot: np.ndarray,
    M: np.ndarray,
    d_of_x: Callable[[np.ndarray], np.ndarray],
    *,
    search_m: float = 4.0,
    grid_m: float = 0.05,
    min_gain: float = 0.2,
) -> MomentFit:
    r"""Fine registration of d(x) by the yaw-moment creep model (eq. 37), free of lag.

    The correlation of :math:`y` with :math:`d` (:func:`estimate_offset`) sits behind by the
    vehicle's dynamic lag (about 0.15 s of running for the Mk.3: 3 m at 20 m/s). The creep
    moment of the front wheelset, however, is algebraic in the *current* irregularity,
    :math:`M = -k_c (y - d) - k_d \dot\psi` (eq. 37), so the offset :math:`\delta` at which
    :math:`d(x + \delta)` best explains :math:`M` beside :math:`y` and :math:`\dot\psi` is the
    true registration. For each candidate :math:`\delta` on a grid the criterion is the
    variance of :math:`M` explained by :math:`d(x+\delta)` after projecting out
    :math:`[y, \dot\psi]`, with the physical sign (the coefficient of d is positive); the peak
    is refined by a parabola.

    d is read once, on a table of step ``grid_m`` aligned to multiples of ``grid_m``, and
    interpolated linearly between table points: for a track stored on a grid whose step is
    a multiple of ``grid_m`` and whose points are multiples of it (every railgrip track:
    0.1 m from 0), linear interpolation of the table is the track's own interpolation, so
    the scores equal those of d(x + delta) read point by point to rounding (~1e-13, measured;
    tests/unit/test_sync_moment.py). On any other grid it is the track resampled at ``grid_m`` (an
    error of at most grid_m^2 / 8 |d''|). Cost: ~0.17 ms a call for a 5 s window against
    0.40 ms point by point (80 000 lookups).

    Parameters
    ----------
    x_m : (n,) aligned chainage of the wheelset [m]
    y, psi_dot, M : (n,) wheelset lateral displacement [m], yaw rate [rad/s] and the
        (estimated) combined yaw moment [N m] of the same wheelset
    d_of_x : irregularity at chainage [m], in the vehicle's sign convention
    search_m, grid_m : half-width and step of the search [m]
    min_gain : below this explained fraction the fit is not ``ok``
    """
    deltas, score, rmm = _moment_scores(x_m, y, psi_dot, M, d_of_x, search_m, grid_m)
    j, delta, gain_all, usable = _moment_peak(deltas, score, rmm, grid_m)
    gain = float(gain_all[j])
    ok = gain >= min_gain and usable
    return MomentFit(delta, gain, bool(ok))


def _moment_peak(deltas, score, rmm: float, grid_m: float):
    """(index of the peak, its shift refined by a parabola [m], the gain of every shift,
    usable) of a :func:`_moment_scores` scan; ``usable``: the peak is not at the edge of the
    search and no anti-correlated shift explains more (then the moment does not follow
    eq. 37 here and the positive peak would be a side lobe of d)."""
    j = int(np.argmax(score))
    gain_all = np.where(score > 0, score * score, 0.0) / max(rmm, 1e-300)
    frac = 0.0
    if 0 < j < deltas.size - 1:
        a, b, c = score[j - 1], score[j], score[j + 1]
        den2 = a - 2 * b + c
        frac = 0.5 * (a - c) / den2 if den2 < 0 else 0.0
    edge = j in (0, deltas.size - 1)
    wrong_sign = float(-score.min()) > float(score[j])
    return j, float(deltas[j] + frac * grid_m), gain_all, not edge and not wrong_sign


def _moment_scores(x_m, y, psi_dot, M, d_of_x, search_m: float, grid_m: float):
    """(candidate shifts [m], signed score of d at each, |rM|^2): the scan of
    :func:`refine_offset_by_moment`, whose notes it follows; score^2 / |rM|^2 is the share
    of the moment's variance beyond [y, psi', 1] that d(x + delta) explains."""
    x_m = np.asarray(x_m, dtype=float)
    if not np.isfinite(x_m).all():
        raise TrackError("fine registration: a chainage is not finite")
    deltas = np.arange(-search_m, search_m + 0.5 * grid_m, grid_m)
    nd = deltas.size
    # d on a table of step grid_m covering every x + delta: for one sample the candidates
    # x + delta_j are table cells k + j at the same fraction, so the scan needs one d(x)
    # call on ~(span + 2 search) / grid_m points instead of n * nd
    u0 = math.floor((float(x_m.min()) + deltas[0]) / grid_m) * grid_m
    p = (x_m + deltas[0] - u0) / grid_m
    T = d_of_x(u0 + grid_m * np.arange(int(math.floor(float(p.max()))) + nd + 1))
    B = np.column_stack([y, psi_dot, np.ones_like(y)])
    Q, _ = np.linalg.qr(B)
    rM = M - Q @ (Q.T @ M)
    # with rD = D - D Q Q^T (each row of D with [y, psi', 1] projected out) and Q^T rM = 0:
    # rD rM = D rM and |rD|^2 = |D|^2 - |D Q|^2, so neither D nor rD is formed
    num, dq0, dq1, dq2, dd = (np.empty(nd) for _ in range(5))
    _moment_scan(p, np.asarray(T, dtype=float), rM, np.ascontiguousarray(Q), num, dq0, dq1, dq2, dd)
    rd2 = dd - (dq0 * dq0 + dq1 * dq1 + dq2 * dq2)
    den = np.sqrt(np.maximum(rd2, 0.0)) + 1e-300
    score = num / den  # signed: the coefficient of d must be positive
    return deltas, score, float(rM @ rM)


@dataclass(frozen=True)
class MomentAcquisition:
    """Result of :func:`acquire_offset_by_moment`.

    ``delta_m`` [m]: correction to add to the chainage given; ``gain`` [-] as
    :class:`MomentFit`; ``psr`` [-]: that gain over the largest any shift more than
    ``lobe_m`` from the peak reaches; ``ok``.
    """

    delta_m: float
    gain: float
    psr: float
    ok: bool


def acquire_offset_by_moment(
    x_m: np.ndarray,
    y: np.ndarray,
    psi_dot: np.ndarray,
    M: np.ndarray,
    d_of_x: Callable[[np.ndarray], np.ndarray],
    *,
    search_m: float = 60.0,
    grid_m: float = 0.05,
    min_gain: float = 0.2,
    min_psr: float = 2.0,
    lobe_m: float = 5.0,
) -> MomentAcquisition:
    r"""Coarse registration of d(x) by the yaw-moment creep model over a wide search.

    :func:`refine_offset_by_moment`'s criterion over +/- ``search_m``: for the position
    tags of a train not yet synchronised where the correlation of :math:`y` with :math:`d`
    (:func:`estimate_offset`) cannot acquire. That is the front wheelset in a curve on low
    adhesion (docs/NOTES.md "Normal service"): the steady curving creepage saturates the
    contact, the wheelset is no longer steered by the creep forces, and its displacement
    follows d only loosely (on the 1500 m / 100 mm curve at 40 m/s, low rail: peak
    correlation 0.3-0.6, peak-to-sidelobe 1.2-1.7, lag 5.7-10 m varying from window to
    window, against 0.7-0.8, 1.8-3.5 and 4.4-4.8 m on straight low rail), while the moment,
    algebraic in the current d (eq. 37), still places d within 2 m.

    The peak is ``ok`` when its gain reaches ``min_gain``, its ratio to the best gain more
    than ``lobe_m`` away reaches ``min_psr`` (a wrong registration by whole wavelengths of
    d has a comparable gain elsewhere), it is not at the edge of the search and no
    anti-correlated shift explains more (as in :func:`refine_offset_by_moment`).
    """
    deltas, score, rmm = _moment_scores(x_m, y, psi_dot, M, d_of_x, search_m, grid_m)
    j, delta, gain_all, usable = _moment_peak(deltas, score, rmm, grid_m)
    gain = float(gain_all[j])
    side = gain_all[np.abs(deltas - deltas[j]) > lobe_m]
    side_max = float(side.max()) if side.size else 0.0
    psr = gain / side_max if side_max > 0 else math.inf
    ok = gain >= min_gain and psr >= min_psr and usable
    return MomentAcquisition(delta, gain, psr, bool(ok))


@numba.njit(cache=True)
def _moment_scan(p, T, rM, Q, num, dq0, dq1, dq2, dd):  # pragma: no cover - compiled
    """For each shift j: num = sum_i d_ij rM_i, dq = sum_i d_ij Q_i, dd = sum_i d_ij^2, where
    d_ij is the table ``T`` linearly interpolated at cell position ``p_i + j``."""
    nd = num.shape[0]
    num[:] = 0.0
    dq0[:] = 0.0
    dq1[:] = 0.0
    dq2[:] = 0.0
    dd[:] = 0.0
    for i in range(p.shape[0]):
        k = max(int(math.floor(p[i])), 0)
        fr = p[i] - k
        r, q0, q1, q2 = rM[i], Q[i, 0], Q[i, 1], Q[i, 2]
        for j in range(nd):
            a = T[k + j]
            d = a + fr * (T[k + j + 1] - a)
            num[j] += d * r
            dq0[j] += d * q0
            dq1[j] += d * q1
            dq2[j] += d * q2
            dd[j] += d * d


# ----------------------------------------------------------------------------------------
# The inertial sensor set: coarse synchronisation on the estimated yaw moment
# ----------------------------------------------------------------------------------------

#: [m/s] speeds of :data:`MOMENT_LAG_M`
MOMENT_LAG_SPEEDS_MPS = (10.0, 20.0, 30.0, 40.0)
#: [m] lag of the peak of the correlation of -M_FF with d(x) behind the true offset, by speed:
#: the median over the accepted 150 m windows of the inertial set's filter (ADIS16470 parts,
#: :data:`railgrip.estimation.inertial.OPERATIONAL`), the three scales and four levels of
#: simulation seeds 31 (20 m/s) and 33 (10, 30, 40 m/s), 57-221 windows a speed (measured by
#: :func:`railgrip.reproduce.inertial_sync.lag_table`; docs/NOTES.md "Inertial sensors")
MOMENT_LAG_M = (3.72, 4.79, 5.00, 5.47)


def moment_lag_m(speed_mps) -> float:
    """[m] :data:`MOMENT_LAG_M` at the mean of ``speed_mps`` [m/s], interpolated linearly,
    held at the end values outside 10-40 m/s."""
    v = float(np.mean(np.asarray(speed_mps, dtype=float)))
    if not math.isfinite(v):
        raise ParameterError(f"moment_lag_m: speed {speed_mps!r} is not finite")
    return float(np.interp(v, MOMENT_LAG_SPEEDS_MPS, MOMENT_LAG_M))


def estimate_offset_by_moment(
    x_tag,
    moment,
    d_of_x: TrackProfile,
    search_m: float = 30.0,
    *,
    speed_mps,
    center_m: float = 0.0,
    **kwargs,
) -> OffsetEstimate:
    r"""Offset of the position tags by correlating the estimated front-wheelset yaw moment
    with d(x): the coarse synchronisation for a sensor set that does not measure the lateral
    displacement (the ``inertial`` set of :mod:`railgrip.sensorsets`).

    The inertial set's filter estimates the yaw moment M_FF well (Table 4 through it,
    docs/NOTES.md "Inertial sensors") but not y_FF: its y_FF, prefiltered as
    :func:`estimate_offset` does (band around 6 m wavelength), correlates with the true y_FF
    at -0.4 to -0.5, so the y/d correlation accepts 0-19 % of 150 m windows. Through the same
    prefilter -M_FF follows d at a lag of 3.7-5.5 m (10-40 m/s, :data:`MOMENT_LAG_M`), peak
    correlation about 0.8, and is accepted in 54-98 % of the windows. This is
    :func:`estimate_offset` on ``-moment`` with ``bias_m`` :func:`moment_lag_m` of
    ``speed_mps``; a caller tracking it feeds an :class:`OffsetTracker` (``bias_m`` from
    :func:`moment_lag_m`) with ``-direction * M_FF``, as it feeds ``direction * y_FF`` for
    the displacement.

    Parameters
    ----------
    x_tag : (n,) array
        Tagged chainage of the front wheelset [m].
    moment : (n,) array
        Estimated front-wheelset yaw moment M_FF [N m], in the sign convention of the y the
        displacement correlation takes.
    d_of_x, search_m, center_m, **kwargs
        As :func:`estimate_offset` (``bias_m`` is this function's).
    speed_mps : float or (n,) array
        Speed over the window [m/s] (its mean chooses the lag).
    """
    if "bias_m" in kwargs:
        raise ParameterError("estimate_offset_by_moment sets bias_m from the speed")
    m = -np.asarray(moment, dtype=float)
    return estimate_offset(
        x_tag, m, d_of_x, search_m, center_m=center_m, bias_m=moment_lag_m(speed_mps), **kwargs
    )
