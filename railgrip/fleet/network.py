r"""The network-wide adhesion picture: fusion of every train's windowed estimates by segment.

Each route is cut into segments :math:`[k\,\Delta, (k+1)\,\Delta)` of length
:math:`\Delta` = ``segment_m`` [m] (the last one ends at the route's end). The per-train
pipeline delivers one :class:`railgrip.records.AdhesionEstimate` every ~0.1 s per train (an
*observation*: its span ``from_m``..``to_m``, time ``t_ns / 1e9`` [s], class, confidence and
mu), each summarising a sliding window of the train's recent running (a chainage span of
75-200 m; consecutive windows overlap heavily). :class:`NetworkPicture` folds them into one
estimate per segment, published as :class:`railgrip.records.NetworkSegment` records, and keeps
the alerts (:mod:`railgrip.fleet.alerts`), published as :class:`railgrip.records.Alert`
events; :mod:`railgrip.fleet.snapshot` saves and restores it as JSON.

Attribution (where an observation's evidence goes)
--------------------------------------------------
A windowed detector that reports "low" when more than half of its window lies on a patch
changes its answer exactly when the window's *midpoint* crosses a patch end (for any window
length up to twice the patch length), whichever way the train runs. So the midpoint is an
unbiased locator, and the window's newest part is not (it leads the midpoint by half a window,
75-100 m at 30-40 m/s). An observation is therefore attributed to its *core*: the span of
length :math:`c = \max(1, \min(\texttt{core\_m}, \texttt{to\_m} - \texttt{from\_m}))` [m]
centred on the window's midpoint (clipped to the route), and it supports each segment the
core overlaps with weight :math:`w` = overlap / :math:`c` (its overlap fraction).
``core_m`` defaults to ``segment_m``; ``core_m = inf`` gives plain whole-span overlap weighting.
Observations of class "unknown" carry no class: they are counted, and they count as doubt in
the pass of their train they fall in (``Passes``); those of a train that is not estimating
(``AdhesionEstimate.estimating`` False: below the estimator's minimum speed) are counted and
otherwise ignored.

Measured (tests/unit/test_network.py generator: one train at 20-40 m/s either way over a 200 m
low patch whose ends sit 0-37 m into a segment, 5 s windows reporting "low" once more than half
their span is on the patch, 10 Hz): the ends are found within half a segment (max 25 m, mean
12 m) with the default core, 25 m and 25 m with a 25 m core or whole-span weighting; with 10 %
of the observations misclassified at random, 25 m (default), 25 m and 37 m (whole span). A
detector that lags by 1 s shifts the ends by the distance run in that second (max 63 m at 40
m/s, whatever the attribution): the estimate's span must be the data's span.

Passes
------
A pass is the run of observations of one train over one segment; an observation of the same
train more than ``pass_gap_s`` (default 30 s) after that train's last one on the segment opens a
new pass. Per pass :math:`p` the picture accumulates, over its observations :math:`i` (class
:math:`k_i`, confidence :math:`q_i`, estimate :math:`\mu_i`):

- :math:`A_p = \sum w_i`, the class masses :math:`V_{p,k} = \sum_{k_i = k} w_i q_i` for
  k in good/low/vlow, and :math:`\sum w_i q_i \mu_i`, :math:`\sum w_i q_i` over those with a mu;
- the extent :math:`[lo_p, hi_p]` of the window midpoints of those observations, and the
  coverage :math:`\kappa_p = \min(1, (hi_p - lo_p) / \ell)` with :math:`\ell` the segment's
  length: the distance the midpoints have swept while touching the segment, per segment
  length. It grows with the distance run (not with the number of observations, which overlap
  heavily), is 0 for a single observation and reaches 1 during any pass that runs through;
- the doubt: the number :math:`u_p` of the train's "unknown" observations touching the segment
  since the pass began (its first classed observation there), against the number :math:`n_p`
  of its classed ones, and the pass's informative share :math:`f_p = n_p / (n_p + u_p)`;
- the mean detector confidence :math:`\bar q_p = \sum_k V_{p,k} / A_p`, the class shares
  :math:`s_{p,k} = V_{p,k} / \sum_k V_{p,k}` and the pass estimate
  :math:`\mu_p = \sum w q \mu / \sum w q`.

Fusion across passes (adhesion is ephemeral: the newest pass dominates)
-----------------------------------------------------------------------
Passes are ranked newest first by their last observation time :math:`t_p`; :math:`t_0` is the
newest. Each pass gets the discount

.. math::

    d_p = e^{-(t_0 - t_p)/\tau}
          \prod_{q \text{ newer than } p} \left(1 - (1 - \rho)\,\kappa_q f_q\right)

with ``tau_s`` :math:`\tau` (default 900 s) and ``recency`` :math:`\rho` (default 0.25): every
fully covering newer pass multiplies an older pass's weight by :math:`\rho`, and a newer pass
still sweeping into the segment discounts it only in proportion to what it has covered (so the
estimate hands over smoothly while a train crosses the segment). A newer pass hands the segment
over only as far as its observations there were classed (:math:`f_q`): one whose windows over
the segment were mostly "unknown" (the estimator could not tell) does not overrule an older
pass that could, whatever its few classed windows say. Measured on generated service-profile
scenarios (docs/NOTES.md "Fleet picture in service"): every false alarm of the soak seeds 2007
and 2009 and of the lab soak seed 1009 was such a pass, two or three low / very low windows
among unknown ones on half-scale track, overruling an older train's good pass (bad share
:math:`1 / (1 + \rho) = 0.8` at a detector confidence near 1: fused confidence 0.77-0.81). With
:math:`\omega_p = d_p \kappa_p \bar q_p`:

- class shares :math:`S_k = \sum_p \omega_p s_{p,k} / \sum_p \omega_p` and the bad share
  :math:`B = S_\text{low} + S_\text{vlow}`: the class is low or vlow if :math:`B > 1/2`,
  else good (an ordinal vote: low/vlow confusion never lets "good" win by plurality); within
  low/vlow it is vlow if :math:`S_\text{vlow} / B > 1/2`. While the newest pass is still
  sweeping into the segment (:math:`\kappa < 1`) a change of the current class needs the
  margin ``class_hysteresis`` :math:`h` (default 0.1): good turns bad only if
  :math:`B > 1/2 + h`, bad turns good only if :math:`B < 1/2 - h` (likewise low/vlow), so a
  misclassified observation during the handover from an old pass to a new one cannot make the
  class flicker. The class is "unknown" (confidence 0, no mu) until one retained pass has
  reached coverage ``min_coverage`` (default 1: the midpoints have swept a segment length while
  touching it, i.e. a train's window midpoint has reached the segment's centre; at the start of
  a run, a segment length further), or when no pass carries any confidence: a few observations
  never paint a class;
- :math:`\mu = \sum_p d_p \kappa_p m_p \mu_p / \sum_p d_p \kappa_p m_p`, with
  :math:`m_p = \sum w q\,[\mu_i \text{ given}] / A_p` (None when no pass has a mu);
- confidence :math:`C = S_\text{win} \cdot \frac{\sum_p d_p \kappa_p \bar q_p}{\sum_p d_p
  \kappa_p} \cdot \min(1, \sum_p d_p \kappa_p)`: the share of the winning side (good, or low
  and vlow together), times the coverage-weighted detector confidence, times the discounted
  coverage (a segment only ever grazed stays unsure).

At most ``max_passes`` (default 6) newest passes are kept (the next would weigh
:math:`\le \rho^6 \approx 2\cdot10^{-4}`); ``n_passes`` counts every pass ever seen and
``trains`` the trains behind them (the latest ``MAX_SEGMENT_TRAINS``, 64). After a patch
clears, the first full pass that sees good adhesion outweighs all older passes together
(:math:`1 > \rho + \rho^2 + \dots = 1/3`), so the picture clears within one pass of a
consistent detector.

Published state
---------------
:meth:`NetworkPicture.observe` returns the records to publish: a NetworkSegment for each
segment whose *published* state changed (class, ``n_passes`` or the number of trains changed,
the confidence moved by ``publish_confidence_step`` (default 0.05) or mu by
``publish_mu_step`` (default 0.005) since the last publication), in segment order, then the
Alert events the observation caused. A class change is always published, so the published
history has every class transition at its time. ``seq`` counts each output stream from 0
(per segment; per route for alerts) for the life of the picture object: a restored picture
starts them at 0 again.

Alerts
------
A segment *alerts* once its class is low or vlow with confidence >= ``alert_confidence``
(default 0.6), and stops when its class is good with confidence >= ``clear_confidence``
(default 0.5). One alert covers each contiguous region of alerting segments, bridging gaps of
at most ``alert_gap_m`` (default 50 m) with no segment known good; it is raised once,
updated while its region grows, shrinks, changes severity or another train passes, and ends
cleared or merged into another: the rules are :mod:`railgrip.fleet.alerts`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from operator import attrgetter

from railgrip.errors import ConfigError, MessageError, ParameterError
from railgrip.fleet.alerts import RouteAlerts
from railgrip.records import ID_RE, ID_RULE, LOW_CLASSES, AdhesionEstimate, Alert, NetworkSegment

__all__ = [
    "CHAIN_M",
    "MU_BANDS",
    "OPERATIONAL_FUSION",
    "FusionConfig",
    "NetworkPicture",
    "ObservationError",
    "mu_band",
    "operational_picture",
]

_T_LAST = attrgetter("t_last")
#: trains a segment names (NetworkSegment.trains): the most recent first seen, at most
MAX_SEGMENT_TRAINS = 64

#: operators' bands of mu (docs/MODEL.md "Interpretation"): (label, lower bound [-]); the last band
#: is "0.03 and below"
MU_BANDS: tuple[tuple[str, float], ...] = (
    (">=0.15", 0.15),
    ("0.10-0.15", 0.10),
    ("0.08-0.10", 0.08),
    ("0.05-0.08", 0.05),
    ("0.03-0.05", 0.03),
    ("<=0.03", -math.inf),
)


def mu_band(mu: float | None) -> str:
    """The operators' band of a friction coefficient: ">=0.15", "0.10-0.15", "0.08-0.10",
    "0.05-0.08", "0.03-0.05" (above 0.03) or "<=0.03"; "unknown" for None or NaN."""
    if mu is None or not math.isfinite(mu):
        return "unknown"
    if mu <= 0.03:
        return "<=0.03"
    for label, lo in MU_BANDS:
        if mu >= lo:
            return label
    return "<=0.03"  # unreachable: mu > 0.03 meets the 0.03-0.05 band


class ObservationError(MessageError):
    """An adhesion estimate the picture cannot take; ``reason`` is the rejection counter key:
    ``unknown_route`` or ``outside_route``."""


def _finite(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class FusionConfig:
    """Settings of :class:`NetworkPicture` (the rules are in the module docstring).

    segment_m : segment length [m], > 0 (default 50).
    core_m : length of the central part of a window its evidence is attributed to [m]; None
        means ``segment_m``; ``inf`` means the whole window.
    pass_gap_s : a train's observations of a segment more than this apart [s] are two passes.
    tau_s : age time constant of the across-pass weights [s].
    recency : factor [-] in (0, 1] each fully covering newer pass applies to an older pass.
    max_passes : newest passes kept per segment.
    min_coverage : coverage [-] one pass must reach before a segment gets a class.
    class_hysteresis : share margin [-] a class change needs beyond one half.
    alert_confidence, clear_confidence : [-] thresholds to raise / clear a segment's alert.
    alert_gap_m : [m] the longest gap, with no segment known good, within one alert's region.
    min_bad_confidence : [-] a segment enters low / vlow only with at least this fused
        confidence (it keeps its class otherwise); once bad, the usual rules apply.
    bad_share : [-] in [0.5, 1): the share of low and vlow a segment needs to be bad (the
        hysteresis ``class_hysteresis`` is added to it and taken from it as for one half).
        Above one half, good windows outweigh bad ones: with whole-window attribution a
        segment near a patch's end is covered by bad windows (the patch fills enough of them)
        and by good ones (the patch misses them or barely enters them); the segment is good
        unless the bad windows outnumber the good ones ``bad_share / (1 - bad_share)`` to 1.
    publish_confidence_step, publish_mu_step : change of confidence [-] / mu [-] since the
        last publication that makes a segment publish again.
    """

    segment_m: float = 50.0
    core_m: float | None = None
    pass_gap_s: float = 30.0
    tau_s: float = 900.0
    recency: float = 0.25
    max_passes: int = 6
    min_coverage: float = 1.0
    class_hysteresis: float = 0.1
    alert_confidence: float = 0.6
    clear_confidence: float = 0.5
    alert_gap_m: float = 50.0
    min_bad_confidence: float = 0.0
    bad_share: float = 0.5
    publish_confidence_step: float = 0.05
    publish_mu_step: float = 0.005

    def __post_init__(self):
        def need(ok: bool, what: str):
            if not ok:
                raise ParameterError(f"FusionConfig: {what}")

        need(
            _finite(self.segment_m) and self.segment_m > 0,
            f"segment_m {self.segment_m} must be > 0",
        )
        need(
            self.core_m is None or (isinstance(self.core_m, int | float) and self.core_m >= 1.0),
            f"core_m {self.core_m} must be None or >= 1 m (inf for the whole window)",
        )
        need(_finite(self.pass_gap_s) and self.pass_gap_s > 0, "pass_gap_s must be > 0")
        need(_finite(self.tau_s) and self.tau_s > 0, "tau_s must be > 0")
        need(_finite(self.recency) and 0 < self.recency <= 1, "recency must be in (0, 1]")
        need(isinstance(self.max_passes, int) and self.max_passes >= 1, "max_passes must be >= 1")
        need(
            _finite(self.min_coverage) and 0 <= self.min_coverage <= 1,
            "min_coverage must be in [0, 1]",
        )
        need(
            _finite(self.class_hysteresis) and 0 <= self.class_hysteresis < 0.5,
            "class_hysteresis must be in [0, 0.5)",
        )
        for name in ("alert_confidence", "clear_confidence"):
            v = getattr(self, name)
            need(_finite(v) and 0 <= v <= 1, f"{name} {v} must be in [0, 1]")
        need(
            _finite(self.publish_confidence_step) and self.publish_confidence_step > 0,
            "publish_confidence_step must be > 0",
        )
        need(
            _finite(self.publish_mu_step) and self.publish_mu_step > 0,
            "publish_mu_step must be > 0",
        )
        need(_finite(self.alert_gap_m) and self.alert_gap_m >= 0, "alert_gap_m must be >= 0")
        need(
            _finite(self.bad_share) and 0.5 <= self.bad_share < 1.0,
            f"bad_share {self.bad_share} must be in [0.5, 1)",
        )
        need(
            self.bad_share + self.class_hysteresis < 1.0,
            "bad_share + class_hysteresis must be < 1",
        )

    @property
    def core_length_m(self) -> float:
        return self.segment_m if self.core_m is None else float(self.core_m)


class _Pass:
    """Accumulators of one pass (see the module docstring for the symbols)."""

    __slots__ = (
        "train",
        "t_first",
        "t_last",
        "n",
        "A",
        "vg",
        "vl",
        "vv",
        "mm",
        "mw",
        "lo",
        "hi",
        "nu",
        "enc",
    )

    def __init__(self, train: str, t: float, mid: float):
        self.train, self.t_first, self.t_last, self.n = train, t, t, 0
        self.nu = 0  # the train's "unknown" observations of the segment since the pass began
        self.A = self.vg = self.vl = self.vv = self.mm = self.mw = 0.0
        self.lo = self.hi = mid  # extent of the window midpoints [m]
        self.enc: str | None = None  # JSON text of to_list(), None once changed

    def to_list(self) -> list:
        return [
            self.train,
            self.t_first,
            self.t_last,
            self.n,
            self.A,
            self.vg,
            self.vl,
            self.vv,
            self.mm,
            self.mw,
            self.lo,
            self.hi,
            self.nu,
        ]

    @classmethod
    def from_list(cls, v: list) -> _Pass:
        p = cls(str(v[0]), float(v[1]), float(v[10]))
        p.hi = float(v[11])
        p.nu = int(v[12])
        p.t_last, p.n = float(v[2]), int(v[3])
        p.A, p.vg, p.vl, p.vv, p.mm, p.mw = (float(x) for x in v[4:10])
        return p


class _Seg:
    """Internal state of one segment: passes, fused estimate, published copy, alert flag, and
    its snapshot entry's JSON text (``enc``; None once the segment changed)."""

    __slots__ = (
        "passes",
        "n_passes",
        "trains",
        "last_update_s",
        "cls",
        "mu",
        "conf",
        "pub",
        "alerting",
        "enc",
    )

    def __init__(self):
        self.passes: list[_Pass] = []
        self.n_passes = 0
        self.trains: list[str] = []
        self.last_update_s: float | None = None
        self.cls, self.mu, self.conf = "unknown", None, 0.0
        self.pub: tuple = ("unknown", None, 0.0, 0, 0)
        self.alerting = False
        self.enc: str | None = None


#: one chain [m]: 22 yards of 0.9144 m (the international yard, exact); the unit of the
#: Engineer's Line References and the Sectional Appendix's poor-adhesion sites
CHAIN_M = 20.1168

#: The fusion the aggregator and the offline chain run: segments of one chain, each window's
#: evidence on every segment its whole span covers (``core_m`` inf: the window's footprint is
#: its span, so the windows a patch's end misses place that end), and a segment bad only at a
#: bad share above ``bad_share`` 0.75 (good windows covering it outweigh bad ones 3 to 1).
#: Chosen on generated scenarios of the tuning seeds (``railgrip.fleet.bench.TUNING_SEEDS``,
#: offline chain; docs/NOTES.md "Fleet picture"), localisation error p90 / max and latency
#: max: seeds 1-2, the midpoint core on chain segments 95 / 104 m, 72 s; whole-span
#: attribution with a bad share of 0.5 / 0.8 / 0.88: 67 / 83 m, 5.6 s; 62 / 84 m, 5.6 s;
#: 65 / 104 m, 125 s. Seeds 1-4, bad share 0.7 / 0.75 / 0.88: p90 43 / 35 / 46 m (the worst
#: latency, 223 s, is a patch no fast train's windows classed bad, in all three).
#: ``min_bad_confidence`` 0.7: a segment does not turn bad on a single train's few
#: misclassified windows.
OPERATIONAL_FUSION = FusionConfig(
    segment_m=CHAIN_M, core_m=math.inf, min_bad_confidence=0.7, bad_share=0.75
)


def operational_picture(
    routes: dict[str, float], segment_m: float = CHAIN_M, *, fleet: str = "default"
) -> NetworkPicture:
    """An empty picture of ``routes`` ({route id: length [m]}) for ``fleet`` with the
    operational fusion (``OPERATIONAL_FUSION``) on segments of ``segment_m`` [m]: what the
    aggregator and the offline chain keep."""
    return NetworkPicture(
        routes, segment_m, fleet=fleet, config=replace(OPERATIONAL_FUSION, segment_m=segment_m)
    )


class NetworkPicture:
    """The fused adhesion picture of a network (rules in the module docstring).

    Parameters
    ----------
    routes : dict route id -> length [m]
    segment_m : segment length [m] (default: the config's, else 50)
    fleet : the fleet id its records carry (default "default")
    config : a :class:`FusionConfig`, or keyword overrides of its fields (not both)

    Cost: :meth:`observe` is pure Python over the 1-2 segments an observation's core touches
    and the <= ``max_passes`` passes of each, plus one NetworkSegment record per published
    segment (about half the informative observations publish one) and, over an alert's
    region, its passes again; the snapshot (:func:`railgrip.fleet.snapshot.to_json`) costs
    ~15 us per segment touched since its last call. ``test_observe_cost_on_a_fleet_stream``
    holds the figure.
    """

    def __init__(
        self,
        routes: dict[str, float],
        segment_m: float | None = None,
        *,
        fleet: str = "default",
        config: FusionConfig | None = None,
        **overrides,
    ):
        if config is None:
            config = FusionConfig(segment_m=50.0 if segment_m is None else segment_m, **overrides)
        elif overrides or (segment_m is not None and segment_m != config.segment_m):
            raise ParameterError("NetworkPicture: give either config or keyword settings, not both")
        if not routes:
            raise ConfigError("NetworkPicture: no routes; give {route_id: length_m}")
        if not isinstance(fleet, str) or ID_RE.fullmatch(fleet) is None:
            raise ConfigError(f"NetworkPicture: fleet {fleet!r} is not {ID_RULE}")
        self.config = config
        self.fleet = fleet
        self.routes: dict[str, float] = {}
        for rid, length in routes.items():
            if not isinstance(rid, str) or ID_RE.fullmatch(rid) is None:
                raise ConfigError(f"NetworkPicture: route id {rid!r} is not {ID_RULE}")
            if not _finite(length) or length <= 0:
                raise ConfigError(f"NetworkPicture: route {rid!r} has length {length!r} m")
            self.routes[rid] = float(length)
        seg = config.segment_m
        self._nseg = {r: max(1, math.ceil(L / seg - 1e-9)) for r, L in self.routes.items()}
        self._segs: dict[str, list[_Seg | None]] = {r: [None] * n for r, n in self._nseg.items()}
        self._alerts: dict[str, RouteAlerts] = {r: RouteAlerts(r) for r in self.routes}
        #: next seq of each output stream: per (route, segment), per route for alerts
        self._segment_seq: dict[tuple[str, int], int] = {}
        self._alert_seq: dict[str, int] = {}
        self.stats = {
            "observations": 0,
            "informative": 0,
            "unknown": 0,
            "not_estimating": 0,
            "off_route": 0,
        }

    # ------------------------------------------------------------------ geometry

    def n_segments(self, route: str) -> int:
        self._route_length(route)
        return self._nseg[route]

    def _route_length(self, route: str) -> float:
        try:
            return self.routes[route]
        except KeyError:
            raise ObservationError(
                "unknown_route",
                f"route {route!r} is not in the picture (routes: {sorted(self.routes)}); "
                "add it to the aggregator's route list",
            ) from None

    def bounds(self, route: str, k: int) -> tuple[float, float]:
        """The chainage span [m] of segment ``k`` of ``route``."""
        seg = self.config.segment_m
        return k * seg, min((k + 1) * seg, self.routes[route])

    # ------------------------------------------------------------------ observe

    def observe(self, est: AdhesionEstimate, wall_ns: int = 0) -> list[NetworkSegment | Alert]:
        """Fold one adhesion estimate into the picture; the records to publish: the
        NetworkSegment of each segment (of ``est.route``) whose published state changed,
        ascending, then the Alert events, stamped with the wall clock ``wall_ns`` [ns].

        Raises :class:`ObservationError` (reason ``unknown_route``) for a route the picture
        does not have, and (reason ``outside_route``) for a span that does not overlap the
        route, with the picture unchanged; a span overlapping the route is clipped to it.
        """
        route = est.route
        L = self._route_length(route)
        a, b = est.from_m, est.to_m
        if b < 0.0 or a > L:
            raise ObservationError(
                "outside_route",
                f"span {a:.1f}..{b:.1f} m of {est.train!r} does not overlap route "
                f"{route!r} (0..{L:.1f} m); check the train's route and chainage",
            )
        self.stats["observations"] += 1
        cls = est.adhesion_class
        if not est.estimating:  # below the estimator's minimum speed: no evidence at all
            self.stats["not_estimating"] += 1
            return []
        unknown = cls == "unknown"
        self.stats["unknown" if unknown else "informative"] += 1
        cfg = self.config
        seg_m = cfg.segment_m
        # the core: c metres centred on the window's midpoint, clipped to the route
        c = max(1.0, min(cfg.core_length_m, b - a))
        mid = 0.5 * (a + b)
        lo, hi = max(mid - 0.5 * c, 0.0), min(mid + 0.5 * c, L)
        if hi <= lo:
            if not unknown:
                self.stats["off_route"] += 1
            return []
        segs = self._segs[route]
        nseg = self._nseg[route]
        k0 = min(int(lo // seg_m), nseg - 1)
        k1 = min(int(math.ceil(hi / seg_m)) - 1, nseg - 1)
        t = est.t_ns / 1e9
        q = est.confidence
        mu = est.mu_estimate
        train = est.train
        out: list[NetworkSegment | Alert] = []
        touched: list[int] = []
        for k in range(k0, k1 + 1):
            s_lo = k * seg_m
            s_hi = min(s_lo + seg_m, L)
            ov_lo, ov_hi = max(lo, s_lo), min(hi, s_hi)
            if ov_hi <= ov_lo:
                continue
            w = (ov_hi - ov_lo) / c
            s = segs[k]
            if unknown:
                # doubt in the train's pass over the segment, if one has begun (Passes)
                p = None if s is None else self._open_pass(s, train, t)
                if p is None:
                    continue
                s.enc = p.enc = None
                p.nu += 1
                self._fuse(s, s_hi - s_lo)
                if self._publish_due(s):
                    s.pub = (s.cls, s.mu, s.conf, s.n_passes, len(s.trains))
                    out.append(self._segment_record(route, k, s, self._next_segment_seq(route, k)))
                touched.append(k)
                continue
            if s is None:
                s = segs[k] = _Seg()
            s.enc = None  # it changes below (passes, fusion, alert state)
            p = self._pass_for(s, train, t, mid)
            p.enc = None
            p.n += 1
            p.A += w
            wq = w * q
            if cls == "good":
                p.vg += wq
            elif cls == "low":
                p.vl += wq
            else:
                p.vv += wq
            if mu is not None:
                p.mm += wq * mu
                p.mw += wq
            if mid < p.lo:
                p.lo = mid
            if mid > p.hi:
                p.hi = mid
            if t > p.t_last:
                p.t_last = t
            if s.last_update_s is None or t > s.last_update_s:
                s.last_update_s = t
            self._fuse(s, s_hi - s_lo)
            if self._publish_due(s):
                s.pub = (s.cls, s.mu, s.conf, s.n_passes, len(s.trains))
                out.append(self._segment_record(route, k, s, self._next_segment_seq(route, k)))
            touched.append(k)
        if unknown and not touched:
            return out
        events = self._alerts[route].update(
            segs, touched, t, wall_ns, cfg, lambda k: self.bounds(route, k)
        )
        for kind, al, merged_into in events:
            out.append(self._alert_record(route, kind, al, t, wall_ns, merged_into))
        return out

    def _open_pass(self, s: _Seg, train: str, t: float) -> _Pass | None:
        """The pass of ``train`` over segment ``s`` that an observation at ``t`` belongs to,
        None if it would open a new one."""
        gap = self.config.pass_gap_s
        for p in s.passes:
            if p.train == train and t - p.t_last <= gap and p.t_first - t <= gap:
                return p
        return None

    def _pass_for(self, s: _Seg, train: str, t: float, mid: float) -> _Pass:
        p = self._open_pass(s, train, t)
        if p is not None:
            return p
        p = _Pass(train, t, mid)
        s.passes.append(p)
        s.n_passes += 1
        if train not in s.trains:
            s.trains.append(train)
            if len(s.trains) > MAX_SEGMENT_TRAINS:  # the most recent only: bounded state
                del s.trains[0]
        if len(s.passes) > self.config.max_passes:
            s.passes.remove(min(s.passes, key=_T_LAST))
        return p

    def _fuse(self, s: _Seg, seg_len: float) -> None:
        """Recompute the fused class, mu and confidence of a segment from its passes."""
        cfg = self.config
        passes = s.passes
        if len(passes) > 1:
            passes = sorted(passes, key=_T_LAST, reverse=True)
        t0 = passes[0].t_last
        tau = cfg.tau_s
        exp = math.exp
        one_minus_rho = 1.0 - cfg.recency
        carry = 1.0
        W = Sg = Sl = Sv = 0.0
        Dk = Dkq = 0.0
        Mw = Mm = 0.0
        kmax = 0.0
        k_newest = None
        for p in passes:
            # coverage: the distance the window midpoints have swept, per segment length
            kappa = (p.hi - p.lo) / seg_len
            if kappa > 1.0:
                kappa = 1.0
            if kappa > kmax:
                kmax = kappa
            if k_newest is None:
                k_newest = kappa
            tp = p.t_last
            d = carry if tp == t0 else carry * exp(-(t0 - tp) / tau)  # (exp(-0) = 1)
            # the handover to this pass: as far as it covered the segment and was classed
            carry *= 1.0 - one_minus_rho * kappa * (p.n / (p.n + p.nu) if p.n else 0.0)
            A, vg, vl, vv = p.A, p.vg, p.vl, p.vv
            V = vg + vl + vv
            if A <= 0.0:
                continue
            qbar = V / A
            dk = d * kappa
            Dk += dk
            Dkq += dk * qbar
            if V > 0.0:
                om = dk * qbar / V  # omega_p / V_p: multiplies the class masses into shares
                Sg += om * vg
                Sl += om * vl
                Sv += om * vv
                W += dk * qbar
            mw = p.mw
            if mw > 0.0:
                wm = dk * mw / A
                Mm += wm * p.mm / mw
                Mw += wm
        if W <= 0.0 or kmax < cfg.min_coverage:
            s.cls, s.conf, s.mu = "unknown", 0.0, None
            return
        # hysteresis only while the newest pass is still sweeping into the segment (handover)
        h = cfg.class_hysteresis if k_newest < 1.0 else 0.0
        prev = s.cls
        bad = Sl + Sv
        B = bad / W  # share of low and vlow together
        beta = cfg.bad_share
        if prev == "good":
            is_bad = B > beta + h
        elif prev == "unknown":
            is_bad = B > beta
        else:
            is_bad = B >= beta - h
        if is_bad:
            fv = Sv / bad  # share of vlow within low and vlow
            if prev == "vlow":
                s.cls = "vlow" if fv >= 0.5 - h else "low"
            elif prev == "low":
                s.cls = "vlow" if fv > 0.5 + h else "low"
            else:
                s.cls = "vlow" if fv > 0.5 else "low"
            share = B
        else:
            s.cls, share = "good", 1.0 - B
        conf = min(1.0, max(0.0, share * (Dkq / Dk) * min(1.0, Dk)))
        if s.cls in LOW_CLASSES and prev not in LOW_CLASSES and (conf < cfg.min_bad_confidence):
            # not enough evidence to turn bad yet: keep the previous class
            s.cls = prev
            if prev == "unknown":
                s.conf, s.mu = 0.0, None
                return
            conf = min(1.0, max(0.0, (1.0 - B) * (Dkq / Dk) * min(1.0, Dk)))
        s.conf = conf
        s.mu = Mm / Mw if Mw > 0.0 else None

    def _publish_due(self, s: _Seg) -> bool:
        cls, mu, conf, n_passes, n_trains = s.pub
        cfg = self.config
        if s.cls != cls or s.n_passes != n_passes or len(s.trains) != n_trains:
            return True
        if abs(s.conf - conf) >= cfg.publish_confidence_step:
            return True
        if (s.mu is None) != (mu is None):
            return True
        return s.mu is not None and abs(s.mu - mu) >= cfg.publish_mu_step

    # ------------------------------------------------------------------ records

    def _next_segment_seq(self, route: str, k: int) -> int:
        seq = self._segment_seq.get((route, k), 0)
        self._segment_seq[(route, k)] = seq + 1
        return seq

    def _segment_record(self, route: str, k: int, s: _Seg, seq: int) -> NetworkSegment:
        a, b = self.bounds(route, k)
        return NetworkSegment(
            fleet=self.fleet,
            route=route,
            segment=k,
            from_m=a,
            to_m=b,
            adhesion_class=s.cls,
            mu_estimate=s.mu,
            confidence=s.conf,
            n_passes=s.n_passes,
            trains=s.trains,
            last_update_s=s.last_update_s,
            seq=seq,
        )

    def _alert_record(self, route, kind, al, t, wall_ns, merged_into="", seq=None) -> Alert:
        if seq is None:
            seq = self._alert_seq.get(route, 0)
            self._alert_seq[route] = seq + 1
        return Alert(
            fleet=self.fleet,
            route=route,
            seq=seq,
            alert_id=al.alert_id,
            kind=kind,
            severity=al.severity,
            from_m=al.from_m,
            to_m=al.to_m,
            segments=list(al.segments),
            confidence=al.conf,
            t_s=t,
            wall_ns=wall_ns,
            raised_s=al.raised_s,
            raised_wall_ns=al.raised_wall_ns,
            trains=list(al.trains),
            n_passes=al.n_passes,
            last_pass_s=al.last_pass_s,
            merged_into=merged_into,
        )

    # ------------------------------------------------------------------ queries

    def segment(self, route: str, k: int) -> NetworkSegment | None:
        """The current state of segment ``k`` of ``route`` (``seq`` the last one published on
        its key, 0 if none since this picture object began); None if never observed."""
        n = self.n_segments(route)
        if not isinstance(k, int) or not 0 <= k < n:
            raise ObservationError(
                "outside_route", f"segment {k!r} not in route {route!r} (0..{n - 1})"
            )
        s = self._segs[route][k]
        if s is None:
            return None
        seq = max(self._segment_seq.get((route, k), 0) - 1, 0)
        return self._segment_record(route, k, s, seq)

    def segments(
        self, route: str | None = None, from_m: float | None = None, to_m: float | None = None
    ) -> list[NetworkSegment]:
        """The observed segments of one route (or all, in route order) overlapping
        ``[from_m, to_m]`` [m] (either or both may be None), in chainage order."""
        out = []
        seg = self.config.segment_m
        for r in [route] if route is not None else list(self.routes):
            n = self.n_segments(r)
            k0 = 0 if from_m is None else max(0, int(from_m // seg))
            k1 = n - 1 if to_m is None else min(n - 1, int(math.ceil(to_m / seg)) - 1)
            if to_m is not None and from_m is not None and to_m == from_m:
                k1 = min(n - 1, int(from_m // seg))
            lst = self._segs[r]
            for k in range(k0, k1 + 1):
                if lst[k] is not None:
                    out.append(self.segment(r, k))
        return out

    def active_alerts(self, route: str | None = None) -> list[Alert]:
        """The alerts active now, each as its last event (kind raised or updated, that
        event's times; ``seq`` the last one published on its route), in route order and the
        order they were raised."""
        out = []
        for r in [route] if route is not None else list(self.routes):
            self._route_length(r)
            seq = max(self._alert_seq.get(r, 0) - 1, 0)
            for al in self._alerts[r].active.values():
                out.append(
                    self._alert_record(r, al.last_kind, al, al.last_t_s, al.last_wall_ns, seq=seq)
                )
        return out
