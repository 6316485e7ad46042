r"""Per-train streaming post-processing: KBF estimates -> adhesion features -> class, mu.

One :class:`AdhesionEstimator` per train takes the Kalman-Bucy filter's output frame by frame
(:class:`railgrip.records.CreepEstimate`: the 18 estimated states of eq. 29 with the train's
position tags), answers with :class:`railgrip.records.AdhesionEstimate` records, and runs, in
this order (paper section 5, docs/MODEL.md "Post-processing"):

1. position synchronisation (:class:`railgrip.estimation.sync.OffsetTracker`) of the front
   wheelset's tagged chainage against the stored irregularity, correlating
   ``direction * y_FF`` with d(x); in a curve, where that correlation has not acquired,
   the moment fit over the same search
   (:func:`railgrip.estimation.sync.acquire_offset_by_moment`), then the moment fit's fine
   registration;
2. the grey-box fit with track data (:class:`railgrip.estimation.lsq.GreyBoxWindow`,
   eq. 36-43) on the aligned irregularity ``d_FF = direction * d(x_FF)``: f11, f22;
3. the friction fit (:mod:`railgrip.estimation.mufit`, beyond the paper): the mu0 whose
   Polach forces best explain the estimated ones over the window, with track data;
4. the AR(2) fit without track data (:class:`railgrip.estimation.lsq.AR2Window`,
   eq. 34-35) on the estimated yaw moment M_FF: z0 and the pole frequency and damping;
5. interpretation (any :class:`railgrip.estimation.classify.AdhesionClassifier`, e.g. the
   calibrated :class:`railgrip.estimation.classify.Classifier`): class, mu, confidence.

The track comes through ``track``, a :class:`railgrip.physics.track.TrackLookup`
``(route, x (m,)) -> d (m,)`` [m] that raises :class:`railgrip.errors.TrackError` where it
has no data: a :class:`railgrip.physics.track.TrackSet` offline, the track store's chunks
fetched beforehand in the lsq service (:meth:`AdhesionEstimator.track_span` says which).
Without a track (``track=None``) only the AR(2) features are available.

Normal service (docs/NOTES.md "Normal service"):

- the speed is followed sample by sample: the grey-box regressors' 1/V terms
  (``GreyBoxWindow(speed_normalised=True)``), the friction fit's creepages and the
  classifier's calibration by speed (the window's speed samples) all take each sample's
  measured speed;
- below ``EstimatorConfig.min_speed_mps`` the estimator is not estimating: slower samples
  enter no window, the windows start afresh (the synchronisation is kept), and until they
  have filled again every answer says so (``AdhesionEstimate.estimating`` False, class
  "unknown"): a train standing at a station never reports low adhesion;
- curvature and cant are known inputs, read by position like d(x) (``geometry``, a
  :class:`railgrip.physics.track.GeometryLookup`): the curve's steady non-creep forces
  are taken off the filter's force states (:class:`CurvingBias`), eq. 39's yaw-rate
  regressor is the yaw rate in space, and the friction fit's longitudinal creepage has the
  curve's ``-l kappa`` (docs/CURVING.md C1).

Chainage conventions: tags are the body centre's odometry chainage; the front wheelset is
``direction * (c + L)`` ahead of it. A train running towards decreasing chainage has its
left on the track's right, hence the ``direction`` factors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from railgrip.errors import ParameterError, TrackError
from railgrip.estimation.classify import AdhesionClassifier
from railgrip.estimation.lsq import AR2Window, GreyBoxWindow, MovingAverage
from railgrip.estimation.mufit import fit_mu
from railgrip.estimation.sync import (
    OffsetTracker,
    acquire_offset_by_moment,
    fit_offset_line,
    refine_offset_by_moment,
)
from railgrip.physics.params import DEFAULT_SETUP, POLACH, VehicleSetup
from railgrip.physics.track import GeometryLookup, TrackLookup
from railgrip.records import UNKNOWN, AdhesionEstimate, CreepEstimate


class CurvingBias:
    r"""The steady forces of a curve that the filter's force states carry besides the creep.

    The design model of the filter (docs/MODEL.md) is straight track: in a curve its force
    states take up, beside the creep forces, every generalised force of the curve on the
    front wheelset that is not creep (docs/CURVING.md): the cant deficiency
    :math:`-m_w (V^2\kappa - g h / (2 l))` (C3) and the suspension deflected by the curve
    (C5-C6). Both are linear in the curvature and the cant, so

    .. math::

        F_b = \kappa S_y - m_w (V^2 \kappa - g h / (2 l)), \qquad M_b = \kappa S_\psi,

    with :math:`S_y, S_\psi` the front wheelset's rows of
    :func:`railgrip.physics.vehicle.linear_curving_load` at unit curvature without its creep
    term. Measured on the Mk.3 at R = 1000 m, 150 mm cant, 40 m/s (dry, full scale): the
    filter's mean F_FF - truth -2195 N against F_b -2196 N, M_FF - truth -10490 N m against
    M_b -10487 N m. The creep forces are the states minus (F_b, M_b); the creep yaw moment
    keeps its curve term :math:`-2 l^2 f_{11} \kappa` (C1), the regressors' (eq. 39 with
    :math:`\dot\psi/V + \kappa`).
    """

    def __init__(self, setup: VehicleSetup = DEFAULT_SETUP):
        from railgrip.physics.params import G_ACC
        from railgrip.physics.vehicle import (
            WHEELSET_DOF,
            full_vehicle,
            linear_creep_coefficients,
            linear_curving_load,
            linear_curving_steady_state,
        )

        iy, ipsi = (int(i) for i in WHEELSET_DOF[0])  # the front wheelset (FF)
        l = setup.vehicle.l
        f = linear_curving_load(setup, 0.0, 1.0, 0.0)  # unit curvature at rest, no cant
        f11, _ = linear_creep_coefficients(setup, POLACH["dry"])
        #: [N m/m^-1 = N m^2] and [N m^2]: suspension per unit curvature on FF's y and psi
        self.s_y = float(f[iy])
        self.s_psi = float(f[ipsi] + 2.0 * l * l * f11)  # without the creep term (C1)
        self.m_w = float(full_vehicle(setup).M[iy, iy])  # [kg] wheelset mass
        self.g_over_2l = G_ACC / (2.0 * l)  # [m/s^2 per m of cant]
        # the front wheelset's steady offset on the linear model, y0 = a k + b V^2 k + c h
        # (linear in the curve's inputs: C1, C3-C6 are; Table 1's creep slope, every level)
        k = 1e-3  # [1/m] a probe curvature (the solves are linear in it)
        y1 = linear_curving_steady_state(setup, 1.0, k, 0.0)[iy]
        y2 = linear_curving_steady_state(setup, 40.0, k, 0.0)[iy]
        y3 = linear_curving_steady_state(setup, 1.0, 0.0, 0.1)[iy]
        self.y0_b = float((y2 - y1) / k / (40.0**2 - 1.0))  # [m / (m/s^2)]
        self.y0_a = float(y1 / k - self.y0_b)  # [m^2]
        self.y0_c = float(y3 / 0.1)  # [m/m]
        # its steady yaw angle the same way: psi0 = a k + b V^2 k + c h [rad]
        p1 = linear_curving_steady_state(setup, 1.0, k, 0.0)[ipsi]
        p2 = linear_curving_steady_state(setup, 40.0, k, 0.0)[ipsi]
        p3 = linear_curving_steady_state(setup, 1.0, 0.0, 0.1)[ipsi]
        self.psi0_b = float((p2 - p1) / k / (40.0**2 - 1.0))  # [rad m / (m/s)^2]
        self.psi0_a = float(p1 / k - self.psi0_b)  # [rad m]
        self.psi0_c = float(p3 / 0.1)  # [rad/m]
        self.l = float(l)
        self.lam_r0 = float(setup.contact.conicity / setup.contact.r0)  # [1/m]

    def __call__(self, kappa, cant, V) -> tuple[np.ndarray, np.ndarray]:
        """(F_b [N], M_b [N m]) at curvature ``kappa`` [1/m], cant ``cant`` [m] (both in
        the vehicle's sign: positive turning left along its travel) and speed ``V`` [m/s]."""
        kappa, cant, V = (np.asarray(a, dtype=float) for a in (kappa, cant, V))
        F = kappa * self.s_y - self.m_w * (V * V * kappa - self.g_over_2l * cant)
        return F, kappa * self.s_psi

    def offset(self, kappa, cant, V) -> np.ndarray:
        """[m] the front wheelset's steady lateral offset in the curve (the linear model's
        steady state, :func:`railgrip.physics.vehicle.linear_curving_steady_state`)."""
        kappa, cant, V = (np.asarray(a, dtype=float) for a in (kappa, cant, V))
        return self.y0_a * kappa + self.y0_b * V * V * kappa + self.y0_c * cant

    def creepage(self, kappa, cant, V) -> np.ndarray:
        r"""[-] the front wheelset's steady creepage in the curve, :math:`|(s_x, s_y)|` with
        :math:`s_x = -\lambda y_0 / r_0 - l\kappa` and :math:`s_y = -\psi_0` (docs/MODEL.md
        "Creepages", C1; :math:`y_0, \psi_0` the linear model's steady state, as
        :meth:`offset`): what the curve asks of the contact whatever the adhesion, the
        classifier's ``curve_creepage`` condition (railgrip.estimation.classify)."""
        kappa, cant, V = (np.asarray(a, dtype=float) for a in (kappa, cant, V))
        y0 = self.offset(kappa, cant, V)
        psi0 = self.psi0_a * kappa + self.psi0_b * V * V * kappa + self.psi0_c * cant
        return np.hypot(-self.lam_r0 * y0 - self.l * kappa, psi0)


#: column of each quantity in the 18 KBF states (eq. 29)
I_Y, I_YD, I_PSI, I_PSID, I_F, I_M = 0, 1, 2, 3, 14, 16
#: [m] widening of :meth:`AdhesionEstimator.track_span` beyond the windows and searches it
#: adds up: the coarse correlation's sidelobe span (15 m) and prefilter ends (~4 m), its lag
#: bias (~3 m at 20 m/s) and the grids' rounding, with room to spare (ASSUMPTION: a bound
#: that tests/unit/test_adhesion.py checks on every lookup of the synchronising runs)
SPAN_SLACK_M = 50.0
#: [s] the deceleration is the measured speed's fall over this much time before each sample:
#: an odometer's speed steps (a tachometer's quantisation, ~0.01 m/s, ASSUMPTION) make a
#: sample-to-sample difference meaningless (0.01 m/s in 10 ms reads 1 m/s^2), over 0.5 s
#: they are 0.02 m/s^2; a constant deceleration reads exactly from 0.5 s after its onset
BRAKING_BASELINE_S = 0.5


@dataclass(frozen=True)
class EstimatorConfig:
    """Windows and synchronisation settings (defaults: the paper's 5 s and 2 s at 100 Hz)."""

    window_s: float = 5.0  # [s] least-squares window (section 5)
    average_s: float = 2.0  # [s] second moving average (section 5.1.1)
    sync: bool = True  # estimate the odometry offset; False trusts the tags
    # [s] dynamic lag of y_FF behind d, as a time (a distance V * lag): the coarse
    # correlation's bias. Measured on the Mk.3 model (dry, 20 m/s: 3.1 m); the fine
    # registration by the moment fit removes what is left.
    sync_lag_s: float = 0.155
    sync_window_m: float = 150.0  # [m] coarse correlation window
    acquire_search_m: float = 60.0  # [m] first search range for the odometry offset
    refine_every_s: float = 1.0  # [s] fine registration and friction fit interval
    # [s] the friction fit (and the reported span) can use the newest part of the window
    # only. Measured on scenarios/demo.toml: 2.5 s / 3.5 s localise the ends better (mean
    # 25 / 12.5 m against 50 m) and detect sooner (2.2 / 3.4 s against 4.4 s) but flicker
    # into 4 / 2 false alarms; the full window gives none, hence the default.
    friction_window_s: float = 5.0
    refine_search_m: float = 4.0  # [m] fine registration half-width
    min_window_fill: float = 1.0  # fraction of the window needed before answering
    # [s] interval between two answers; 0 answers every frame. The windows are updated with
    # every frame either way, so an answer is the same whatever the interval: a longer one
    # only leaves out answers (the streaming chain uses chain.REPORT_EVERY_S).
    report_every_s: float = 0.0
    # [m/s] below this speed the estimator is not estimating (docs/NOTES.md "Normal
    # service": the measurement that chose it): samples slower than it enter no window,
    # the windows start afresh when the train is that slow, and until they have filled
    # again every answer says "not estimating" (AdhesionEstimate.estimating False)
    min_speed_mps: float = 5.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(f.default, bool):  # a switch, not a number
                continue
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            positive = f.name not in ("sync_lag_s", "report_every_s")
            if not ok or (v <= 0 if positive else v < 0):
                raise ParameterError(
                    f"EstimatorConfig.{f.name} must be a finite number "
                    f"{'> 0' if positive else '>= 0'}, got {v!r}"
                )
        if self.min_window_fill > 1:
            raise ParameterError(
                f"EstimatorConfig.min_window_fill is a fraction <= 1, got {self.min_window_fill!r}"
            )


DEFAULT_CONFIG = EstimatorConfig()


class _Ring:
    """The last ``n`` rows of several columns."""

    def __init__(self, n: int, k: int):
        self.buf = np.full((n, k), np.nan)
        self.n, self.count, self.head = n, 0, 0

    def push(self, rows: np.ndarray) -> None:
        rows = rows[-self.n :]
        m = rows.shape[0]
        if self.head + m <= self.n:
            self.buf[self.head : self.head + m] = rows
        else:
            self.buf[(self.head + np.arange(m)) % self.n] = rows
        self.head = (self.head + m) % self.n
        self.count = min(self.count + m, self.n)

    def rows(self) -> np.ndarray:
        if self.count < self.n:
            return self.buf[: self.count]
        return np.roll(self.buf, -self.head, axis=0)

    def column_newest(self, col: int, last: int) -> np.ndarray:
        """Column ``col`` of the newest ``last`` rows (oldest first)."""
        k = min(last, self.count)
        i = self.head - k
        if i >= 0:
            return self.buf[i : self.head, col].copy()
        return np.concatenate((self.buf[i:, col], self.buf[: self.head, col]))

    def column_range(self, col: int, last: int) -> tuple[float, float]:
        """(min, max) of column ``col`` over the newest ``last`` rows, without reordering."""
        i = self.head - min(last, self.count)  # the newest rows: [head - last, head) around
        if i >= 0:
            parts = [self.buf[i : self.head, col]]
        else:
            parts = [c for c in (self.buf[i:, col], self.buf[: self.head, col]) if c.size]
        return min(float(c.min()) for c in parts), max(float(c.max()) for c in parts)


class _FineTracker:
    """Offset model a + b (x - x_ref) fitted to the moment-fit registrations of a train.

    Acquired from the coarse correlation's first good refinement; each later refinement
    (``delta`` from :func:`refine_offset_by_moment` around the model) is an absolute offset
    measurement at the window's centre. Measurements more than ``gate_m`` from the model are
    misses; ``max_misses`` in a row drop the lock (back to the coarse acquisition). The
    model is the weighted least-squares line through the last ``history_m`` of
    measurements (the slope is the odometry scale error), a constant until they span 50 m.
    """

    gate_m = 1.5
    max_misses = 5
    history_m = 400.0
    min_gain = 0.2  # refine_offset_by_moment's default: below it a fit carries no registration

    def __init__(self, config: EstimatorConfig):
        self.locked = False
        self.misses = 0
        self.hist: list[tuple[float, float, float]] = []  # (x_tag, offset, weight)
        self.a, self.b, self.x_ref = 0.0, 0.0, 0.0

    def offset_at(self, x_tag):
        return self.a + self.b * (np.asarray(x_tag, dtype=float) - self.x_ref)

    def update(self, x_c: float, offset: float, fit, *, coast: bool = False) -> None:
        if not fit.ok:
            if coast and self.locked and fit.gain < self.min_gain and self._near(x_c):
                return  # no information (a saturated contact): the model carries on
            self._miss()
            return
        if self.locked and abs(offset - float(self.offset_at(x_c))) > self.gate_m:
            self._miss()
            return
        self.misses = 0
        self.locked = True
        self.hist.append((x_c, offset, fit.gain))
        self.hist = [h for h in self.hist if abs(h[0] - x_c) <= self.history_m]
        x, o, w = (np.array(v) for v in zip(*self.hist, strict=True))
        self.x_ref = x_c
        self.a, self.b = fit_offset_line(x - x_c, o, w, self.b, 50.0)

    def _near(self, x_c: float) -> bool:
        """Within ``history_m`` of the newest accepted measurement."""
        return bool(self.hist) and abs(x_c - self.hist[-1][0]) <= self.history_m

    def to_dict(self) -> dict:
        """The offset model and its measurements, JSON-serialisable (see ``restore``)."""
        return {
            "a": float(self.a),
            "b": float(self.b),
            "x_ref": float(self.x_ref),
            "hist": [[float(v) for v in h] for h in self.hist],
        }

    def restore(self, d: dict) -> None:
        """Continue locked from :meth:`to_dict` output (no misses counted)."""
        self.a, self.b, self.x_ref = float(d["a"]), float(d["b"]), float(d["x_ref"])
        self.hist = [(float(x), float(o), float(w)) for x, o, w in d["hist"]]
        self.locked, self.misses = True, 0

    def _miss(self) -> None:
        self.misses += 1
        if self.misses >= self.max_misses:
            self.locked = False
            self.hist = []
            self.misses = 0


class AdhesionEstimator:
    """Streaming post-processing of one train (see the module docstring).

    :meth:`push` takes the train's creep estimates in order and answers with an
    :class:`AdhesionEstimate` of the window ending with one (``fleet``, ``train`` and
    ``origin_ns`` of that creep estimate, ``seq`` the number of the answer: :attr:`answers`
    before it, from 0 for the life of the estimator).
    """

    # columns of the window buffer (F and M: the creep forces, the curve's steady
    # non-creep part taken off; K the front wheelset's curvature along its path; Y0 its
    # steady offset in the curve, S its steady creepage there, B the deceleration braked
    # with: the classifier's conditions)
    _X, _Y, _YD, _PSI, _PSID, _F, _M, _V, _T, _K, _Y0, _S, _B = range(13)
    _NCOL = 13

    def __init__(
        self,
        classifier: AdhesionClassifier | None = None,
        track: TrackLookup | None = None,
        config: EstimatorConfig = DEFAULT_CONFIG,
        setup: VehicleSetup = DEFAULT_SETUP,
        geometry: GeometryLookup | None = None,
    ):
        self.classifier = classifier
        self.track = track
        #: curvature and cant by route and chainage (default: the track's own ``geometry``,
        #: e.g. :meth:`railgrip.physics.track.TrackSet.geometry`); None: straight and level
        self.geometry = geometry if geometry is not None else getattr(track, "geometry", None)
        self._bias: CurvingBias | None = None
        self.config = config
        self.setup = setup
        self.reach_m = setup.vehicle.c + setup.vehicle.L
        self._Kgy = setup.contact.Kgy
        self._rate: float | None = None
        self.track_errors = 0
        #: answers given so far: the ``seq`` of the next one
        self.answers = 0
        self._saved_sync: dict | None = None
        #: locks of the fine model acquired by the moment fit in a curve (the coarse
        #: correlation of y with d not acquired there)
        self.moment_acquisitions = 0
        #: the conditions (railgrip.estimation.classify.CONDITIONS) of the newest answer's
        #: window sample by sample, as given to the classifier (None: straight, constant speed)
        self.last_conditions: dict[str, np.ndarray] | None = None
        #: [m/s] the newest answer's window speeds sample by sample, as classified
        self.last_speeds: np.ndarray | None = None

    def _start(self, frame: CreepEstimate) -> None:
        c = self.config
        rate = frame.rate_hz
        w = max(3, round(c.window_s * rate))
        a = max(1, round(c.average_s * rate))
        self._rate, self._route, self._dirn = rate, frame.route, frame.direction
        self._w, self._a = w, a
        self._min_rows = min(w, max(3, round(c.min_window_fill * w)))
        self._new_windows()
        self._refine_n = max(1, round(c.refine_every_s * rate))
        self._report_n = round(c.report_every_s * rate)
        self._since_report = self._report_n  # the first answer as soon as there is one
        self._since_refine = 0
        #: True from a sample below the minimum speed until the windows answer again
        self._held = False
        #: (times [s], speeds [m/s]) of the last BRAKING_BASELINE_S of samples
        self._v_prev: tuple[np.ndarray, np.ndarray] | None = None
        self._fine = _FineTracker(c) if (self.track is not None and c.sync) else None
        saved, self._saved_sync = self._saved_sync, None
        if (
            saved is not None
            and self._fine is not None
            and saved["route"] == frame.route
            and saved["direction"] == frame.direction
        ):
            self._fine.restore(saved["fine"])
        self._tracker = None
        self._candidate: float | None = None  # [m] an unconfirmed moment acquisition
        route, track = frame.route, self.track

        def d_of_x(x, route=route):  # holds the lookup, not self: no reference cycle, so an
            # evicted train's estimator is freed at once (not at the next full collection)
            return track(route, np.asarray(x, dtype=float))

        self._d_of_x = d_of_x
        if self.track is not None and c.sync:
            lag_m = c.sync_lag_s * float(np.mean(frame.speed_mps))
            # the coarse correlation works on increasing positions: a train running towards
            # decreasing chainage is tracked in the mirrored coordinate u = -x
            sgn = frame.direction
            self._tracker = OffsetTracker(
                lambda u: d_of_x(sgn * np.asarray(u, dtype=float)),
                window_m=c.sync_window_m,
                bias_m=lag_m,
                acquire_search_m=c.acquire_search_m,
            )

    def _new_windows(self) -> None:
        """Empty windows (the synchronisation is kept): at the start of a journey, and when
        the train is slower than ``min_speed_mps``."""
        w, a, min_rows = self._w, self._a, self._min_rows
        self._ar2 = AR2Window(self._rate, w, a, min_rows=min_rows)
        self._grey = self._new_grey()
        self._y2 = MovingAverage(w)
        self._ring = _Ring(w, self._NCOL)
        self._fit_gain: float | None = None
        self._mu = None

    def _new_grey(self) -> GreyBoxWindow:
        # the regressors' 1/V terms follow the measured speed sample by sample
        return GreyBoxWindow.from_setup(
            self.setup,
            window=self._w,
            average=self._a,
            min_rows=self._min_rows,
            speed_normalised=True,
            min_speed=self.config.min_speed_mps,
        )

    def _replay_grey(self, rows: np.ndarray) -> None:
        """The grey-box window refilled from the rows held (as :meth:`push` fills it), at
        the registration just acquired: the window need not wait ``window_s`` for new data."""
        rows = rows[: rows.shape[0] - self._frame_rows]  # the newest frame's: push adds them
        if rows.shape[0] == 0:
            return
        x_ff = self._aligned(rows[:, self._X])
        try:
            d = self._dirn * self.track(self._route, x_ff)
        except TrackError:
            self.track_errors += 1
            return
        v, y = rows[:, self._V], rows[:, self._Y]
        self._grey = self._new_grey()
        self._grey.push(
            rows[:, self._F] + self._Kgy * rows[:, self._Y0],
            rows[:, self._M],
            y,
            rows[:, self._YD],
            rows[:, self._PSI],
            rows[:, self._PSID] + v * rows[:, self._K],
            d,
            v,
        )

    def reset(self) -> None:
        """Forget everything (a new journey, or after a long gap)."""
        self._rate = None

    def sync_state(self) -> dict | None:
        """The train's synchronisation, to carry over a restart of the service running it.

        A JSON-serialisable dict (route, direction and the fine offset model: offset
        a + b (x_tag - x_ref) [m] with its recent registrations), or None while there is no
        lock (nothing worth keeping). Pass it to :meth:`restore_sync` of a new estimator.
        """
        if self._rate is None or self._fine is None or not self._fine.locked:
            return None
        return {"route": self._route, "direction": int(self._dirn), "fine": self._fine.to_dict()}

    def restore_sync(self, state: dict) -> None:
        """Start from a :meth:`sync_state` saved earlier (a restarted lsq service).

        Applied when the next frame starts the estimator, if it is of the same route and
        direction (else ignored: a new journey acquires afresh); the estimator is then locked
        at once and only the windows have to fill from new data (``window_s``) before the
        first answer with track features. Raises ParameterError for a malformed state.
        """
        try:
            route, dirn, fine = state["route"], state["direction"], state["fine"]
            probe = _FineTracker(self.config)
            probe.restore(fine)
            ok = (
                isinstance(route, str)
                and dirn in (1, -1)
                and all(math.isfinite(v) for v in (probe.a, probe.b, probe.x_ref))
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(
                f"not a synchronisation state ({exc!r}); start without it"
            ) from None
        if not ok:
            raise ParameterError(f"not a synchronisation state: {state!r:.120}; start without it")
        self._saved_sync = {"route": route, "direction": int(dirn), "fine": fine}
        self._rate = None

    @property
    def synchronised(self) -> bool:
        """True when d(x) is registered (always, when synchronisation is off)."""
        return self._fine is None or self._fine.locked

    def _aligned(self, x_tag: np.ndarray) -> np.ndarray | None:
        """Best estimate of the true FF chainage for tagged positions, or None."""
        if self._fine is None:
            return x_tag
        if not self._fine.locked:
            return None
        return x_tag - self._fine.offset_at(x_tag)

    def _refine(self) -> None:
        """Fine registration by the moment fit around the current offset model."""
        rows = self._ring.rows()
        if rows.shape[0] < 50:
            return
        x_tag = rows[:, self._X]
        if self._fine.locked:
            offset = self._fine.offset_at(x_tag)
        elif self._tracker.locked:  # acquisition: start from the coarse correlation
            offset = x_tag - self._dirn * self._tracker.aligned(self._dirn * x_tag)
        elif self.geometry is not None and self._ring.column_range(self._K, rows.shape[0]) != (
            0.0,
            0.0,
        ):
            self._acquire_by_moment(rows)
            return
        else:
            return
        sgn = self._dirn
        try:
            fit = refine_offset_by_moment(
                x_tag - offset,
                rows[:, self._Y],
                rows[:, self._PSID],
                rows[:, self._M],
                lambda x: sgn * self._d_of_x(x),
                search_m=self.config.refine_search_m,
            )
        except TrackError:
            self.track_errors += 1
            return
        self._fit_gain = fit.gain
        # in a curve the saturated contact can leave d nothing to explain for hundreds of
        # metres (low rail entering a curve): such fits are no evidence against the model
        curved = self.geometry is not None and self._ring.column_range(self._K, rows.shape[0]) != (
            0.0,
            0.0,
        )
        self._fine.update(
            float(np.mean(x_tag)), float(np.mean(offset)) - fit.delta_m, fit, coast=curved
        )
        self._fit_friction(rows)

    def _acquire_by_moment(self, rows: np.ndarray) -> None:
        """In a curve, where the coarse correlation of y with d has not acquired, the moment
        fit over the coarse search (:func:`railgrip.estimation.sync.acquire_offset_by_moment`):
        a registration confirmed by the next one within the fine gate locks the fine model
        (two in a row, ``refine_every_s`` apart)."""
        if rows.shape[0] < self._min_rows:
            return
        sgn = self._dirn
        x_tag = rows[:, self._X]
        try:
            fit = acquire_offset_by_moment(
                x_tag,  # around offset 0, as the coarse acquisition
                rows[:, self._Y],
                rows[:, self._PSID],
                rows[:, self._M],
                lambda x: sgn * self._d_of_x(x),
                search_m=self.config.acquire_search_m,
            )
        except TrackError:
            self.track_errors += 1
            return
        if not fit.ok:
            self._candidate = None
            return
        offset = -fit.delta_m  # tagged minus true: x_true = x_tag + delta
        seen, self._candidate = self._candidate, offset
        if seen is not None and abs(offset - seen) <= self._fine.gate_m:
            self.moment_acquisitions += 1
            self._fit_gain = fit.gain
            self._fine.update(float(np.mean(x_tag)), offset, fit)
            self._candidate = None
            self._replay_grey(rows)
            self._fit_friction(rows)

    def _fit_friction(self, rows: np.ndarray) -> None:
        """Friction fit over the newest ``friction_window_s`` (:mod:`railgrip.estimation.mufit`)."""
        rows = rows[-max(10, round(self.config.friction_window_s * self._rate)) :]
        x = self._aligned(rows[:, self._X])
        if x is None:
            return
        r = rows
        try:
            d = self._dirn * self._d_of_x(x)
        except TrackError:
            self.track_errors += 1
            return
        self._mu = fit_mu(
            r[:, self._Y],
            r[:, self._YD],
            r[:, self._PSI],
            r[:, self._PSID],
            d,
            r[:, self._V],
            r[:, self._F],
            r[:, self._M],
            self.setup,
            kappa=r[:, self._K],
        )

    def _continues(self, frame: CreepEstimate) -> bool:
        """Whether ``frame`` continues the current journey (else :meth:`push` starts anew)."""
        return (
            self._rate is not None
            and frame.rate_hz == self._rate
            and frame.route == self._route
            and frame.direction == self._dirn
        )

    def track_span(self, frame: CreepEstimate) -> tuple[float, float] | None:
        """The chainage range [m] of ``frame.route`` whose d(x) :meth:`push` of ``frame`` may
        look up (None without a track): a bound, for fetching track data beforehand.

        The front wheelset's tags of the frame and of the rows held in the window, moved by
        the largest offset the synchronisation may apply (its current models' at those tags,
        or a restored one), widened by the coarse correlation window, the acquisition and
        fine searches and :data:`SPAN_SLACK_M`.
        """
        if self.track is None:
            return None
        c = self.config
        x_tag = frame.chainage_m + frame.direction * self.reach_m
        lo, hi = float(x_tag.min()), float(x_tag.max())
        models = []
        if self._continues(frame):
            if self._ring.count:
                r_lo, r_hi = self._ring.column_range(self._X, self._ring.count)
                lo, hi = min(lo, r_lo), max(hi, r_hi)
            if self._fine is not None and self._fine.locked:
                models.append(self._fine.offset_at)
            if self._tracker is not None and self._tracker.acquired:
                sgn = self._dirn
                models.append(lambda x: self._tracker.offset_at(sgn * np.asarray(x)))
        elif self._saved_sync is not None:
            probe = _FineTracker(c)
            probe.restore(self._saved_sync["fine"])
            models.append(probe.offset_at)
        shift = max([0.0, *(float(np.max(np.abs(m(np.array([lo, hi]))))) for m in models)])
        reach = c.sync_window_m + c.acquire_search_m + c.refine_search_m + SPAN_SLACK_M + shift
        return lo - reach, hi + reach

    def push(self, frame: CreepEstimate, *, gap: bool = False) -> AdhesionEstimate | None:
        """Process one creep estimate; return the interpretation of the window ending with it.

        ``gap``: samples are missing before ``frame`` (the windows see the discontinuity).
        Samples slower than ``config.min_speed_mps`` enter no window: the windows start
        afresh at such a sample, and from it until they have filled again the answers (at
        the usual interval) say "not estimating".
        """
        if not self._continues(frame):
            self._start(frame)
        sgn = frame.direction
        n = frame.n
        t_all = frame.t0_ns / 1e9 + np.arange(n) / frame.rate_hz
        slow = frame.speed_mps < self.config.min_speed_mps
        k0 = 0
        if slow.any():
            k0 = int(np.flatnonzero(slow)[-1]) + 1  # the samples after the last slow one
            if not self._held or self._ring.count:
                self._new_windows()
            self._held = True
            gap = True
        x_tag_all = frame.chainage_m + sgn * self.reach_m  # front wheelset, tagged
        if k0 == n:
            return self._not_estimating(frame, x_tag_all, t_all)
        x = frame.x[k0:]
        x_tag = x_tag_all[k0:]
        v = frame.speed_mps[k0:]
        t = t_all[k0:]
        m = n - k0
        y = x[:, I_Y]
        F, M, kappa = x[:, I_F], x[:, I_M], None
        y0 = s0 = 0.0
        if self.geometry is not None:  # at the synchronised position where there is one
            x_g = self._aligned(x_tag)
            kappa, F, M = self._curving(frame.route, x_tag if x_g is None else x_g, v, F, M)
            if kappa is not None:
                y0 = self._bias.offset(kappa, self._cant, v)
                s0 = self._bias.creepage(kappa, self._cant, v)
        rows = np.empty((m, self._NCOL))  # the _X ... _B columns
        rows[:, self._X] = x_tag
        rows[:, self._Y : self._PSID + 1] = x[:, I_Y : I_PSID + 1]  # y, y', psi, psi'
        rows[:, self._F] = F
        rows[:, self._M] = M
        rows[:, self._V] = v
        rows[:, self._T] = t
        rows[:, self._K] = 0.0 if kappa is None else kappa
        rows[:, self._Y0] = y0
        rows[:, self._S] = s0
        rows[:, self._B] = self._braking(t, v)
        self._ring.push(rows)
        self._frame_rows = m
        ar = self._ar2.push(M, gap=gap)
        self._y2.push_many(y * y)
        if self._fine is not None:
            if not self._fine.locked:
                try:
                    self._tracker.push(sgn * x_tag, sgn * y)
                except TrackError:
                    self.track_errors += 1
            self._since_refine += m
            if self._since_refine >= self._refine_n:
                self._since_refine = 0
                self._refine()
        elif self.track is not None:  # tags trusted: the friction fit alone, on the same clock
            self._since_refine += m
            if self._since_refine >= self._refine_n:
                self._since_refine = 0
                self._fit_friction(self._ring.rows())
        grey = None
        x_ff = self._aligned(x_tag)  # after this frame's synchronisation
        if self.track is not None and x_ff is not None:
            try:
                d = sgn * self.track(frame.route, x_ff)
            except TrackError:
                self.track_errors += 1
                d = None
            if d is not None:
                psid = x[:, I_PSID]
                if kappa is not None:
                    # the yaw rate in space, psi' + V kappa (C1): eq. 39's psi'/V + kappa;
                    # the lateral force lumps the gravitational stiffness (docs/MODEL.md), whose
                    # steady part in a curve, -Kgy y0 (the wheelset mm off the centreline),
                    # eq. 38 has no regressor for: taken off
                    psid = psid + v * kappa
                    F = F + self._Kgy * y0
                grey = self._grey.push(F, M, y, x[:, I_YD], x[:, I_PSI], psid, d, v)
        if ar is None and grey is None:
            if self._held:
                return self._not_estimating(frame, x_tag_all, t_all)
            return None
        self._held = False
        self._since_report += n
        if self._since_report < self._report_n:
            return None
        self._since_report = 0
        last = self._ring.count
        if self._mu is not None and self.classifier is not None:  # what the class rests on
            last = max(10, round(self.config.friction_window_s * self._rate))
        lo, hi = self._ring.column_range(self._X, last)
        span = self._aligned(np.array([lo, hi]))  # a line in x: its ends map to the ends
        span = np.array([lo, hi]) if span is None else span
        offset = None
        if self._fine is not None and x_ff is not None:
            offset = float(x_tag[-1] - x_ff[-1])
        excitation = math.sqrt(self._y2.value)
        conditions = None
        curved = self.geometry is not None  # else straight and level: no curve columns
        if curved and self._ring.column_range(self._K, self._ring.count) != (0.0, 0.0):
            # in a curve the wheelset's steady offset is no excitation: the spread of y
            # about it (the linear model's) over the window
            r = self._ring.column_newest(self._Y, self._ring.count)
            r = r - self._ring.column_newest(self._Y0, self._ring.count)
            excitation = float(np.std(r))
        # the calibration follows the window's measured speed and conditions sample by sample
        speeds = self._ring.column_newest(self._V, last)
        s_hi = self._ring.column_range(self._S, last)[1] if curved else 0.0
        b_hi = self._ring.column_range(self._B, last)[1]
        if s_hi > 0.0 or b_hi > 0.0:
            conditions = {
                "curve_creepage": self._ring.column_newest(self._S, last),
                "braking_mps2": self._ring.column_newest(self._B, last),
            }
        features = _features(
            ar, grey, offset, excitation, self._fit_gain, self._mu if grey else None
        )
        if conditions is not None:
            features["curve_creepage"] = float(np.mean(conditions["curve_creepage"]))
            features["braking_mps2"] = float(np.mean(conditions["braking_mps2"]))
        self.last_conditions = conditions
        self.last_speeds = speeds
        if self.classifier is not None:
            if conditions is None:
                cls, mu, conf = self.classifier.classify(features, speeds)
            else:
                cls, mu, conf = self.classifier.classify(features, speeds, **conditions)
        else:
            cls, mu, conf = UNKNOWN, None, 0.0
        answer = AdhesionEstimate(
            fleet=frame.fleet,
            train=frame.train,
            seq=self.answers,
            route=frame.route,
            direction=frame.direction,
            t_ns=round(float(t[-1]) * 1e9),
            window_s=self.config.window_s,
            from_m=float(np.min(span)),
            to_m=float(np.max(span)),
            speed_mps=float(np.mean(speeds)),
            adhesion_class=cls,
            mu_estimate=mu,
            confidence=conf,
            features=features,
            origin_ns=frame.origin_ns,
        )
        self.answers += 1
        return answer

    def _braking(self, t: np.ndarray, v: np.ndarray) -> np.ndarray:
        """[m/s^2] the deceleration at each sample, from the measured speed: its fall since
        the earliest sample at most :data:`BRAKING_BASELINE_S` before it (this frame's or the
        previous frames'), over the time between them; 0 where the speed rises or holds, and
        at a train's first sample (the Mk.3 coach is a trailer: only braking loads its
        wheels)."""
        if self._v_prev is None:
            T, V = t, v
        else:
            T, V = np.concatenate((self._v_prev[0], t)), np.concatenate((self._v_prev[1], v))
        j = np.searchsorted(T, t - (BRAKING_BASELINE_S + 1e-9), side="left")  # <= each's own
        dt = t - T[j]
        a = np.zeros(t.shape[0])
        ok = dt > 0.0
        a[ok] = (V[j[ok]] - v[ok]) / dt[ok]
        keep = np.searchsorted(T, T[-1] - (BRAKING_BASELINE_S + 1e-9), side="left")
        self._v_prev = (T[keep:].copy(), V[keep:].copy())
        return np.maximum(a, 0.0, out=a)

    def _curving(self, route, x_ff, v, F, M):
        """(path curvature [1/m] or None, creep F [N], creep M [N m]) of the front wheelset
        at chainages ``x_ff``: the filter's forces less the curve's steady non-creep part
        (:class:`CurvingBias`); the forces unchanged where the route is straight and level
        or its geometry cannot be read (counted in ``track_errors``)."""
        try:
            g = self.geometry(route, x_ff)
        except TrackError:
            self.track_errors += 1
            return None, F, M
        if g is None:
            return None, F, M
        if self._bias is None:
            self._bias = CurvingBias(self.setup)
        sgn = self._dirn  # a train running the other way sees -kappa, -h
        kappa, cant = sgn * np.asarray(g[0]), sgn * np.asarray(g[1])
        self._cant = cant
        Fb, Mb = self._bias(kappa, cant, v)
        return kappa, F - Fb, M - Mb

    def _not_estimating(
        self, frame: CreepEstimate, x_tag: np.ndarray, t: np.ndarray
    ) -> AdhesionEstimate | None:
        """The answer while the train is too slow (or its windows refill): "not
        estimating", at the front wheelset's newest position, at the usual interval."""
        self._since_report += frame.n
        if self._since_report < self._report_n:
            return None
        self._since_report = 0
        x = self._aligned(x_tag[-1:])
        x_ff = float((x_tag[-1:] if x is None else x)[0])
        offset = None if x is None or self._fine is None else float(x_tag[-1] - x_ff)
        answer = AdhesionEstimate(
            fleet=frame.fleet,
            train=frame.train,
            seq=self.answers,
            route=frame.route,
            direction=frame.direction,
            t_ns=round(float(t[-1]) * 1e9),
            window_s=self.config.window_s,
            from_m=x_ff,
            to_m=x_ff,
            speed_mps=float(np.mean(frame.speed_mps)),
            adhesion_class=UNKNOWN,
            mu_estimate=None,
            confidence=0.0,
            features=_features(None, None, offset, None, None, None),
            origin_ns=frame.origin_ns,
            estimating=False,
        )
        self.answers += 1
        return answer


def _f(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _features(ar, grey, offset, excitation, fit_gain, mu) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for k in ("z0", "pole_freq_hz", "pole_damping"):
        out[k] = _f(ar[k]) if ar else None
        out[k + "_avg"] = _f(ar[k + "_avg"]) if ar else None
    for k in ("f11", "f22", "f11_avg", "f22_avg", "r2_F", "r2_M"):
        out[k] = _f(grey[k]) if grey else None
    out["sync_offset_m"] = _f(offset)  # tagged minus estimated true chainage [m]
    out["moment_fit"] = _f(fit_gain) if grey else None  # share of M explained by d (eq. 37)
    out["mu_fit"] = _f(mu.mu_best) if mu else None  # railgrip.estimation.mufit
    out["mu_lower"] = _f(mu.mu_lower) if mu else None
    out["saturation"] = _f(mu.saturation) if mu else None
    out["excitation_m"] = _f(excitation)  # RMS of y_FF over the window [m]
    return out
