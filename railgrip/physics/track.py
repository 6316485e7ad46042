r"""Lateral track alignment irregularity d(x): synthesis, CSV import and the track file.

Symbols
-------
x       chainage along the route [m]; the primary key of track data (docs/MODEL.md "Conventions")
d(x)    lateral alignment irregularity at chainage x [m]; the input of the vehicle model
        (creepages and gravitational stiffness act on y - d: docs/MODEL.md, "Creepages of
        wheelset i")
W       spatial angular frequency [rad/m], wavelength lambda = 2 pi / W [m]
S(W)    one-sided PSD of d [m^2/(rad/m)]: var(d) = integral of S(W) dW over W > 0

The paper's irregularity (Ward et al. 2012, section 4.1, Table 3) is a Great Western recording
car trace that is not public. docs/MODEL.md "Track irregularity" substitutes a synthetic alignment
with the shape of the one-sided PSD

.. math::

    S(W) = \frac{A\,W_c^2}{(W^2 + W_r^2)(W^2 + W_c^2)}

(the German low-disturbance lateral alignment spectrum), band-limited to wavelengths
3-120 m, with seeded random phase, then scaled so that its standard deviation is Table 3's
(full 1.5 mm, half 0.757 mm, double 3.0 mm; ``railgrip.physics.params.irregularity_std``).
Only the PSD's shape matters: the scaling to Table 3 fixes the level, so the realised PSD is
:math:`k^2 S(W)` with :math:`k = \sigma_{T3} / \sigma_{band}` (``IrregularityPSD.band_std``
is 1.86 mm for the defaults, so k = 0.81 for "full").

Synthesis is a sum of cosines on the FFT grid, done by one inverse real FFT:

.. math::

    u(x_n) = \sum_{W_k \in band} \sqrt{2 S(W_k) \Delta W}\, \cos(W_k x_n + \phi_k),
    \qquad \phi_k \sim U[0, 2\pi), \quad \Delta W = 2\pi / (M \Delta x)

normalised to unit sample standard deviation and multiplied by the section's Table 3 std.
The amplitudes are deterministic, only the phases are random (docs/MODEL.md), so a realisation's
variance does not scatter with the seed. A Gaussian-like synthetic trace does not reproduce
Table 3's max/min (13.4 / -7.3 mm at full scale, i.e. +8.9 / -4.9 std: the recorded trace
is skewed and heavy-tailed); only the std (and VAR) are matched.

A realisation is a function of (seed, length, dx, psd): a shorter track with the same seed is
a different realisation, not a prefix. Synthesise the whole route once and ``slice`` it.

Track file (``save`` / ``load``): one ``.npz`` (numpy only, no pickle) holding any number of
routes; the member ``index`` is a JSON string with the format name, the format version and,
per route, its chainage grid, provenance metadata and ``sha256``, the route's
:func:`railgrip.records.track_checksum` (:func:`checksum`); ``d_<i>`` holds route i's samples.
Two checks make a damaged file an error at load, never data: the zip's CRC-32 of every member
(a flipped byte, a truncated file) and the route's ``sha256`` over its grid and samples (a
member replaced or edited, a grid that does not match its samples); a file without ``sha256``
is read on the CRC-32 alone.

Curves. A route may carry its horizontal curvature kappa(x) [1/m] (positive: the track turns
left looking towards increasing chainage) and its cant h(x) [m] (the height of the right
rail over the left: positive on a left-hand curve) on the same chainage grid as d(x), so
both are synchronised by position exactly like the irregularity (docs/CURVING.md). A
:class:`Curve` is a constant radius between two clothoid transitions, along which curvature
and cant change linearly (:func:`curve_profile`, :func:`with_curves`). In the track file
they are the members ``kappa_<i>`` and ``cant_<i>``; a file without them (or a route
without them) reads as straight and level track.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numba
import numpy as np
import scipy.fft

from railgrip.errors import ConfigError, ParameterError, TrackError
from railgrip.physics.params import irregularity_std
from railgrip.physics.params import param as _p
from railgrip.records import track_checksum

#: Name and version written into every track file; ``load`` refuses anything else.
TRACK_FILE_FORMAT = "railgrip-track"
TRACK_FILE_VERSION = 1

#: Default length of the smooth scale change at a section boundary [m].
DEFAULT_TAPER_M = 10.0


# --------------------------------------------------------------------------------------
# The PSD
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IrregularityPSD:
    r"""One-sided lateral alignment PSD :math:`S(W) = A W_c^2 / ((W^2+W_r^2)(W^2+W_c^2))`.

    ``Wc``, ``Wr`` corner frequencies [rad/m]; ``A`` roughness constant [m rad], so that
    S is in [m^2/(rad/m)]; ``lambda_min_m``, ``lambda_max_m`` the wavelength band [m] the
    synthesis keeps (docs/MODEL.md "Track irregularity").
    """

    Wc: float = _p(0.8246, "rad/m", "docs/MODEL.md (German track spectrum, lateral alignment)")
    Wr: float = _p(0.0206, "rad/m", "docs/MODEL.md (German track spectrum, lateral alignment)")
    A: float = _p(2.119e-7, "m rad", "docs/MODEL.md (German track spectrum, low disturbance)")
    lambda_min_m: float = _p(3.0, "m", "docs/MODEL.md: shortest wavelength synthesised")
    lambda_max_m: float = _p(120.0, "m", "docs/MODEL.md: longest wavelength synthesised")

    def __post_init__(self):
        for name in ("Wc", "Wr", "A", "lambda_min_m", "lambda_max_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (
                isinstance(v, int | float) and math.isfinite(v) and v > 0
            ):
                raise ParameterError(
                    f"IrregularityPSD.{name} must be a finite positive number, got {v!r}"
                )
        if not self.Wr < self.Wc:
            raise ParameterError(
                f"IrregularityPSD needs Wr < Wc, got Wr={self.Wr} Wc={self.Wc} rad/m"
            )
        if not self.lambda_min_m < self.lambda_max_m:
            raise ParameterError(
                "IrregularityPSD band needs lambda_min_m < lambda_max_m, got "
                f"{self.lambda_min_m} m and {self.lambda_max_m} m"
            )

    @property
    def band_rad_per_m(self) -> tuple[float, float]:
        """Band edges (W_lo, W_hi) = (2 pi / lambda_max, 2 pi / lambda_min) [rad/m]."""
        return 2.0 * math.pi / self.lambda_max_m, 2.0 * math.pi / self.lambda_min_m

    def S(self, W):
        """PSD at spatial frequency ``W`` [rad/m] (any shape) -> [m^2/(rad/m)], whole line."""
        W = np.asarray(W, dtype=np.float64)
        W2 = W * W
        return self.A * self.Wc**2 / ((W2 + self.Wr**2) * (W2 + self.Wc**2))

    def band_variance(self) -> float:
        r"""Closed-form :math:`\int S\,dW` over the band [m^2].

        Partial fractions: :math:`S = \frac{A W_c^2}{W_c^2 - W_r^2}
        \left(\frac{1}{W^2 + W_r^2} - \frac{1}{W^2 + W_c^2}\right)`.
        """
        lo, hi = self.band_rad_per_m

        def prim(W):
            return math.atan(W / self.Wr) / self.Wr - math.atan(W / self.Wc) / self.Wc

        return self.A * self.Wc**2 / (self.Wc**2 - self.Wr**2) * (prim(hi) - prim(lo))

    @property
    def band_std(self) -> float:
        """Standard deviation of the unscaled, band-limited PSD [m]."""
        return math.sqrt(self.band_variance())

    def as_dict(self) -> dict[str, float]:
        """Field values, for provenance metadata."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}


DEFAULT_PSD = IrregularityPSD()


# --------------------------------------------------------------------------------------
# Track
# --------------------------------------------------------------------------------------


def _finite_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float | np.number) and math.isfinite(v)


@numba.njit(cache=True)
def _interp_uniform(x, x0, dx, d, tol, out):  # pragma: no cover - compiled
    """Linear interpolation of samples ``d`` on the grid ``x0 + i dx`` at ``x`` into ``out``.

    Returns 0, or 1 if an x is not finite, or 2 if one is outside the grid by more than
    ``tol`` (``out`` is then incomplete). Within ``tol`` of an end the end value is taken.
    """
    n = d.shape[0]
    x_end = x0 + (n - 1) * dx
    for k in range(x.shape[0]):
        if not math.isfinite(x[k]):
            return 1
    for k in range(x.shape[0]):
        if x[k] < x0 - tol or x[k] > x_end + tol:
            return 2
    for k in range(x.shape[0]):
        u = (x[k] - x0) / dx
        i = min(max(int(math.floor(u)), 0), n - 2)
        frac = min(max(u - i, 0.0), 1.0)
        out[k] = d[i] + frac * (d[i + 1] - d[i])
    return 0


@dataclass(frozen=True, eq=False)
class Track:
    """Lateral alignment of one route on a uniform chainage grid.

    ``route`` route name; ``x0_m`` chainage of sample 0 [m]; ``dx_m`` sample spacing [m];
    ``d_m`` alignment samples [m], 1-D float64, stored read-only; ``meta`` provenance
    (psd, seed, sections, source), JSON-serialisable to be saved. Sample i is at chainage
    ``x0_m + i * dx_m``. ``curvature_per_m`` [1/m] and ``cant_m`` [m] on the same grid, or
    None (straight, level; module docstring for the signs).
    """

    route: str
    x0_m: float
    dx_m: float
    d_m: np.ndarray
    meta: dict = field(default_factory=dict)
    curvature_per_m: np.ndarray | None = None
    cant_m: np.ndarray | None = None

    def __post_init__(self):
        if not isinstance(self.route, str) or not self.route.strip():
            raise TrackError(f"Track.route must be a non-empty string, got {self.route!r}")
        if not _finite_number(self.x0_m):
            raise TrackError(f"Track {self.route!r}: x0_m must be finite, got {self.x0_m!r}")
        if not (_finite_number(self.dx_m) and self.dx_m > 0):
            raise TrackError(f"Track {self.route!r}: dx_m must be > 0, got {self.dx_m!r}")
        d = np.array(self.d_m, dtype=np.float64, copy=True)
        if d.ndim != 1 or d.size < 2:
            raise TrackError(
                f"Track {self.route!r}: d_m must be 1-D with at least 2 samples, "
                f"got shape {d.shape}"
            )
        if not np.all(np.isfinite(d)):
            bad = int(np.flatnonzero(~np.isfinite(d))[0])
            raise TrackError(
                f"Track {self.route!r}: d_m has a non-finite value at sample {bad} "
                f"(chainage {self.x0_m + bad * self.dx_m:.3f} m)"
            )
        d.setflags(write=False)
        if not isinstance(self.meta, Mapping):
            raise TrackError(f"Track {self.route!r}: meta must be a dict, got {self.meta!r}")
        object.__setattr__(self, "x0_m", float(self.x0_m))
        object.__setattr__(self, "dx_m", float(self.dx_m))
        object.__setattr__(self, "d_m", d)
        object.__setattr__(self, "meta", dict(self.meta))
        for name, limit, what in (
            ("curvature_per_m", MAX_CURVATURE_PER_M, "1/m"),
            ("cant_m", MAX_CANT_M, "m"),
        ):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.array(v, dtype=np.float64, copy=True)
            if a.shape != d.shape:
                raise TrackError(
                    f"Track {self.route!r}: {name} has shape {a.shape}, expected the grid of "
                    f"d_m {d.shape}"
                )
            bad = np.flatnonzero(~(np.abs(a) <= limit))
            if bad.size:
                i = int(bad[0])
                raise TrackError(
                    f"Track {self.route!r}: {name} is {a[i]} at sample {i} (chainage "
                    f"{self.x0_m + i * self.dx_m:.3f} m); expected finite, |value| <= "
                    f"{limit} {what}"
                )
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def is_curved(self) -> bool:
        """Whether the route has any curvature or cant (else straight and level)."""
        return any(
            v is not None and bool(np.any(v != 0.0)) for v in (self.curvature_per_m, self.cant_m)
        )

    def curvature_at(self, x):
        """Curvature at chainage ``x`` [m] -> [1/m] (0 on straight track); errors as d_at."""
        return self._at(x, self.curvature_per_m)

    def cant_at(self, x):
        """Cant (right rail above left) at chainage ``x`` [m] -> [m]; errors as d_at."""
        return self._at(x, self.cant_m)

    def __repr__(self) -> str:
        return (
            f"Track(route={self.route!r}, x={self.x0_m:.3f}..{self.x_end_m:.3f} m, "
            f"dx={self.dx_m} m, n={self.d_m.size}, source={self.meta.get('source')!r})"
        )

    def __len__(self) -> int:
        return int(self.d_m.size)

    @property
    def x_end_m(self) -> float:
        """Chainage of the last sample [m]."""
        return self.x0_m + (self.d_m.size - 1) * self.dx_m

    def chainage(self) -> np.ndarray:
        """Chainage of every sample, ``x0_m + i * dx_m`` [m]."""
        return self.x0_m + self.dx_m * np.arange(self.d_m.size, dtype=np.float64)

    def _tol(self) -> float:
        # Rounding slack at the ends of the grid [m]: far below any physical resolution.
        return 1e-9 * max(self.dx_m, abs(self.x0_m), abs(self.x_end_m))

    def _range_error(self, what: str, lo: float, hi: float) -> TrackError:
        return TrackError(
            f"route {self.route!r}: {what} {lo:.3f}..{hi:.3f} m is outside the track data "
            f"{self.x0_m:.3f}..{self.x_end_m:.3f} m; extend or re-import the track for this range"
        )

    def d_at(self, x):
        """Alignment at chainage ``x`` [m] (any shape) by linear interpolation -> d [m].

        Raises TrackError if any x is outside [x0_m, x_end_m] or not finite (no
        extrapolation). A scalar x gives a float, an array an array of the same shape.
        One compiled pass (:func:`_interp_uniform`) checks and interpolates: the estimators
        call this for every frame of every train.
        """
        return self._at(x, self.d_m)

    def _at(self, x, samples):
        """``samples`` on the grid (None: zeros) at chainage ``x``, as :meth:`d_at`."""
        xa = np.asarray(x, dtype=np.float64)
        if xa.size == 0:
            return np.empty(xa.shape)
        out = np.empty(xa.shape)
        values = self.d_m if samples is None else samples  # None: d_m for the checks only
        status = _interp_uniform(
            xa.ravel(), self.x0_m, self.dx_m, values, self._tol(), out.reshape(-1)
        )
        if status == 1:
            raise TrackError(f"route {self.route!r}: chainage requested is not finite: {x!r}")
        if status == 2:
            raise self._range_error("chainage requested", float(np.min(xa)), float(np.max(xa)))
        if samples is None:
            out[...] = 0.0
        return float(out) if out.ndim == 0 else out

    def slice(self, from_m: float, to_m: float) -> Track:
        """Sub-track on the same grid covering at least [from_m, to_m] [m].

        The result starts at the last grid point <= from_m and ends at the first grid point
        >= to_m (at least 2 samples). Raises TrackError if the range is outside the track.
        """
        if not (_finite_number(from_m) and _finite_number(to_m)) or from_m > to_m:
            raise TrackError(
                f"route {self.route!r}: slice needs finite from_m <= to_m, got {from_m!r}, {to_m!r}"
            )
        tol = self._tol()
        if from_m < self.x0_m - tol or to_m > self.x_end_m + tol:
            raise self._range_error("slice", from_m, to_m)
        n = self.d_m.size
        eps = 1e-9  # in samples: a chainage within 1e-9 dx of a grid point is on it
        i0 = min(max(math.floor((from_m - self.x0_m) / self.dx_m + eps), 0), n - 1)
        i1 = max(min(math.ceil((to_m - self.x0_m) / self.dx_m - eps), n - 1), 0)
        if i1 <= i0:
            i0, i1 = (i0, i0 + 1) if i0 < n - 1 else (i0 - 1, i0)
        meta = dict(self.meta)
        meta["slice_of_m"] = [self.x0_m, self.x_end_m]
        return Track(
            route=self.route,
            x0_m=self.x0_m + i0 * self.dx_m,
            dx_m=self.dx_m,
            d_m=self.d_m[i0 : i1 + 1],
            meta=meta,
            curvature_per_m=_cut(self.curvature_per_m, i0, i1),
            cant_m=_cut(self.cant_m, i0, i1),
        )


def _cut(a, i0, i1):
    return None if a is None else a[i0 : i1 + 1]


# --------------------------------------------------------------------------------------
# Curves
# --------------------------------------------------------------------------------------

#: [1/m] largest curvature a track may hold (R = 50 m; the model is meant for R >= ~600 m)
MAX_CURVATURE_PER_M = 0.02
#: [m] largest cant a track may hold (150 mm is the usual limit, e.g. on UK main lines)
MAX_CANT_M = 0.2


@dataclass(frozen=True)
class Curve:
    """A curve of constant radius between two clothoid transitions (docs/CURVING.md).

    It spans chainage ``from_m`` .. ``to_m`` [m] including the transitions: along the entry
    transition (``transition_m`` long) the curvature rises linearly from 0 to 1/``radius_m``
    [m] and the cant from 0 to ``cant_m`` [m]; both hold over the constant radius and fall
    back to 0 along the exit transition. ``side`` +1 turns left (looking towards increasing
    chainage), -1 right; the cant is on the outer rail, so curvature and cant share its sign.
    """

    from_m: float
    to_m: float
    radius_m: float
    cant_m: float = 0.0
    transition_m: float = 0.0
    side: int = 1

    def __post_init__(self):
        where = f"curve {self.from_m}..{self.to_m} m"
        for name in ("from_m", "to_m", "radius_m", "cant_m", "transition_m"):
            if not _finite_number(getattr(self, name)):
                raise ConfigError(f"{where}: {name} must be a finite number")
        if not self.from_m < self.to_m:
            raise ConfigError(f"{where}: from_m must be below to_m")
        if not self.radius_m >= 1.0 / MAX_CURVATURE_PER_M:
            raise ConfigError(f"{where}: radius_m {self.radius_m} must be >= 50 m")
        if not 0.0 <= self.cant_m <= MAX_CANT_M:
            raise ConfigError(f"{where}: cant_m {self.cant_m} must be within 0..{MAX_CANT_M} m")
        if not 0.0 <= 2.0 * self.transition_m <= self.to_m - self.from_m:
            raise ConfigError(
                f"{where}: two transitions of {self.transition_m} m do not fit in the curve"
            )
        if self.side not in (1, -1):
            raise ConfigError(f"{where}: side must be +1 (left) or -1 (right), got {self.side!r}")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def curve_profile(x, curves: Sequence[Curve]) -> tuple[np.ndarray, np.ndarray]:
    """(curvature [1/m], cant [m]) at chainages ``x`` of non-overlapping ``curves``."""
    x = np.asarray(x, dtype=np.float64)
    kappa = np.zeros(x.shape)
    cant = np.zeros(x.shape)
    ordered = sorted(curves, key=lambda c: c.from_m)
    for a, b in zip(ordered, ordered[1:], strict=False):
        if b.from_m < a.to_m:
            raise ConfigError(f"curves overlap: {a.from_m}..{a.to_m} m and {b.from_m}..{b.to_m} m")
    for c in ordered:
        lt = c.transition_m
        xp = [c.from_m, c.from_m + lt, c.to_m - lt, c.to_m]
        if lt == 0.0:  # abrupt: full curvature on [from_m, to_m)
            shape = ((x >= c.from_m) & (x < c.to_m)).astype(np.float64)
        else:
            shape = np.interp(x, xp, [0.0, 1.0, 1.0, 0.0], left=0.0, right=0.0)
        kappa += c.side * shape / c.radius_m
        cant += c.side * shape * c.cant_m
    return kappa, cant


def with_curves(track: Track, curves: Sequence[Curve]) -> Track:
    """``track`` with the curvature and cant of ``curves`` on its grid (recorded in its meta)."""
    for c in curves:
        if c.from_m < track.x0_m - track._tol() or c.to_m > track.x_end_m + track._tol():
            raise ConfigError(
                f"curve {c.from_m}..{c.to_m} m lies outside route {track.route!r} "
                f"({track.x0_m}..{track.x_end_m} m)"
            )
    kappa, cant = curve_profile(track.chainage(), curves)
    meta = {**track.meta, "curves": [c.as_dict() for c in curves]}
    return dataclasses.replace(track, meta=meta, curvature_per_m=kappa, cant_m=cant)


# --------------------------------------------------------------------------------------
# Synthesis
# --------------------------------------------------------------------------------------


def _scale_std(scale, where: str) -> float:
    if isinstance(scale, bool) or not isinstance(scale, str | int | float):
        raise ConfigError(
            f"{where}: irregularity scale must be full, half, double or a number, got {scale!r}"
        )
    return irregularity_std(scale)


def _json_scale(scale):
    return scale if isinstance(scale, str) else float(scale)


def _normalise_sections(sections, scale, x0: float, x_end: float, taper: float):
    """Validated [(from, to, std)] tiling [x0, x_end], base ``scale`` filling any gaps."""
    base = _scale_std(scale, "scale")
    if sections is None:
        return [(x0, x_end, base)], []
    if isinstance(sections, str | bytes) or not isinstance(sections, Iterable):
        raise ConfigError(f"sections must be a list of (from_m, to_m, scale), got {sections!r}")
    parsed = []
    for k, sec in enumerate(sections):
        if isinstance(sec, str | bytes) or not isinstance(sec, Sequence) or len(sec) != 3:
            raise ConfigError(f"sections[{k}] must be (from_m, to_m, scale), got {sec!r}")
        a, b, s = sec
        if not (_finite_number(a) and _finite_number(b)) or not a < b:
            raise ConfigError(f"sections[{k}] needs finite from_m < to_m, got {sec!r}")
        tol = 1e-9 * max(1.0, abs(x0), abs(x_end))
        if a < x0 - tol or b > x_end + tol:
            raise ConfigError(f"sections[{k}] {a}..{b} m is outside the track {x0}..{x_end} m")
        if b - a < taper:
            raise ConfigError(
                f"sections[{k}] is {b - a} m long, shorter than the {taper} m taper; "
                "lengthen it or pass a smaller taper_m"
            )
        parsed.append((float(a), float(b), _scale_std(s, f"sections[{k}]"), s))
    parsed.sort(key=lambda t: t[0])
    for (_, b0, _, _), (a1, _, _, _) in zip(parsed, parsed[1:], strict=False):
        if a1 < b0:
            raise ConfigError(f"sections overlap: one ends at {b0} m, the next starts at {a1} m")
    tiles, pos = [], x0
    for a, b, std, _ in parsed:
        if a > pos:
            if tiles and a - pos < taper:  # two tapers would overlap
                raise ConfigError(
                    f"the gap {pos}..{a} m between sections is shorter than the {taper} m "
                    "taper; close it or leave at least taper_m"
                )
            tiles.append((pos, a, base))
        tiles.append((a, b, std))
        pos = b
    if pos < x_end:
        tiles.append((pos, x_end, base))
    return tiles, [[a, b, _json_scale(s)] for a, b, _, s in parsed]


def _std_profile(x: np.ndarray, tiles, taper: float) -> np.ndarray:
    """Target std at each chainage [m]: piecewise constant, raised-cosine over each change."""
    sigma = np.empty_like(x)
    for a, _, std in tiles:
        sigma[x >= a] = std
    for (_, b, s_left), (_, _, s_right) in zip(tiles, tiles[1:], strict=False):
        if s_left == s_right or taper <= 0:
            continue
        m = np.abs(x - b) < 0.5 * taper
        ramp = 0.5 * (1.0 - np.cos(math.pi * (x[m] - (b - 0.5 * taper)) / taper))
        sigma[m] = s_left + (s_right - s_left) * ramp
    return sigma


def unit_realisation(n: int, dx_m: float, seed: int, psd: IrregularityPSD = DEFAULT_PSD):
    """``n`` samples of band-limited, PSD-shaped alignment with unit sample std [-].

    Sum of cosines at the FFT frequencies W_k = 2 pi k / (M dx) in the band, amplitude
    sqrt(2 S(W_k) dW), phase uniform from ``numpy.random.default_rng(seed)``, by one inverse
    real FFT of size M = next fast length >= n, truncated to n and divided by its std.
    """
    m = scipy.fft.next_fast_len(n, real=True)
    dW = 2.0 * math.pi / (m * dx_m)
    W = dW * np.arange(m // 2 + 1, dtype=np.float64)
    lo, hi = psd.band_rad_per_m
    # The Nyquist bin (k = m/2) is excluded: its phase cannot be represented in a real signal.
    k = np.flatnonzero((W >= lo) & (W <= hi) & (np.arange(W.size) < m / 2))
    if k.size == 0:
        raise ParameterError(
            f"no FFT frequency falls in the {psd.lambda_min_m}-{psd.lambda_max_m} m band for "
            f"{n} samples at {dx_m} m; use a longer track"
        )
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0.0, 2.0 * math.pi, size=k.size)
    amp = np.sqrt(2.0 * psd.S(W[k]) * dW)
    spec = np.zeros(W.size, dtype=np.complex128)
    spec[k] = 0.5 * m * amp * np.exp(1j * phase)  # irfft of this is sum amp cos(W x + phase)
    u = scipy.fft.irfft(spec, n=m)[:n]
    return u / u.std()


def synthesize(
    route: str,
    length_m: float,
    *,
    seed: int,
    sections=None,
    scale: str | float = "full",
    dx_m: float = 0.1,
    psd: IrregularityPSD = DEFAULT_PSD,
    x0_m: float = 0.0,
    taper_m: float = DEFAULT_TAPER_M,
) -> Track:
    """Synthetic lateral alignment of one route (docs/MODEL.md "Track irregularity", Table 3).

    Parameters
    ----------
    route : str
        Route name.
    length_m : float
        Track length [m], at least ``psd.lambda_max_m``; the grid covers at least
        [x0_m, x0_m + length_m].
    seed : int
        Seed of ``numpy.random.default_rng`` for the phases; same seed, same bits.
    sections : list of (from_m, to_m, scale), optional
        Chainage ranges [m] with their own scale ("full", "half", "double" or a factor of
        full); chainage outside every section gets ``scale``. The scale changes smoothly
        (raised cosine over ``taper_m``, centred on the boundary) so d has no step.
    scale : str or float
        Scale where no section applies (Table 3 name or factor of full).
    dx_m : float
        Sample spacing [m], below lambda_min_m / 2.
    psd : IrregularityPSD
        Shape of the spectrum and its wavelength band.
    x0_m : float
        Chainage of the first sample [m] (does not change the realisation).
    taper_m : float
        Length of a scale change at a section boundary [m].

    Returns
    -------
    Track
        ``meta`` records kind, source, psd, seed, scale, sections, taper_m, length_m.
    """
    if not isinstance(route, str) or not route.strip():
        raise ConfigError(f"route must be a non-empty string, got {route!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    if not (_finite_number(dx_m) and 0 < dx_m < psd.lambda_min_m / 2):
        raise ParameterError(
            f"dx_m must be in (0, {psd.lambda_min_m / 2}) m to sample the "
            f"{psd.lambda_min_m} m wavelength, got {dx_m!r}"
        )
    if not (_finite_number(length_m) and length_m >= psd.lambda_max_m):
        raise ParameterError(
            f"length_m must be >= {psd.lambda_max_m} m (the longest wavelength), got "
            f"{length_m!r}; synthesise a longer track and slice it"
        )
    if not _finite_number(x0_m):
        raise ParameterError(f"x0_m must be finite, got {x0_m!r}")
    if not (_finite_number(taper_m) and taper_m >= 0):
        raise ParameterError(f"taper_m must be >= 0, got {taper_m!r}")
    n = math.ceil(length_m / dx_m - 1e-9) + 1
    x_end = x0_m + (n - 1) * dx_m
    tiles, sec_meta = _normalise_sections(sections, scale, x0_m, x_end, taper_m)
    u = unit_realisation(n, dx_m, int(seed), psd)
    x = x0_m + dx_m * np.arange(n, dtype=np.float64)
    d = u * _std_profile(x, tiles, taper_m)
    meta = {
        "kind": "synthetic",
        "source": "railgrip.physics.track.synthesize",
        "psd": psd.as_dict(),
        "seed": int(seed),
        "scale": _json_scale(scale),
        "sections": sec_meta,
        "taper_m": float(taper_m),
        "length_m": float(length_m),
        "std_full_m": irregularity_std("full"),
    }
    return Track(route=route, x0_m=float(x0_m), dx_m=float(dx_m), d_m=d, meta=meta)


# --------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------


def _parse_float(text: str, path, line: int, column: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise TrackError(f"{path}:{line}: {column} is not a number: {text.strip()!r}") from None
    if not math.isfinite(v):
        raise TrackError(f"{path}:{line}: {column} is {text.strip()!r}; every value must be finite")
    return v


def from_csv(path, route: str, dx_m: float = 0.1) -> Track:
    """Import a measured alignment CSV ``chainage_m,d_m`` ([m], [m]) as a uniform Track.

    A header naming ``chainage_m`` and ``d_m`` (any order, other columns ignored) is
    optional; without one the file must have exactly those two columns. With a header, the
    optional columns ``curvature_per_m`` [1/m] and ``cant_m`` [m] (module docstring for the
    signs) give the route's curvature and cant, resampled alike. Chainage must be
    strictly increasing. Samples are resampled linearly onto x0 + i * dx_m from the first
    chainage up to the last (the final partial step, < dx_m, is dropped). Raises TrackError
    naming the file and line on any problem.
    """
    path = Path(path)
    if not (_finite_number(dx_m) and dx_m > 0):
        raise ParameterError(f"dx_m must be > 0, got {dx_m!r}")
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = [(i + 1, r) for i, r in enumerate(csv.reader(f)) if any(c.strip() for c in r)]
    except FileNotFoundError:
        raise TrackError(f"track CSV {path} does not exist") from None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise TrackError(f"cannot read track CSV {path}: {e}") from None
    if not rows:
        raise TrackError(f"track CSV {path} is empty; expected columns chainage_m,d_m")
    first_line, first = rows[0]
    try:
        [float(c) for c in first]
        has_header = False
    except ValueError:
        has_header = True
    if has_header:
        names = [c.strip().lower() for c in first]
        missing = [c for c in ("chainage_m", "d_m") if c not in names]
        if missing:
            raise TrackError(
                f"{path}:{first_line}: header {first!r} lacks column(s) {', '.join(missing)}; "
                "expected chainage_m,d_m"
            )
        ix, idd, ncol = names.index("chainage_m"), names.index("d_m"), len(names)
        extra = {n: names.index(n) for n in ("curvature_per_m", "cant_m") if n in names}
        rows = rows[1:]
    else:
        if len(first) != 2:
            raise TrackError(
                f"{path}:{first_line}: {len(first)} columns and no header; a CSV without a "
                "header must have exactly two columns chainage_m,d_m"
            )
        ix, idd, ncol = 0, 1, 2
        extra = {}
    if len(rows) < 2:
        raise TrackError(f"track CSV {path} has {len(rows)} data row(s); at least 2 are needed")
    x = np.empty(len(rows))
    d = np.empty(len(rows))
    cols = {n: np.empty(len(rows)) for n in extra}
    for j, (line, r) in enumerate(rows):
        if len(r) != ncol:
            raise TrackError(f"{path}:{line}: expected {ncol} columns, got {len(r)}: {r!r}")
        x[j] = _parse_float(r[ix], path, line, "chainage_m")
        d[j] = _parse_float(r[idd], path, line, "d_m")
        for n, k in extra.items():
            cols[n][j] = _parse_float(r[k], path, line, n)
    steps = np.diff(x)
    if np.any(steps <= 0):
        j = int(np.flatnonzero(steps <= 0)[0])
        raise TrackError(
            f"{path}:{rows[j + 1][0]}: chainage {x[j + 1]} m does not increase after "
            f"{x[j]} m; chainage must be strictly increasing"
        )
    n = math.floor((x[-1] - x[0]) / dx_m + 1e-9) + 1
    if n < 2:
        raise TrackError(
            f"track CSV {path} spans {x[-1] - x[0]} m, less than one step of dx_m = {dx_m} m"
        )
    grid = x[0] + dx_m * np.arange(n, dtype=np.float64)
    meta = {
        "kind": "measured",
        "source": str(path),
        "rows": len(rows),
        "csv_range_m": [float(x[0]), float(x[-1])],
        "resampled_dx_m": float(dx_m),
    }
    return Track(
        route=route,
        x0_m=float(x[0]),
        dx_m=float(dx_m),
        d_m=np.interp(grid, x, d),
        meta=meta,
        **{n: np.interp(grid, x, v) for n, v in cols.items()},
    )


def to_csv(track: Track, path) -> None:
    """Write ``chainage_m,d_m`` with a header, full float64 precision ([m], [m]); a curved
    track adds ``curvature_per_m,cant_m`` ([1/m], [m])."""
    cols, names = [track.chainage(), track.d_m], ["chainage_m", "d_m"]
    if track.is_curved:
        zeros = np.zeros(len(track))
        for name in ("curvature_per_m", "cant_m"):
            v = getattr(track, name)
            cols.append(zeros if v is None else v)
            names.append(name)
    data = np.column_stack(cols)
    try:
        np.savetxt(path, data, fmt="%.17g", delimiter=",", header=",".join(names), comments="")
    except OSError as e:
        raise TrackError(f"cannot write track CSV {path}: {e}") from None


# --------------------------------------------------------------------------------------
# Track file (.npz) and TrackSet
# --------------------------------------------------------------------------------------


def _as_tracks(track_or_tracks) -> list[Track]:
    if isinstance(track_or_tracks, Track):
        return [track_or_tracks]
    if isinstance(track_or_tracks, TrackSet | Mapping):
        items = list(track_or_tracks.values())
    elif isinstance(track_or_tracks, Iterable):
        items = list(track_or_tracks)
    else:
        raise TrackError(f"save needs a Track, tracks or a dict of tracks, got {track_or_tracks!r}")
    for t in items:
        if not isinstance(t, Track):
            raise TrackError(f"save needs Track objects, got {t!r}")
    return items


def checksum(track: Track) -> str:
    """:func:`railgrip.records.track_checksum` of a whole track (route, grid, d, curvature,
    cant): the ``sha256`` of its entry in a track file and the track store's route version."""
    return track_checksum(
        track.route, track.x0_m, track.dx_m, track.d_m, track.curvature_per_m, track.cant_m
    )


def save(track_or_tracks, path) -> None:
    """Write one or more routes to a track file ``path`` (.npz, no pickle), atomically."""
    tracks = _as_tracks(track_or_tracks)
    if not tracks:
        raise TrackError("save: no tracks given")
    routes = [t.route for t in tracks]
    dup = sorted({r for r in routes if routes.count(r) > 1})
    if dup:
        raise TrackError(f"save: route(s) {', '.join(dup)} given more than once")
    index = {"format": TRACK_FILE_FORMAT, "version": TRACK_FILE_VERSION, "routes": []}
    arrays = {}
    for i, t in enumerate(tracks):
        index["routes"].append(
            {
                "route": t.route,
                "x0_m": t.x0_m,
                "dx_m": t.dx_m,
                "n": len(t),
                "meta": t.meta,
                "sha256": checksum(t),
            }
        )
        arrays[f"d_{i}"] = np.asarray(t.d_m, dtype=np.float64)
        for prefix, v in (("kappa", t.curvature_per_m), ("cant", t.cant_m)):
            if v is not None:
                arrays[f"{prefix}_{i}"] = np.asarray(v, dtype=np.float64)
    try:
        index_json = json.dumps(index, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise TrackError(f"save: track metadata is not JSON-serialisable: {e}") from None
    path = Path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            np.savez(f, index=np.array(index_json), **arrays)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a track file is for every service to read
        os.replace(tmp, path)
        tmp = None
    except OSError as e:
        raise TrackError(f"cannot write track file {path}: {e}") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def load(path) -> dict[str, Track]:
    """Read a track file -> {route: Track}. Raises TrackError if missing, corrupt or foreign."""
    path = Path(path)
    if not path.is_file():
        raise TrackError(f"track file {path} does not exist; build it or check the path")
    try:
        # Open the file ourselves: np.load leaks its handle when the zip is truncated.
        with open(path, "rb") as f:
            z = np.load(f, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise ValueError("a single .npy array, not an .npz archive")
            with z:
                members = dict(z.items())
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise TrackError(f"track file {path} is corrupt or not a .npz track file: {e}") from None
    if "index" not in members:
        raise TrackError(f"track file {path} has no index; it is not a railgrip track file")
    try:
        index = json.loads(str(members["index"][()]))
    except (ValueError, TypeError, IndexError) as e:
        raise TrackError(f"track file {path}: index is not valid JSON: {e}") from None
    if not isinstance(index, dict) or index.get("format") != TRACK_FILE_FORMAT:
        got = index.get("format") if isinstance(index, dict) else None
        raise TrackError(f"{path} is not a railgrip track file (format {got!r})")
    if index.get("version") != TRACK_FILE_VERSION:
        raise TrackError(
            f"track file {path} has format version {index.get('version')!r}; this build reads "
            f"version {TRACK_FILE_VERSION}; rebuild the track file"
        )
    out: dict[str, Track] = {}
    try:
        for i, r in enumerate(index["routes"]):
            d = members[f"d_{i}"]
            if d.dtype != np.float64 or d.shape != (r["n"],):
                raise TrackError(
                    f"track file {path}: route {r['route']!r} has {d.dtype} samples of shape "
                    f"{d.shape}, expected float64 of shape ({r['n']},)"
                )
            curving = {}
            for prefix, name in (("kappa", "curvature_per_m"), ("cant", "cant_m")):
                v = members.get(f"{prefix}_{i}")  # absent: straight and level (older files)
                if v is not None and (v.dtype != np.float64 or v.shape != d.shape):
                    raise TrackError(
                        f"track file {path}: route {r['route']!r} has {prefix} of {v.dtype} "
                        f"and shape {v.shape}, expected float64 of shape {d.shape}"
                    )
                curving[name] = v
            track = Track(
                route=r["route"],
                x0_m=r["x0_m"],
                dx_m=r["dx_m"],
                d_m=d,
                meta=r["meta"],
                **curving,
            )
            digest = r.get("sha256")  # absent: a file written without it (the CRC-32 only)
            if digest is not None and digest != checksum(track):
                raise TrackError(
                    f"track file {path}: route {r['route']!r} fails its checksum (sha256 "
                    f"{str(digest)[:12]}... in the index, {checksum(track)[:12]}... in the data): "
                    "the file is damaged; rebuild it"
                )
            out[r["route"]] = track
    except (KeyError, TypeError) as e:
        raise TrackError(f"track file {path}: index and arrays do not match ({e!r})") from None
    return out


class TrackSet:
    """The track store: routes by name, looked up by (route, chainage range).

    Build from Tracks (``TrackSet([t1, t2])``), a dict, or a file (``TrackSet.load(path)``).
    """

    def __init__(self, tracks: Iterable[Track] | Mapping[str, Track] = ()):
        self._tracks: dict[str, Track] = {}
        for t in _as_tracks(tracks):
            if t.route in self._tracks:
                raise TrackError(f"TrackSet: route {t.route!r} given more than once")
            self._tracks[t.route] = t

    @classmethod
    def load(cls, path) -> TrackSet:
        """Read a track file (see :func:`load`)."""
        return cls(load(path))

    def save(self, path) -> None:
        """Write all routes to a track file (see :func:`save`)."""
        save(self, path)

    @property
    def routes(self) -> tuple[str, ...]:
        """Route names, sorted."""
        return tuple(sorted(self._tracks))

    def values(self):
        return self._tracks.values()

    def __len__(self) -> int:
        return len(self._tracks)

    def __iter__(self) -> Iterator[str]:
        return iter(self._tracks)

    def __contains__(self, route) -> bool:
        return route in self._tracks

    def __getitem__(self, route: str) -> Track:
        try:
            return self._tracks[route]
        except KeyError:
            known = ", ".join(self.routes) or "(none)"
            raise TrackError(f"no track data for route {route!r}; known routes: {known}") from None

    def get(self, route: str, from_m: float, to_m: float) -> Track:
        """Track of ``route`` covering at least [from_m, to_m] [m] (see ``Track.slice``)."""
        return self[route].slice(from_m, to_m)

    def __call__(self, route: str, x) -> np.ndarray:
        """d(x) [m] of ``route`` at chainage ``x`` [m]: a :class:`TrackLookup`."""
        return self[route].d_at(x)

    def geometry(self, route: str, x) -> tuple[np.ndarray, np.ndarray] | None:
        """(curvature [1/m], cant [m]) of ``route`` at chainage ``x`` [m], or None where the
        route is straight and level: a :class:`GeometryLookup`."""
        return track_geometry(self[route], x)


def track_geometry(track: Track, x) -> tuple[np.ndarray, np.ndarray] | None:
    """(curvature [1/m], cant [m]) of ``track`` at chainage ``x`` [m] (errors as
    :meth:`Track.d_at`), or None when the track holds neither (straight and level)."""
    if track.curvature_per_m is None and track.cant_m is None:
        return None
    return track.curvature_at(x), track.cant_at(x)


class TrackLookup(Protocol):
    """d(x) by route and chainage: what the adhesion estimator reads the track through.

    ``lookup(route, x)`` returns the lateral irregularity d [m] at chainage ``x`` [m] (an
    array of ``x``'s shape) and raises :class:`railgrip.errors.TrackError` where it has no
    data (unknown route, ``x`` outside the route's data). A :class:`TrackSet` is one (track
    files in memory), :class:`railgrip.io.trackclient.TrackClient` another (the track store
    over the bus).
    """

    def __call__(self, route: str, x: np.ndarray, /) -> np.ndarray: ...


class GeometryLookup(Protocol):
    """Curvature and cant by route and chainage, synchronised by position like d(x).

    ``geometry(route, x)`` returns ``(curvature [1/m], cant [m])`` at chainage ``x`` [m]
    (arrays of ``x``'s shape; signs as in the module docstring), or None where the route is
    straight and level, and raises :class:`railgrip.errors.TrackError` where it has no data.
    :meth:`TrackSet.geometry` is one, :meth:`railgrip.io.trackclient.TrackClient.cached_geometry`
    another.
    """

    def __call__(self, route: str, x: np.ndarray, /) -> tuple[np.ndarray, np.ndarray] | None: ...


def _same(a: Track, b: Track) -> bool:
    return (
        a.x0_m == b.x0_m
        and a.dx_m == b.dx_m
        and a.d_m.shape == b.d_m.shape
        and np.array_equal(a.d_m, b.d_m)
    )


def load_tracks(paths: Iterable) -> tuple[dict[str, Track], dict[str, str]]:
    """Read several track files -> ``({route: Track}, {route: source text})``.

    A route may be in several files if they hold the same grid and samples (it is kept
    once). TrackError for a file that does not read; ConfigError for a route given
    differently by two files.
    """
    tracks: dict[str, Track] = {}
    sources: dict[str, str] = {}
    for path in paths:
        path = Path(path)
        for route, t in load(path).items():
            if route in tracks:
                if not _same(tracks[route], t):
                    raise ConfigError(
                        f"route {route!r} is in {sources[route].split(': ')[0]} and {path.name} "
                        "with different data; serve one of them (or rename a route)"
                    )
                continue
            tracks[route] = t
            sources[route] = f"{path.name}: {t.meta.get('source', 'track file')}"
    return tracks, sources
