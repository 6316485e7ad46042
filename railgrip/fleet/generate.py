"""Random but valid fleet scenarios: what ``railgrip fleet generate`` writes.

A scenario is drawn from a seed and a :class:`GenerateConfig` and returned as TOML text in
the format of :mod:`railgrip.fleet.scenario` (which loads it; :func:`generate` checks that
it does before returning it). Same seed and config, same text, byte for byte.

What is drawn (every length in metres, every time in seconds of scenario time)
-----------------------------------------------------------------------------
- *Routes* ``r1 .. rN``: length uniform in ``route_m``, rounded to 100 m; the route is cut
  into 1-3 sections of nearly equal length, each with an irregularity scale drawn from
  ``scales`` (so most routes mix scales); an irregularity seed of their own.
- *Patches*: ``patches`` in all, ``close_pairs`` of them as pairs whose facing ends are
  ``pair_gap_m`` apart (one site of two patches; the pair shares its time span), the others
  single. Lengths log-uniform in ``patch_m`` (ASSUMPTION: short patches are the hard case, so
  they are drawn as often per octave as long ones; a median of 141 m for 50-400 m), rounded
  to 5 m; level "low" or "vlow" with equal odds. A site lies at least ``EDGE_M`` from a route
  end (trains have run that far before they reach it) and at least ``SITE_GAP_M`` from any
  other site (distinct sites read as distinct regions). A site appears during the run with
  probability ``appear_fraction`` (``t_from_s`` in 15-45 % of the duration) and clears with
  probability ``clear_fraction`` (``t_to_s`` in 45-85 %, active for at least 30 % of it).
- *Trains* ``t01 ..``: route (the first ``routes`` trains one on each, then uniform),
  direction +1 or -1, speed uniform in ``speed_mps`` rounded to 0.1 m/s, departure uniform
  in the first ``DEPART_FRACTION`` of the run rounded to 1 s, starting from the end of the
  route it departs from or, with probability ``MID_START_FRACTION``, mid-route at least
  ``START_CLEAR_M`` from every patch; odometry offset uniform in +-``odometry_offset_m``
  (0.1 m) and scale error uniform in +-``odometry_scale_error`` (1e-4). A drafted train is
  kept only if it runs at least ``MIN_RUN_S`` and never comes within ``HEADWAY_M`` of a train
  already placed on its route (checked every 0.5 s, the parser's own grid, with 50 m more
  than the parser's ``MIN_HEADWAY_M``); otherwise it is drafted again, up to
  ``ATTEMPTS`` times per train.

The service profile
-------------------
``GenerateConfig(service=ServiceConfig())`` (``PROFILES["service"]``, ``--profile service``)
draws trains in normal service, in the scenario format's own keys (as
``scenarios/service.toml`` writes them); without ``service`` (the lab profile, the default)
nothing below is drawn and a seed's text is the lab text. The named profile has four routes
for its 20 trains where the lab profile has three (trains that run one way and stand at
stations need more room to keep their headway). On top of the lab routes:

- *Curves* (``curves``): from the route's start, straights of ``straight_m`` alternate with
  curves whose constant radius (``radius_m``, rounded to 50 m) runs ``curve_m`` between two
  clothoid transitions of ``transition_m`` (10 m), with a cant of ``cant_mm`` (5 mm) on the
  outer rail, left or right with equal odds; the last curve ends 100 m short of the route end.
- *Line speeds* (``line_speed``): 1-3 sections cut like the scale sections, each a speed
  uniform in ``line_speed_mps`` (1 m/s); over every curve the line speed is at most the speed
  at which its cant deficiency is ``max_cant_deficiency_mm`` (the lateral acceleration
  V^2/R - g h / (2 l) at most g D / (2 l), h the cant, l the half gauge of the contact
  points, rounded down to 1 m/s), so the lines are as fast as their curves allow.
- *Stations*: the two termini (``END_MARGIN_M`` from the route ends) and intermediate
  stations ``station_spacing_m`` apart (10 m); a station exists only as trains' stops.
- *Direction*: every train of a route runs the same way, +1 or -1 with equal odds (a line
  of a double track, as in ``scenarios/service.toml``; trains that stop at stations would
  otherwise rarely find a path clear of the opposite direction's).
- *Patch sites*: each site is placed, with equal odds (ASSUMPTION: each condition measured
  as often), with its centre in a curve of its route (transitions included), within
  ``STATION_ZONE_M`` of a station (where trains brake and accelerate), or on straight
  track outside both (where trains may still change speed for a curve's lower line
  speed or a train's own limit); the lab's distances from the route ends and between
  sites hold.
- *Trains*: timetabled (no ``speed_mps``): they stand at a terminus until ``depart_s``
  (or, with probability ``MID_START_FRACTION``, at an intermediate station at least
  ``START_CLEAR_M`` from every patch), accelerate at ``accel_mps2`` and brake at
  ``brake_mps2`` (each uniform in ``rate_mps2``, 0.01 m/s^2), stop at each station ahead
  with probability ``stop_fraction`` for a dwell uniform in ``dwell_s`` (1 s) and end at
  the far terminus; with probability ``MAX_SPEED_FRACTION`` a train has a limit of its own
  (``max_speed_mps``) uniform in ``line_speed_mps``. Odometry errors and departures as in
  the lab profile.

Random streams
--------------
Every aspect draws from its own generator ``numpy.random.default_rng([seed, STREAMS[aspect]])``
(routes, patches, trains; the service profile's curves, line speeds and stations from
"layout"), so the draws of one aspect do not depend on how many numbers another one used:
a seed's routes (lengths, scales, irregularity seeds) are the same in both profiles, as far
as both have routes.

Extending the generator (speed profiles, curves)
-----------------------------------------------
A scenario is drafted as plain tables, one ``dict`` of TOML keys per ``[[route]]``,
``[[patch]]`` and ``[[train]]`` (:func:`_draft_route`, :func:`_draft_site`,
:func:`_draft_train`), and :func:`to_toml` writes whatever keys a table holds. An option the
scenario format gains is added in three places:

1. a field of :class:`GenerateConfig` (validated in ``__post_init__``, off by default so the
   scenarios of existing seeds do not change) and its command-line option in
   :mod:`railgrip.commands.fleet` (``add_generate_options``);
2. the keys it writes, in the draft function of its table: a per-route property (curves) in
   :func:`_draft_route`, a per-train one (a speed profile with stations, dwell, line speeds)
   in :func:`_draft_train`, drawn from a new entry of :data:`STREAMS`;
3. nothing else: trains are placed by what the parser makes of their drafted table
   (:func:`_parse_train` loads it with the scenario's route and reads back its
   :class:`~railgrip.fleet.scenario.Train`, end point and ``chainage_at``), so the headway
   and run-length checks follow whatever motion the format gives a train.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields

import numpy as np

from railgrip.errors import ConfigError
from railgrip.fleet.scenario import (
    END_MARGIN_M,
    MIN_HEADWAY_M,
    RATE_RANGE_MPS2,
    SPEED_RANGE_MPS,
    Scenario,
    Train,
    loads,
)
from railgrip.physics.params import DEFAULT_SETUP, G_ACC
from railgrip.physics.track import curve_profile

__all__ = [
    "CONDITIONS",
    "PROFILES",
    "GenerateConfig",
    "ServiceConfig",
    "generate",
    "generate_scenario",
    "to_toml",
    "conditions_at",
    "train_km_by",
]

#: random stream of each aspect (module docstring, "Random streams"); never renumber one
STREAMS = {"routes": 1, "patches": 2, "trains": 3, "layout": 4}

EDGE_M = 500.0  # [m] least distance of a patch site from a route end
SITE_GAP_M = 600.0  # [m] least distance between two patch sites (not the pair's own gap)
START_CLEAR_M = 500.0  # [m] least distance of a mid-route start from any patch
HEADWAY_M = MIN_HEADWAY_M + 50.0  # [m] least distance between two trains of one route
MIN_RUN_S = 30.0  # [s] least running time of a train
DEPART_FRACTION = 0.5  # departures within this fraction of the duration
MID_START_FRACTION = 0.3  # probability that a train starts mid-route
ATTEMPTS = 400  # drafts of one train (or placements of one site) before giving up
SCALES = ("half", "full", "double")  # Table 3's named irregularity scales
# the service profile (module docstring, "The service profile")
STATION_ZONE_M = 800.0  # [m] ASSUMPTION: braking from 35 m/s at 0.8 m/s^2 takes 766 m
MAX_SPEED_FRACTION = 0.3  # probability that a service train has a speed limit of its own
CURVE_END_CLEAR_M = 100.0  # [m] least straight track after the last curve of a route
HALF_GAUGE_M = DEFAULT_SETUP.vehicle.l  # [m] l, half the distance of the contact points
SITE_KINDS = ("curve", "station", "straight")  # where a service patch site is placed


def _range(
    v, name: str, lo: float, hi: float = math.inf, where: str = "GenerateConfig"
) -> tuple[float, float]:
    if not (
        isinstance(v, tuple)
        and len(v) == 2
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
        and lo <= v[0] <= v[1] <= hi
    ):
        raise ConfigError(f"{where}.{name} must be (min, max) within {lo}..{hi}, got {v!r}")
    return float(v[0]), float(v[1])


def _fraction(v, name: str) -> float:
    if not (isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v <= 1):
        raise ConfigError(f"{name} must be within 0..1, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class ServiceConfig:
    """What the service profile draws on top of the lab routes (module docstring, "The
    service profile"). Lengths [m], speeds [m/s], rates [m/s^2], cant [mm], times [s]."""

    line_speed_mps: tuple[float, float] = (20.0, 45.0)
    radius_m: tuple[float, float] = (1000.0, 3000.0)
    cant_mm: tuple[float, float] = (0.0, 150.0)
    transition_m: tuple[float, float] = (50.0, 200.0)  # each clothoid's length
    curve_m: tuple[float, float] = (300.0, 1200.0)  # constant radius between the transitions
    straight_m: tuple[float, float] = (300.0, 2500.0)  # between curves
    #: [mm] ASSUMPTION: the upper end of the cant deficiency of British main lines (110 mm for
    #: most trains, more for some); service.toml's fastest curve runs at 107 mm
    max_cant_deficiency_mm: float = 150.0
    station_spacing_m: tuple[float, float] = (2000.0, 5000.0)
    dwell_s: tuple[float, float] = (15.0, 60.0)
    rate_mps2: tuple[float, float] = (0.3, 0.8)  # acceleration and braking (issue 13: 0.3-1.0)
    stop_fraction: float = 0.8  # probability that a train stops at an intermediate station

    def __post_init__(self):
        w = "ServiceConfig"
        _range(self.line_speed_mps, "line_speed_mps", *SPEED_RANGE_MPS, where=w)
        _range(self.radius_m, "radius_m", 100.0, 100_000.0, where=w)  # the parser's >= 100 m
        _range(self.cant_mm, "cant_mm", 0.0, 150.0, where=w)  # the parser's 0..150 mm
        _range(self.transition_m, "transition_m", 0.0, 1000.0, where=w)
        _range(self.curve_m, "curve_m", 10.0, 20_000.0, where=w)
        _range(self.straight_m, "straight_m", 10.0, 100_000.0, where=w)
        _range(self.station_spacing_m, "station_spacing_m", 500.0, 200_000.0, where=w)
        _range(self.dwell_s, "dwell_s", 0.0, 3600.0, where=w)  # the parser's 0..3600 s
        _range(self.rate_mps2, "rate_mps2", *RATE_RANGE_MPS2, where=w)
        v = self.max_cant_deficiency_mm
        if not (isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v <= 300):
            raise ConfigError(f"{w}.max_cant_deficiency_mm must be within 0..300 mm, got {v!r}")
        _fraction(self.stop_fraction, f"{w}.stop_fraction")

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class GenerateConfig:
    """What :func:`generate` draws (module docstring). Lengths [m], times [s], speeds [m/s]."""

    trains: int = 20
    routes: int = 3
    duration_s: float = 420.0
    patches: int = 8  # low-adhesion patches in all, both members of each close pair included
    close_pairs: int = 1  # pairs of patches pair_gap_m apart
    pair_gap_m: float = 150.0
    patch_m: tuple[float, float] = (50.0, 400.0)
    route_m: tuple[float, float] = (8000.0, 16000.0)
    speed_mps: tuple[float, float] = (15.0, 40.0)  # the calibrated envelope (ASSUMPTION)
    scales: tuple[str, ...] = SCALES
    appear_fraction: float = 0.25
    clear_fraction: float = 0.25
    odometry_offset_m: float = 50.0  # tens of metres, as GNSS-free odometry drifts (ASSUMPTION)
    odometry_scale_error: float = 0.004  # wheel wear and slip, up to 0.4 % (ASSUMPTION)
    #: the service profile's draws (module docstring); None: the lab profile, constant-speed
    #: trains on straight track (``speed_mps`` is theirs; service trains follow line speeds)
    service: ServiceConfig | None = None

    def __post_init__(self):
        for name, lo in (("trains", 1), ("routes", 1), ("patches", 0), ("close_pairs", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(f"GenerateConfig.{name} must be an integer >= {lo}, got {v!r}")
        if 2 * self.close_pairs > self.patches:
            raise ConfigError(
                f"{self.close_pairs} close pairs need {2 * self.close_pairs} patches, but "
                f"patches = {self.patches}; raise --patches or lower --close-pairs"
            )
        if not (isinstance(self.duration_s, int | float) and 2 * MIN_RUN_S <= self.duration_s):
            raise ConfigError(
                f"GenerateConfig.duration_s must be >= {2 * MIN_RUN_S:g} s, got {self.duration_s!r}"
            )
        if not (isinstance(self.pair_gap_m, int | float) and 0 < self.pair_gap_m <= SITE_GAP_M):
            raise ConfigError(
                f"GenerateConfig.pair_gap_m must be in (0, {SITE_GAP_M:g}] m, got "
                f"{self.pair_gap_m!r}"
            )
        _range(self.patch_m, "patch_m", 5.0, 2000.0)
        _range(self.route_m, "route_m", 2 * EDGE_M + 500.0, 200_000.0)
        _range(self.speed_mps, "speed_mps", 5.0, 60.0)
        if not self.scales or any(s not in SCALES for s in self.scales):
            raise ConfigError(f"GenerateConfig.scales must be some of {SCALES}, got {self.scales}")
        for name in ("appear_fraction", "clear_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 <= v <= 1):
                raise ConfigError(f"GenerateConfig.{name} must be within 0..1, got {v!r}")
        if not 0 <= self.odometry_offset_m <= 200:
            raise ConfigError("GenerateConfig.odometry_offset_m must be within 0..200 m")
        if not 0 <= self.odometry_scale_error < 0.05:
            raise ConfigError("GenerateConfig.odometry_scale_error must be within 0..0.05")
        if self.service is not None and not isinstance(self.service, ServiceConfig):
            raise ConfigError(
                f"GenerateConfig.service must be a ServiceConfig or None, got {self.service!r}"
            )

    @property
    def profile(self) -> str:
        """ "service" with a service config, else "lab"."""
        return "lab" if self.service is None else "service"

    def to_dict(self) -> dict:
        """The fields as plain values (the lab profile's without ``service``)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "service"}
        if self.service is not None:
            out["service"] = self.service.to_dict()
        return out


#: the named profiles (``--profile``): straight constant-speed trains, and normal service
PROFILES = {
    "lab": GenerateConfig(),
    "service": GenerateConfig(routes=4, service=ServiceConfig()),
}


# --------------------------------------------------------------------------------------
# TOML text
# --------------------------------------------------------------------------------------


def _value(v) -> str:
    if isinstance(v, bool):
        raise ConfigError(f"no boolean keys in a scenario, got {v!r}")
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string for the plain ids and names drafted here
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        v = float(v)
        if not math.isfinite(v):
            raise ConfigError(f"no infinite or NaN values in a scenario, got {v!r}")
        return repr(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table (curves, stops) with bare keys
        return "{" + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + "}"
    raise ConfigError(f"cannot write {v!r} into a scenario")


def to_toml(top: dict, tables: dict[str, list[dict]], header: str = "") -> str:
    """TOML text of a scenario: ``top`` keys, then every ``[[name]]`` table of ``tables`` in
    order, each ``key = value`` as the table holds it."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()]
    lines += [f"{k} = {_value(v)}" for k, v in top.items()]
    for name, rows in tables.items():
        for row in rows:
            lines += ["", f"[[{name}]]"]
            lines += [f"{k} = {_value(v)}" for k, v in row.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# Drafting
# --------------------------------------------------------------------------------------


def _stream(seed: int, aspect: str) -> np.random.Generator:
    return np.random.default_rng([seed, STREAMS[aspect]])


def _draft_route(rng: np.random.Generator, cfg: GenerateConfig, i: int) -> dict:
    """One ``[[route]]`` table: id, length, irregularity seed and scale sections."""
    lo, hi = cfg.route_m
    length = float(round(rng.uniform(lo, hi) / 100.0) * 100.0)
    n = int(rng.integers(1, 4))
    cuts = [0.0] + [float(round(length * k / n / 100.0) * 100.0) for k in range(1, n)] + [length]
    scales = [str(rng.choice(cfg.scales)) for _ in range(n)]
    for k in range(n - 1, 0, -1):  # neighbours of one scale are one section
        if scales[k] == scales[k - 1]:
            del scales[k], cuts[k]
    n = len(scales)
    row = {"id": f"r{i + 1}", "length_m": length, "seed": int(rng.integers(0, 2**31))}
    if n == 1:
        row["scale"] = scales[0]
    else:
        row["sections"] = [[cuts[k], cuts[k + 1], scales[k]] for k in range(n)]
    return row


def _round(x: float, step: float, lo: float, hi: float) -> float:
    """``x`` rounded to ``step`` and kept within ``lo``..``hi``."""
    return float(min(hi, max(lo, round(x / step) * step)))


def curve_speed_mps(radius_m: float, cant_mm: float, deficiency_mm: float) -> float:
    """The speed [m/s] at which a curve of ``radius_m`` [m] and ``cant_mm`` [mm] runs at a
    cant deficiency of ``deficiency_mm`` [mm]: V^2 / R = g (h + D) / (2 l)."""
    return math.sqrt(radius_m * G_ACC * (cant_mm + deficiency_mm) / 1000.0 / (2 * HALF_GAUGE_M))


def _draft_layout(rng: np.random.Generator, svc: ServiceConfig, route: dict) -> dict:
    """The service profile's curves and line speeds of a drafted ``[[route]]`` table (added
    to it), its stations and the direction its trains run: {"stations": [chainage, ...]
    termini included, "curves": [(from_m, to_m), ...], "direction": +1 or -1}."""
    length = route["length_m"]
    curves = []
    x = _round(rng.uniform(*svc.straight_m), 10.0, 0.0, length)
    while True:
        lt = _round(rng.uniform(*svc.transition_m), 10.0, *svc.transition_m)
        body = _round(rng.uniform(*svc.curve_m), 10.0, *svc.curve_m)
        radius = _round(rng.uniform(*svc.radius_m), 50.0, *svc.radius_m)
        cant = _round(rng.uniform(*svc.cant_mm), 5.0, *svc.cant_mm)
        side = "left" if rng.random() < 0.5 else "right"
        end = x + body + 2 * lt
        if end > length - CURVE_END_CLEAR_M:
            break
        curves.append(
            {
                "from_m": x,
                "to_m": end,
                "radius_m": radius,
                "cant_mm": cant,
                "transition_m": lt,
                "side": side,
            }
        )
        x = _round(end + rng.uniform(*svc.straight_m), 10.0, end, math.inf)
    n = int(rng.integers(1, 4))
    cuts = [0.0] + [float(round(length * k / n / 100.0) * 100.0) for k in range(1, n)] + [length]
    lo, hi = svc.line_speed_mps
    pieces = [(cuts[k], cuts[k + 1], _round(rng.uniform(lo, hi), 1.0, lo, hi)) for k in range(n)]
    for c in curves:  # each curve at most at its speed of max_cant_deficiency_mm
        v = curve_speed_mps(c["radius_m"], c["cant_mm"], svc.max_cant_deficiency_mm)
        v = max(SPEED_RANGE_MPS[0], float(math.floor(v)))
        a, b = c["from_m"], c["to_m"]
        out = []
        for p, q, w in pieces:
            for u0, u1, slow in ((p, min(q, a), False), (max(p, a), min(q, b), True)):
                if u1 > u0:
                    out.append((u0, u1, min(w, v) if slow else w))
            if q > b:
                out.append((max(p, b), q, w))
        pieces = out
    merged = [list(pieces[0])]
    for a, b, v in pieces[1:]:
        if v == merged[-1][2]:
            merged[-1][1] = b
        else:
            merged.append([a, b, v])
    route["line_speed"] = merged
    if curves:
        route["curves"] = curves
    stations = [END_MARGIN_M]
    s_lo, s_hi = svc.station_spacing_m
    while True:
        x = _round(stations[-1] + rng.uniform(s_lo, s_hi), 10.0, 0.0, math.inf)
        if x > length - END_MARGIN_M - 0.5 * s_lo:
            break
        stations.append(x)
    stations.append(length - END_MARGIN_M)
    direction = 1 if rng.random() < 0.5 else -1
    return {
        "stations": stations,
        "curves": [(c["from_m"], c["to_m"]) for c in curves],
        "direction": direction,
    }


def _patch_length(rng: np.random.Generator, cfg: GenerateConfig) -> float:
    lo, hi = cfg.patch_m
    x = math.exp(rng.uniform(math.log(lo), math.log(hi)))
    return float(min(hi, max(lo, round(x / 5.0) * 5.0)))


def _draft_site(rng: np.random.Generator, cfg: GenerateConfig, pair: bool):
    """The patch tables of one site (one patch, or two ``pair_gap_m`` apart) without a place:
    (extent [m], tables with ``from_m``/``to_m`` relative to the site's start)."""
    lengths = [_patch_length(rng, cfg) for _ in range(2 if pair else 1)]
    d = cfg.duration_s
    span = {}
    t_from = 0.0
    if rng.random() < cfg.appear_fraction:
        t_from = float(round(rng.uniform(0.15, 0.45) * d))
        span["t_from_s"] = t_from
    if rng.random() < cfg.clear_fraction:
        lo = max(t_from + 0.3 * d, 0.45 * d)
        span["t_to_s"] = float(round(rng.uniform(lo, max(lo, 0.85 * d))))
    rows, x = [], 0.0
    for k, n in enumerate(lengths):
        if k:
            x += cfg.pair_gap_m
        level = "low" if rng.random() < 0.5 else "vlow"
        rows.append({"route": "", "from_m": x, "to_m": x + n, "level": level, **span})
        x += n
    return x, rows


def _site_centres(layout: dict, kind: str) -> list[tuple[float, float]]:
    """Where a service site of ``kind`` has its centre: the curves' spans, the stations'
    zones, or the straight track outside both ([] where there is none: anywhere)."""
    zones = [(x - STATION_ZONE_M, x + STATION_ZONE_M) for x in layout["stations"]]
    if kind == "curve":
        return layout["curves"]
    if kind == "station":
        return zones
    out, x = [], -math.inf
    for a, b in sorted(layout["curves"] + zones):
        if a > x:
            out.append((x, a))
        x = max(x, b)
    return [(a, b) for a, b in out + [(x, math.inf)] if b - a > 1.0]


def _draft_patches(
    rng: np.random.Generator,
    cfg: GenerateConfig,
    routes: list[dict],
    layouts: dict[str, dict] | None = None,
):
    """Every ``[[patch]]`` table, sites placed at random (module docstring); with the
    service profile's ``layouts`` each in a curve, at a station or anywhere."""
    n_single = cfg.patches - 2 * cfg.close_pairs
    kinds = [True] * cfg.close_pairs + [False] * n_single
    placed: dict[str, list[tuple[float, float]]] = {r["id"]: [] for r in routes}
    out = []
    for s, pair in enumerate(kinds):
        extent, rows = _draft_site(rng, cfg, pair)
        kind = SITE_KINDS[int(rng.integers(len(SITE_KINDS)))] if layouts else None
        for _ in range(ATTEMPTS):
            route = routes[int(rng.integers(len(routes)))] if s >= len(routes) else routes[s]
            lo, hi = EDGE_M, route["length_m"] - EDGE_M - extent
            if hi <= lo:
                continue
            centres = _site_centres(layouts[route["id"]], kind) if layouts else []
            if centres:
                c0, c1 = centres[int(rng.integers(len(centres)))]
                lo, hi = max(lo, c0 - 0.5 * extent), min(hi, c1 - 0.5 * extent)
                if hi < lo:
                    continue
            a = float(round(rng.uniform(lo, hi)))
            b = a + extent
            if all(a - SITE_GAP_M >= q or p - SITE_GAP_M >= b for p, q in placed[route["id"]]):
                break
        else:
            raise ConfigError(
                f"cannot place {cfg.patches} patches {SITE_GAP_M:g} m apart on {len(routes)} "
                f"route(s) of {cfg.route_m[0]:g}-{cfg.route_m[1]:g} m; use fewer --patches or "
                "more --routes"
            )
        placed[route["id"]].append((a, b))
        for row in rows:
            row.update(route=route["id"], from_m=row["from_m"] + a, to_m=row["to_m"] + a)
            out.append(row)
    return sorted(out, key=lambda p: ([r["id"] for r in routes].index(p["route"]), p["from_m"]))


def _draft_train(
    rng: np.random.Generator, cfg: GenerateConfig, i: int, route: dict, patches: list[dict]
) -> dict:
    """One ``[[train]]`` table on ``route`` (not yet checked against the others)."""
    direction = 1 if rng.random() < 0.5 else -1
    speed = round(float(rng.uniform(*cfg.speed_mps)), 1)
    depart = float(round(rng.uniform(0.0, DEPART_FRACTION * cfg.duration_s)))
    row = {"id": f"t{i + 1:02d}", "route": route["id"], "direction": direction}
    row.update(depart_s=depart, speed_mps=speed)
    if rng.random() < MID_START_FRACTION:
        lo, hi = END_MARGIN_M, route["length_m"] - END_MARGIN_M
        for _ in range(20):
            x = float(round(rng.uniform(lo, hi)))
            if all(
                x <= p["from_m"] - START_CLEAR_M or x >= p["to_m"] + START_CLEAR_M
                for p in patches
                if p["route"] == route["id"]
            ):
                row["start_m"] = x
                break
    off, sc = cfg.odometry_offset_m, cfg.odometry_scale_error
    row["odometry_offset_m"] = round(float(rng.uniform(-off, off)), 1)
    row["odometry_scale_error"] = round(float(rng.uniform(-sc, sc)), 4)
    return row


def _draft_service_train(
    rng: np.random.Generator,
    cfg: GenerateConfig,
    i: int,
    route: dict,
    patches: list[dict],
    layout: dict,
) -> dict:
    """One timetabled ``[[train]]`` table of the service profile on ``route`` (module
    docstring; not yet checked against the others)."""
    svc = cfg.service
    direction = layout["direction"]
    depart = float(round(rng.uniform(0.0, DEPART_FRACTION * cfg.duration_s)))
    row = {"id": f"t{i + 1:02d}", "route": route["id"], "direction": direction}
    row["depart_s"] = depart
    stations = layout["stations"]
    start = stations[0] if direction == 1 else stations[-1]
    if rng.random() < MID_START_FRACTION and len(stations) > 2:
        x = stations[1 + int(rng.integers(len(stations) - 2))]
        if all(
            x <= p["from_m"] - START_CLEAR_M or x >= p["to_m"] + START_CLEAR_M
            for p in patches
            if p["route"] == route["id"]
        ):
            start = row["start_m"] = x
    off, sc = cfg.odometry_offset_m, cfg.odometry_scale_error
    row["odometry_offset_m"] = round(float(rng.uniform(-off, off)), 1)
    row["odometry_scale_error"] = round(float(rng.uniform(-sc, sc)), 4)
    row["accel_mps2"] = _round(rng.uniform(*svc.rate_mps2), 0.01, *svc.rate_mps2)
    row["brake_mps2"] = _round(rng.uniform(*svc.rate_mps2), 0.01, *svc.rate_mps2)
    if rng.random() < MAX_SPEED_FRACTION:
        lo, hi = svc.line_speed_mps
        row["max_speed_mps"] = _round(rng.uniform(lo, hi), 1.0, lo, hi)
    ahead = [x for x in stations[1:-1] if (x - start) * direction >= 10.0]
    stops = []
    for x in ahead if direction == 1 else ahead[::-1]:
        if rng.random() < svc.stop_fraction:
            stops.append(
                {"at_m": x, "dwell_s": _round(rng.uniform(*svc.dwell_s), 1.0, *svc.dwell_s)}
            )
    stops.append({"at_m": stations[-1] if direction == 1 else stations[0]})
    row["stops"] = stops
    return row


def _parse_train(top: dict, route: dict, row: dict) -> Train | None:
    """The parser's Train of a drafted table on its route (None if it rejects it)."""
    try:
        sc = loads(to_toml(top, {"route": [route], "train": [row]}))
    except ConfigError:
        return None
    return sc.trains[0]


def _draft_trains(
    rng: np.random.Generator,
    cfg: GenerateConfig,
    top: dict,
    routes: list[dict],
    patches,
    layouts: dict[str, dict] | None = None,
):
    """Every ``[[train]]`` table, each placed clear of the others (module docstring); the
    service profile's timetabled trains with its ``layouts``."""
    grid = np.arange(0.0, cfg.duration_s + 0.5, 0.5)  # the parser's headway grid
    paths: dict[str, list[np.ndarray]] = {r["id"]: [] for r in routes}
    out = []
    for i in range(cfg.trains):
        for _ in range(ATTEMPTS):
            route = routes[i] if i < len(routes) else routes[int(rng.integers(len(routes)))]
            if layouts:
                row = _draft_service_train(rng, cfg, i, route, patches, layouts[route["id"]])
            else:
                row = _draft_train(rng, cfg, i, route, patches)
            tr = _parse_train(top, route, row)
            if tr is None or tr.duration_s < MIN_RUN_S:
                continue
            x = tr.chainage_at(grid)
            with np.errstate(invalid="ignore"):
                if all(not np.any(np.abs(x - y) < HEADWAY_M) for y in paths[route["id"]]):
                    break
        else:
            raise ConfigError(
                f"cannot place train {i + 1} of {cfg.trains} {HEADWAY_M:g} m clear of the "
                f"others in {ATTEMPTS} drafts; use fewer --trains, more --routes or longer ones"
            )
        paths[route["id"]].append(x)
        out.append(row)
    return out


def generate(seed: int, cfg: GenerateConfig | None = None, command: str | None = None) -> str:
    """The TOML text of the scenario of ``seed`` (module docstring), checked to load.

    ``command``: the command line to name in the file's header (default: the
    ``railgrip fleet generate`` line that makes it with default options, or the config).
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    seed = int(seed)
    cfg = cfg or GenerateConfig()
    name = f"gen-{seed}" if cfg.service is None else f"gen-{seed}-service"
    top = {"name": name, "fleet": f"gen-{seed}", "duration_s": float(cfg.duration_s)}
    top["seed"] = seed
    rr = _stream(seed, "routes")
    routes = [_draft_route(rr, cfg, i) for i in range(cfg.routes)]
    layouts = None
    if cfg.service is not None:
        rl = _stream(seed, "layout")
        layouts = {r["id"]: _draft_layout(rl, cfg.service, r) for r in routes}
    rp = _stream(seed, "patches")
    patches = _draft_patches(rp, cfg, routes, layouts) if cfg.patches else []
    trains = _draft_trains(_stream(seed, "trains"), cfg, top, routes, patches, layouts)
    if command is None:
        command = f"railgrip fleet generate --seed {seed}"
        if cfg.service is not None:
            command += " --profile service"
        if cfg != PROFILES[cfg.profile]:
            command += f" (options {cfg.to_dict()})"
    header = f"generated by: {command}\nrailgrip.fleet.generate; do not edit, generate again"
    text = to_toml(top, {"route": routes, "patch": patches, "train": trains}, header)
    try:
        loads(text)
    except ConfigError as exc:
        raise ConfigError(f"generated scenario of seed {seed} does not load: {exc}") from None
    return text


def generate_scenario(seed: int, cfg: GenerateConfig | None = None) -> Scenario:
    """:func:`generate`, loaded."""
    return loads(generate(seed, cfg))


#: the conditions of normal service a train-km, a patch or a false alarm is counted under:
#: straight track at constant speed, in a curve (transitions included), and braking or
#: accelerating (stations, line speed changes); a curve while braking counts in both
CONDITIONS = ("straight", "curve", "speed_change")
ACCEL_EPS_MPS2 = 0.01  # [m/s^2] |acceleration| above which a train brakes or accelerates
CONDITION_STEP_S = 0.5  # [s] time step of the samples that split a run by condition


def conditions_at(sc: Scenario, tr: Train, t_s) -> tuple[np.ndarray, np.ndarray]:
    """(in a curve, braking or accelerating) of train ``tr`` at scenario times ``t_s``
    (arrays of bool; False where it is not running)."""
    t = np.asarray(t_s, dtype=np.float64)
    x = tr.chainage_at(t)
    r = sc.route(tr.route)
    running = np.isfinite(x)
    kappa = curve_profile(np.where(running, x, 0.0), r.curves)[0] if r.curves else 0 * t
    curve = running & (kappa != 0.0)
    if tr.profile is None:
        return curve, np.zeros(t.shape, dtype=bool)
    a = tr.profile.at(t - tr.depart_s)[2]
    return curve, running & (np.abs(a) > ACCEL_EPS_MPS2)


def train_km_by(sc: Scenario) -> dict[str, dict[str, float]]:
    """Train-km [km] per irregularity scale, per 5 m/s band of a train's mean speed over its
    run (from each train's run and each route's sections; a factor scale is named by its
    value) and per condition of :data:`CONDITIONS` (from each train's motion sampled every
    ``CONDITION_STEP_S``; the conditions overlap)."""
    by_scale: dict[str, float] = {}
    by_speed: dict[str, float] = {}
    by_condition = dict.fromkeys(CONDITIONS, 0.0)
    for tr in sc.trains:
        r = sc.route(tr.route)
        lo, hi = sorted((tr.start_m, tr.end_m))
        secs = [(a, b, s) for a, b, s in r.sections] or [(0.0, r.length_m, r.scale)]
        covered = 0.0
        for a, b, s in secs:
            km = max(0.0, min(hi, b) - max(lo, a)) / 1000.0
            by_scale[str(s)] = by_scale.get(str(s), 0.0) + km
            covered += km
        rest = (hi - lo) / 1000.0 - covered  # outside every section: the route's scale
        if rest > 1e-9:
            by_scale[str(r.scale)] = by_scale.get(str(r.scale), 0.0) + rest
        band = 5 * math.floor((hi - lo) / tr.duration_s / 5 + 1e-9)  # 20 m/s is in 20-25
        key = f"{band}-{band + 5}"
        by_speed[key] = by_speed.get(key, 0.0) + (hi - lo) / 1000.0
        n = max(2, math.ceil(tr.duration_s / CONDITION_STEP_S) + 1)
        t = np.linspace(tr.depart_s, tr.arrive_s, n)
        x = tr.chainage_at(t)
        dx = np.abs(np.diff(x)) / 1000.0
        curve, change = conditions_at(sc, tr, 0.5 * (t[:-1] + t[1:]))
        by_condition["curve"] += float(dx[curve].sum())
        by_condition["speed_change"] += float(dx[change].sum())
        by_condition["straight"] += float(dx[~curve & ~change].sum())
    return {
        "scale": dict(sorted(by_scale.items())),
        "speed_mps": dict(sorted(by_speed.items(), key=lambda kv: float(kv[0].split("-")[0]))),
        "condition": by_condition,
    }
