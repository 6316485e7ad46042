"""Fleet scenarios: routes, low-adhesion patches and trains, from a TOML file.

Format (every length in metres, every time in seconds of scenario time)::

    name = "demo"
    fleet = "demo"            # zenoh fleet name (default "default")
    duration_s = 240
    seed = 1                  # default seed for route irregularity and sensor noise
    rate_hz = 100             # sensor rate (default 100)
    sensors = "ideal"         # optional, default ideal: every train's sensor set where its
                              # [[train]] table does not say (railgrip/sensorsets.py)

    [[route]]
    id = "north"
    length_m = 6000
    seed = 11                 # irregularity seed (default: scenario seed + route index)
    scale = "full"            # full / half / double / factor (default full)
    sections = [[0, 3000, "full"], [3000, 6000, "half"]]   # optional, overrides scale
    # csv = "north.csv"       # measured alignment (chainage_m, d_m) instead of synthesis
    elr = "MLN1"              # optional, with line and mileage_0: where the route lies
    line = "Down"             #   (railgrip.location): Engineer's Line Reference, line,
    mileage_0 = "12m 40ch"    #   ELR mileage of chainage 0 in miles and chains,
    mileage_direction = 1     #   +1 mileage increases with chainage, -1 decreases (default 1)
    line_speed_mps = 40       # optional: line speed of the whole route [m/s] (timetable trains)
    line_speed = [[0, 1500, 25], [5000, 6000, 30]]   # optional: [from_m, to_m, m/s] sections,
                              #   over line_speed_mps; together they must cover the route
    curves = [{from_m = 1000, to_m = 1900, radius_m = 1200, cant_mm = 100, transition_m = 80,
               side = "left"}]   # optional: constant radius between clothoid transitions
                              #   (within from_m..to_m), cant on the outer rail (default 0),
                              #   side left/right looking towards increasing chainage

    [[patch]]
    route = "north"
    from_m = 2000
    to_m = 2300
    level = "vlow"            # low or vlow (dry/wet patches are allowed but not "low")
    t_from_s = 0              # optional, default 0: active from
    t_to_s = 180              # optional, default end of scenario: active until (clears)

    [[train]]
    id = "t1"
    route = "north"
    direction = 1             # +1 towards increasing chainage, -1 decreasing
    depart_s = 0
    speed_mps = 30
    start_m = 100             # optional: default 50 m in from the end it departs from
    odometry_offset_m = 12    # optional, default 0
    odometry_scale_error = 0.002   # optional, default 0
    noise_std = 1e-5          # optional, default 1e-5: displacement/yaw channels [m, rad],
                              # rates ten times that (SensorNoise.realistic)
    sensors = "ideal"         # optional, default the scenario's sensors: the train's sensor
                              # set (railgrip/sensorsets.py); "inertial": MEMS parts of the
                              # ADIS16470's figures (noise_std does not apply)

    [[train]]                 # a timetable: no speed_mps, the route's line speeds
    id = "t2"
    route = "north"
    depart_s = 20
    accel_mps2 = 0.6          # optional, default 0.6: acceleration rate [m/s^2]
    brake_mps2 = 0.8          # optional, default 0.8: service braking rate [m/s^2]
    max_speed_mps = 35        # optional: the train's own limit below the line speed [m/s]
    stops = [{at_m = 3000, dwell_s = 30}, {at_m = 5900}]   # optional: stations in order of
                              #   travel (dwell_s default 0); the run ends at the last one

A train with ``speed_mps`` runs at that constant speed from ``start_m`` until it is 50 m
short of the end of the route or the scenario ends. A train without it follows a
timetable: it stands at ``start_m`` until ``depart_s``, accelerates at ``accel_mps2`` to the
line speed, brakes at ``brake_mps2`` for every lower line speed and every stop, dwells, and
ends standing at its last stop (or, with no stops, 50 m short of the end of the route), or
when the scenario ends (:func:`railgrip.physics.profile.plan_run`). Its wheels then carry
the braking (the Mk.3 coach is a trailer: it brakes, it does not drive). Base adhesion is dry
everywhere outside patches.

:func:`load` raises :class:`railgrip.errors.ConfigError` naming the file, the table and the
problem for anything wrong (unknown route, patch outside its route, a train that does not
fit, two trains in the same place at the same time, unknown keys, ...).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from railgrip.errors import ConfigError, ParameterError
from railgrip.location import RouteLocation, from_fields
from railgrip.physics.journey import ChainagePatch, Journey
from railgrip.physics.params import DEFAULT_SETUP
from railgrip.physics.profile import SpeedProfile, plan_run
from railgrip.physics.track import Curve, Track, curve_profile, from_csv, synthesize, with_curves
from railgrip.records import ID_RE, ID_RULE, LEVELS, LOW_CLASSES, RATE_HZ_RANGE
from railgrip.sensorsets import SENSOR_SETS

END_MARGIN_M = 50.0  # [m] how far from a route end trains start and stop
DEFAULT_NOISE_STD = 1e-5  # [m, rad] SensorNoise.realistic: the operational noise (ASSUMPTION)
MIN_HEADWAY_M = 100.0  # [m] two trains on one route never come closer than this
#: limits of a scenario (what it may make the simulator allocate and plan): its file's size
#: [bytes], routes, trains and patches, a route's length [m] (ASSUMPTION: 500 km, longer
#: than any British line's ELR; one route's track is ~16 bytes a metre), and its duration
#: [s] (a day of service)
MAX_FILE_BYTES = 1024 * 1024
MAX_ROUTES = 100
MAX_TRAINS = 1000
MAX_PATCHES = 10_000
MAX_ROUTE_M = 500_000.0
MAX_DURATION_S = 86_400.0


def _is_id(s: str) -> bool:
    return ID_RE.fullmatch(s) is not None


DEFAULT_ACCEL_MPS2 = 0.6  # [m/s^2] ASSUMPTION: a loco-hauled Mk.3 set, within 0.3-1.0 (issue 13)
DEFAULT_BRAKE_MPS2 = 0.8  # [m/s^2] ASSUMPTION: service braking, within 0.3-1.0 (issue 13)
RATE_RANGE_MPS2 = (0.1, 1.5)  # [m/s^2] accepted acceleration and braking rates
SPEED_RANGE_MPS = (5.0, 60.0)  # [m/s] accepted constant and line speeds
#: the keys of a timetable train, which a constant-speed train (speed_mps) must not have
TIMETABLE_KEYS = ("accel_mps2", "brake_mps2", "max_speed_mps", "stops")


@dataclass(frozen=True)
class Route:
    id: str
    length_m: float
    seed: int
    scale: str | float = "full"
    sections: tuple[tuple[float, float, str | float], ...] = ()
    csv: str | None = None
    #: where the route lies on the railway (ELR, line, mileage), or None
    location: RouteLocation | None = None
    #: line speed [m/s] by chainage, (from_m, to_m, v) tiling 0..length_m; () when not given
    line_speed: tuple[tuple[float, float, float], ...] = ()
    #: horizontal curves (curvature and cant of the track file), () for straight track
    curves: tuple[Curve, ...] = ()


@dataclass(frozen=True)
class Patch:
    route: str
    from_m: float
    to_m: float
    level: str
    t_from_s: float
    t_to_s: float

    @property
    def is_low(self) -> bool:
        return self.level in LOW_CLASSES

    def active(self, t_s: float) -> bool:
        return self.t_from_s <= t_s < self.t_to_s


@dataclass(frozen=True)
class Train:
    """One train's run: a constant ``speed_mps``, or (``speed_mps`` None) a timetable whose
    ``profile`` is in train time (t = 0 at ``depart_s``) and path distance (0 at
    ``start_m``, increasing in the direction of travel)."""

    id: str
    route: str
    direction: int
    depart_s: float
    speed_mps: float | None
    start_m: float
    end_m: float  # chainage of the body centre when the run ends
    odometry_offset_m: float = 0.0
    odometry_scale_error: float = 0.0
    noise_std: float = DEFAULT_NOISE_STD
    profile: SpeedProfile | None = None
    #: (chainage [m], dwell [s]) of each stop of a timetable, in order of travel
    stops: tuple[tuple[float, float], ...] = ()
    #: [s] the run's length of a timetable train (to its last stop or the scenario's end)
    run_s: float | None = None
    #: the train's sensor set (railgrip/sensorsets.py)
    sensors: str = "ideal"

    @property
    def duration_s(self) -> float:
        if self.profile is None:
            return abs(self.end_m - self.start_m) / self.speed_mps
        return self.run_s

    @property
    def arrive_s(self) -> float:
        return self.depart_s + self.duration_s

    @property
    def distance_m(self) -> float:
        """Distance the body centre runs [m]."""
        return abs(self.end_m - self.start_m)

    def chainage_at(self, t_s):
        """True chainage of the body centre at scenario time ``t_s`` (NaN when not running)."""
        t = np.asarray(t_s, dtype=np.float64)
        if self.profile is None:
            x = self.start_m + self.direction * self.speed_mps * (t - self.depart_s)
        else:
            x = self.start_m + self.direction * self.profile.at(t - self.depart_s)[0]
        return np.where((t >= self.depart_s) & (t <= self.arrive_s), x, np.nan)

    def speed_at(self, t_s):
        """Speed [m/s] at scenario time ``t_s`` (NaN when not running)."""
        t = np.asarray(t_s, dtype=np.float64)
        if self.profile is None:
            v = np.full(t.shape, self.speed_mps)
        else:
            v = self.profile.at(t - self.depart_s)[1]
        return np.where((t >= self.depart_s) & (t <= self.arrive_s), v, np.nan)

    def time_at(self, x_m: float) -> float:
        """Scenario time at which the body centre first reaches chainage ``x_m`` (NaN if
        never)."""
        u = (x_m - self.start_m) * self.direction
        if u < 0 or u > abs(self.end_m - self.start_m):
            return math.nan
        if self.profile is None:
            return self.depart_s + u / self.speed_mps
        return self.depart_s + self.profile.time_at(u)


@dataclass(frozen=True)
class Scenario:
    name: str
    fleet: str
    duration_s: float
    seed: int
    rate_hz: float
    routes: tuple[Route, ...]
    patches: tuple[Patch, ...]
    trains: tuple[Train, ...]
    path: Path | None = field(default=None, compare=False)

    def route(self, route_id: str) -> Route:
        for r in self.routes:
            if r.id == route_id:
                return r
        raise ConfigError(f"unknown route {route_id!r}; routes: {[r.id for r in self.routes]}")

    def tracks(self) -> dict[str, Track]:
        """The irregularity of every route (synthesised, or read from its CSV) with its
        curvature and cant when it has curves; a route's location, when it has one, in its
        ``meta["location"]``."""
        out = {}
        for r in self.routes:
            if r.csv:
                p = Path(r.csv)
                if not p.is_absolute() and self.path is not None:
                    p = self.path.parent / p
                track = from_csv(p, r.id)
            else:
                track = synthesize(
                    r.id,
                    r.length_m,
                    seed=r.seed,
                    scale=r.scale,
                    sections=[tuple(s) for s in r.sections] or None,
                )
            if r.curves:
                track = with_curves(track, r.curves)
            if r.location is not None:
                track = replace(track, meta={**track.meta, "location": r.location.to_dict()})
            out[r.id] = track
        return out

    def journey(self, train: Train, track: Track) -> Journey:
        """The simulator journey of one train (patch times stay in scenario time)."""
        patches = tuple(
            ChainagePatch(p.level, p.from_m, p.to_m, p.t_from_s, p.t_to_s)
            for p in self.patches
            if p.route == train.route
        )
        return Journey(
            track,
            train.start_m,
            train.direction,
            train.speed_mps,
            train.duration_s,
            "dry",
            patches,
            t_start_s=train.depart_s,
            setup=DEFAULT_SETUP,
            profile=train.profile,
        )

    @property
    def train_km(self) -> float:
        return (
            sum(
                t.speed_mps * t.duration_s if t.profile is None else t.distance_m
                for t in self.trains
            )
            / 1000.0
        )


# --------------------------------------------------------------------------------------
# loading and validation
# --------------------------------------------------------------------------------------


class _Table:
    """Typed access to one TOML table, with errors that say where."""

    def __init__(self, data: dict, where: str):
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
        self.data, self.where, self.used = data, where, set()

    def get(self, key, kind, default=..., check=None, what=""):
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                raise ConfigError(f"{self.where}: missing required key {key!r}")
            return default
        v = self.data[key]
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, kind) or isinstance(v, bool) and kind is not bool:
            raise ConfigError(f"{self.where}.{key}: expected {kind.__name__}, got {v!r}")
        if kind is float and not math.isfinite(v):
            raise ConfigError(f"{self.where}.{key}: must be finite, got {v!r}")
        if check is not None and not check(v):
            raise ConfigError(f"{self.where}.{key} = {v!r}: {what}")
        return v

    def done(self):
        extra = set(self.data) - self.used
        if extra:
            raise ConfigError(f"{self.where}: unknown key(s) {sorted(extra)}")


def _scale_value(v, where):
    if isinstance(v, str) and v in ("full", "half", "double"):
        return v
    if isinstance(v, int | float) and not isinstance(v, bool) and v >= 0:
        return float(v)
    raise ConfigError(f"{where}: scale must be full, half, double or a factor >= 0, got {v!r}")


def loads(text: str, path: Path | None = None) -> Scenario:
    """Parse and validate a scenario from TOML text."""
    name = str(path) if path else "<scenario>"
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{name}: not valid TOML: {exc}") from None
    top = _Table(raw, name)
    sname = top.get("name", str, "scenario")
    fleet = top.get("fleet", str, "default", _is_id, ID_RULE)
    duration = top.get(
        "duration_s",
        float,
        check=lambda v: 0 < v <= MAX_DURATION_S,
        what=f"must be > 0 and at most {MAX_DURATION_S:g} s",
    )
    seed = top.get("seed", int, 0, lambda v: v >= 0, "must be >= 0")
    lo_hz, hi_hz = RATE_HZ_RANGE
    rate = top.get(
        "rate_hz", float, 100.0, lambda v: lo_hz <= v <= hi_hz, f"must be {lo_hz:g}..{hi_hz:g}"
    )
    sets = f"one of {', '.join(SENSOR_SETS)}"
    fleet_sensors = top.get("sensors", str, "ideal", lambda v: v in SENSOR_SETS, sets)

    routes = []
    for i, rt in enumerate(top.get("route", list, [])):
        t = _Table(rt, f"{name}: route[{i}]")
        rid = t.get("id", str, check=_is_id, what=ID_RULE)
        length = t.get(
            "length_m",
            float,
            check=lambda v: 500 <= v <= MAX_ROUTE_M,
            what=f"must be 500..{MAX_ROUTE_M:g} m",
        )
        rseed = t.get("seed", int, seed + 1000 * (i + 1), lambda v: v >= 0, "must be >= 0")
        scale = _scale_value(t.get("scale", (str, int, float), "full"), t.where)
        sections = []
        for j, sec in enumerate(t.get("sections", list, [])):
            if not (isinstance(sec, list) and len(sec) == 3):
                raise ConfigError(f"{t.where}.sections[{j}]: expected [from_m, to_m, scale]")
            a, b = float(sec[0]), float(sec[1])
            if not 0 <= a < b <= length:
                raise ConfigError(f"{t.where}.sections[{j}]: {a}..{b} m not within 0..{length}")
            sections.append((a, b, _scale_value(sec[2], f"{t.where}.sections[{j}]")))
        csv = t.get("csv", str, None)
        try:
            location = from_fields(
                t.get("elr", str, None),
                t.get("line", str, None),
                t.get("mileage_0", str, None),
                t.get("mileage_direction", int, None),
            )
            if location is not None:
                location.check_route(rid, length)
        except ConfigError as exc:
            raise ConfigError(f"{t.where}: {exc}") from None
        line_speed = _line_speeds(t, length)
        curves = _curves(t, length)
        t.done()
        if any(r.id == rid for r in routes):
            raise ConfigError(f"{t.where}: duplicate route id {rid!r}")
        routes.append(
            Route(rid, length, rseed, scale, tuple(sections), csv, location, line_speed, curves)
        )
    if not routes:
        raise ConfigError(f"{name}: no [[route]] tables")
    by_id = {r.id: r for r in routes}

    def route_of(t: _Table) -> Route:
        rid = t.get("route", str)
        if rid not in by_id:
            raise ConfigError(f"{t.where}: unknown route {rid!r}; routes: {sorted(by_id)}")
        return by_id[rid]

    patches = []
    for i, pt in enumerate(top.get("patch", list, [])):
        t = _Table(pt, f"{name}: patch[{i}]")
        r = route_of(t)
        a = t.get("from_m", float)
        b = t.get("to_m", float)
        if not 0 <= a < b <= r.length_m:
            raise ConfigError(
                f"{t.where}: patch {a}..{b} m lies outside route {r.id!r} (0..{r.length_m} m) "
                "or is empty"
            )
        level = t.get("level", str, check=lambda v: v in LEVELS, what=f"not in {LEVELS}")
        t0 = t.get("t_from_s", float, 0.0)
        t1 = t.get("t_to_s", float, math.inf)
        if not t0 < t1:
            raise ConfigError(f"{t.where}: t_from_s {t0} must be before t_to_s {t1}")
        t.done()
        patches.append(Patch(r.id, a, b, level, t0, t1))

    trains = []
    for i, tt in enumerate(top.get("train", list, [])):
        t = _Table(tt, f"{name}: train[{i}]")
        tid = t.get("id", str, check=_is_id, what=ID_RULE)
        t.where = f"{name}: train[{i}] {tid!r}"
        r = route_of(t)
        direction = t.get("direction", int, 1, lambda v: v in (1, -1), "must be +1 or -1")
        depart = t.get(
            "depart_s",
            float,
            0.0,
            lambda v: 0 <= v < duration,
            f"must be within the scenario (0..{duration} s)",
        )
        lo, hi = END_MARGIN_M, r.length_m - END_MARGIN_M
        start = t.get("start_m", float, lo if direction == 1 else hi)
        if not lo <= start <= hi:
            raise ConfigError(f"{t.where}: start_m {start} must be within {lo}..{hi} m")
        end_by_route = hi if direction == 1 else lo
        profile, stops, run_s = None, (), None
        if "speed_mps" in t.data:
            speed = t.get("speed_mps", float, check=_in(SPEED_RANGE_MPS), what=_RANGE_SPEED)
            for key in TIMETABLE_KEYS:
                if key in t.data:
                    raise ConfigError(
                        f"{t.where}.{key}: a train with speed_mps runs at one constant speed; "
                        f"leave out {key} (a timetable) or speed_mps"
                    )
            end_by_time = start + direction * speed * (duration - depart)
            end = end_by_route if direction * (end_by_route - end_by_time) <= 0 else end_by_time
            if abs(end - start) < 5 * speed:
                raise ConfigError(f"{t.where}: train {tid!r} runs less than 5 s before the end")
        else:
            speed = None
            profile, stops, run_s, end = _timetable(
                t, r, start, direction, end_by_route, duration - depart
            )
        off = t.get("odometry_offset_m", float, 0.0, lambda v: abs(v) <= 200, "|offset| <= 200")
        sc = t.get("odometry_scale_error", float, 0.0, lambda v: abs(v) < 0.05, "|scale| < 5 %")
        noise = t.get("noise_std", float, DEFAULT_NOISE_STD, lambda v: v >= 0, "must be >= 0")
        sensors = t.get("sensors", str, fleet_sensors, lambda v: v in SENSOR_SETS, sets)
        t.done()
        if any(x.id == tid for x in trains):
            raise ConfigError(f"{t.where}: duplicate train id {tid!r}")
        trains.append(
            Train(
                tid,
                r.id,
                direction,
                depart,
                speed,
                start,
                end,
                off,
                sc,
                noise,
                profile,
                stops,
                run_s,
                sensors,
            )
        )
    for what, items, most in (("routes", routes, MAX_ROUTES), ("trains", trains, MAX_TRAINS)):
        if len(items) > most:
            raise ConfigError(f"{name}: {len(items)} {what}; a scenario has at most {most}")
    if len(patches) > MAX_PATCHES:
        raise ConfigError(f"{name}: {len(patches)} patches; a scenario has at most {MAX_PATCHES}")
    if not trains:
        raise ConfigError(f"{name}: no [[train]] tables")
    top.done()
    _check_headways(trains, duration, name)
    return Scenario(
        sname, fleet, duration, seed, rate, tuple(routes), tuple(patches), tuple(trains), path
    )


_RANGE_SPEED = f"must be {SPEED_RANGE_MPS[0]:g}..{SPEED_RANGE_MPS[1]:g} m/s"
_RANGE_RATE = f"must be {RATE_RANGE_MPS2[0]:g}..{RATE_RANGE_MPS2[1]:g} m/s^2 (typically 0.3-1.0)"


def _in(bounds):
    return lambda v: bounds[0] <= v <= bounds[1]


def _line_speeds(t: _Table, length: float) -> tuple[tuple[float, float, float], ...]:
    """A route's line speeds (from_m, to_m, v) tiling 0..length, or () when it has none."""
    whole = t.get("line_speed_mps", float, None, _in(SPEED_RANGE_MPS), _RANGE_SPEED)
    pieces = []
    for j, sec in enumerate(t.get("line_speed", list, [])):
        where = f"{t.where}.line_speed[{j}]"
        if not (isinstance(sec, list) and len(sec) == 3):
            raise ConfigError(f"{where}: expected [from_m, to_m, speed_mps], got {sec!r}")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in sec):
            raise ConfigError(f"{where}: expected three numbers [from_m, to_m, speed_mps]")
        a, b, v = (float(x) for x in sec)
        if not 0 <= a < b <= length:
            raise ConfigError(f"{where}: {a:g}..{b:g} m is not within the route 0..{length:g} m")
        if not _in(SPEED_RANGE_MPS)(v):
            raise ConfigError(f"{where}: speed {v:g} m/s {_RANGE_SPEED}")
        pieces.append((a, b, v))
    if whole is None and not pieces:
        return ()
    pieces.sort()
    out, pos = [], 0.0
    for a, b, v in pieces:
        if a < pos:
            raise ConfigError(f"{t.where}.line_speed: sections overlap at {a:g} m")
        if a > pos:
            if whole is None:
                raise ConfigError(
                    f"{t.where}.line_speed: {pos:g}..{a:g} m has no line speed; cover the "
                    "route with sections or give line_speed_mps for the rest"
                )
            out.append((pos, a, whole))
        out.append((a, b, v))
        pos = b
    if pos < length:
        if whole is None:
            raise ConfigError(
                f"{t.where}.line_speed: {pos:g}..{length:g} m has no line speed; cover the "
                "route with sections or give line_speed_mps for the rest"
            )
        out.append((pos, length, whole))
    return tuple(out)


def _curves(t: _Table, length: float) -> tuple[Curve, ...]:
    """A route's curves (module docstring), validated against the route and each other."""
    out = []
    for j, ct in enumerate(t.get("curves", list, [])):
        c = _Table(ct, f"{t.where}.curves[{j}]")
        a = c.get("from_m", float)
        b = c.get("to_m", float)
        if not 0 <= a < b <= length:
            raise ConfigError(f"{c.where}: {a:g}..{b:g} m is not within the route 0..{length:g} m")
        radius = c.get("radius_m", float, check=lambda v: v >= 100, what="must be >= 100 m")
        cant = c.get("cant_mm", float, 0.0, lambda v: 0 <= v <= 150, "must be 0..150 mm")
        lt = c.get("transition_m", float, check=lambda v: v >= 0, what="must be >= 0 m")
        side = c.get("side", str, check=lambda v: v in ("left", "right"), what="left or right")
        c.done()
        try:
            out.append(Curve(a, b, radius, cant / 1000.0, lt, 1 if side == "left" else -1))
        except ConfigError as exc:
            raise ConfigError(f"{c.where}: {exc}") from None
    try:
        curve_profile([0.0], out)  # overlaps
    except ConfigError as exc:
        raise ConfigError(f"{t.where}: {exc}") from None
    return tuple(out)


def _timetable(t: _Table, r: Route, start: float, direction: int, end_by_route, remaining_s):
    """(profile, stops, run_s, end_m) of a timetable train (module docstring)."""
    if not r.line_speed:
        raise ConfigError(
            f"{t.where}: no speed_mps, and route {r.id!r} has no line speed: give the train a "
            "constant speed_mps, or the route line_speed_mps / line_speed for a timetable"
        )
    accel = t.get("accel_mps2", float, DEFAULT_ACCEL_MPS2, _in(RATE_RANGE_MPS2), _RANGE_RATE)
    brake = t.get("brake_mps2", float, DEFAULT_BRAKE_MPS2, _in(RATE_RANGE_MPS2), _RANGE_RATE)
    vmax = t.get("max_speed_mps", float, math.inf, _in(SPEED_RANGE_MPS), _RANGE_SPEED)
    lo, hi = END_MARGIN_M, r.length_m - END_MARGIN_M
    stops, prev = [], start
    for j, st in enumerate(t.get("stops", list, [])):
        s = _Table(st, f"{t.where}.stops[{j}]")
        at = s.get("at_m", float)
        dwell = s.get("dwell_s", float, 0.0, lambda v: 0 <= v <= 3600, "must be 0..3600 s")
        s.done()
        if not lo <= at <= hi:
            raise ConfigError(f"{s.where}.at_m {at:g} must be within {lo:g}..{hi:g} m")
        if (at - prev) * direction < 10.0:
            raise ConfigError(
                f"{s.where}.at_m {at:g}: stops must follow each other in the direction of "
                f"travel, at least 10 m beyond {prev:g} m (the start or the stop before)"
            )
        stops.append((at, dwell))
        prev = at
    if not stops:
        if (end_by_route - start) * direction < 10.0:
            raise ConfigError(f"{t.where}: start_m {start:g} leaves no route to run")
        stops.append((end_by_route, 0.0))
    limits = []
    for a, b, v in r.line_speed:
        sa, sb = sorted(((a - start) * direction, (b - start) * direction))
        limits.append((sa, sb, min(v, vmax)))
    s_last = (stops[-1][0] - start) * direction
    limits = [(max(a, 0.0), min(b, s_last), v) for a, b, v in limits if b > 0 and a < s_last]
    path_stops = [((at - start) * direction, dwell) for at, dwell in stops]
    try:
        profile = plan_run(path_stops, limits, accel, brake)
    except ParameterError as exc:
        raise ConfigError(f"{t.where}: {exc}") from None
    arrival = profile.end_t_s
    if arrival <= remaining_s:
        run_s, end = arrival, stops[-1][0]
    else:
        run_s = remaining_s
        end = start + direction * float(profile.at(run_s)[0])
    if run_s < 5.0:
        raise ConfigError(f"{t.where}: train runs less than 5 s before the end")
    return profile, tuple(stops), run_s, end


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file (at most MAX_FILE_BYTES of UTF-8 text)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(
                f"scenario {path} is {size} bytes; a scenario file is at most {MAX_FILE_BYTES}"
            )
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read scenario {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"scenario {path} is not UTF-8 text (byte {exc.start}): a binary file? "
            "A scenario is a TOML file"
        ) from None
    return loads(text, path)


def _check_headways(trains: list[Train], duration: float, name: str) -> None:
    """Two trains on one route must never be closer than MIN_HEADWAY_M (they would collide)."""
    t = np.arange(0.0, duration + 0.5, 0.5)
    for i, a in enumerate(trains):
        xa = a.chainage_at(t)
        for b in trains[i + 1 :]:
            if b.route != a.route:
                continue
            gap = np.abs(xa - b.chainage_at(t))
            close = np.flatnonzero(gap < MIN_HEADWAY_M)  # NaN compares False
            if close.size:
                raise ConfigError(
                    f"{name}: trains {a.id!r} and {b.id!r} overlap on route {a.route!r} at "
                    f"t = {t[close[0]]:.1f} s (closer than {MIN_HEADWAY_M:.0f} m); change a "
                    "departure time, start or speed"
                )
