"""railgrip.fleet.generate's service profile: curves, stations and timetabled trains in the
scenario format's own keys, within the config's limits, the same text for the same seed, the
lab profile's text pinned, and the conditions a bench counts patches and train-km under."""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from railgrip.cli import main
from railgrip.errors import ConfigError
from railgrip.fleet import bench
from railgrip.fleet import generate as gen
from railgrip.fleet.generate import PROFILES, GenerateConfig, ServiceConfig, generate, train_km_by
from railgrip.fleet.scenario import END_MARGIN_M, MIN_HEADWAY_M, load, loads
from railgrip.physics.track import curve_profile

SERVICE = PROFILES["service"]
#: fewer trains for a shorter time: a tenth of a second a seed
SMALL = replace(SERVICE, trains=8, duration_s=300.0)
SEEDS = range(4)

#: sha256 of the lab profile's text of these seeds and configs: the scenarios that
#: bench/fleet/bench.json and soak.json score (a lab seed's scenario never changes)
LAB_SHA256 = {
    (0, "default"): "29bc2952d8c8573a46822523edd28a395afa8d31882af4fd62ab43f2455a9f81",
    (1, "default"): "ec7191a0acbdbb22cce777cae12ac8f90ea34a487297e27f6c53cb75ab94b3a5",
    (101, "default"): "b4ae77d39dd17365ea32511f53f6f2a635ae484ae7c5845e06c0cf82d67864c7",
    (1000, "soak"): "65966d8fbaddb870fa982629caa0d189cadcbec87b5a8524f6d0d26445b1b17c",
    (0, "small"): "e42a0068e94c1855370ee92a5ee58a14950e2cab1c5feda1395caabf2c3ec13a",
}
LAB_CONFIGS = {
    "default": GenerateConfig(),
    "soak": GenerateConfig(patches=0, close_pairs=0),
    "small": GenerateConfig(trains=6, routes=2, duration_s=200.0, route_m=(4000.0, 6000.0)),
}


@pytest.fixture(scope="module")
def scenarios():
    return [loads(generate(s, SMALL)) for s in SEEDS]


@pytest.mark.parametrize("key", sorted(LAB_SHA256))
def test_the_lab_profile_writes_the_same_text_as_before(key):
    seed, name = key
    text = generate(seed, LAB_CONFIGS[name])
    assert hashlib.sha256(text.encode()).hexdigest() == LAB_SHA256[key]


def test_the_same_seed_gives_the_same_text_and_others_differ():
    texts = [generate(s, SMALL) for s in SEEDS]
    assert [generate(s, SMALL) for s in SEEDS] == texts
    assert len(set(texts)) == len(texts)
    assert all("[[route]]" in t and "curves = [{" in t and "stops = [{" in t for t in texts)


def test_a_seed_keeps_its_lab_routes_and_adds_curves_and_line_speeds(scenarios):
    for s, sc in zip(SEEDS, scenarios, strict=True):
        lab = loads(generate(s, replace(SMALL, service=None)))
        for a, b in zip(lab.routes, sc.routes, strict=True):
            assert (a.id, a.length_m, a.seed, a.scale, a.sections) == (
                b.id,
                b.length_m,
                b.seed,
                b.scale,
                b.sections,
            )
            assert a.curves == () and a.line_speed == ()
            assert b.curves and b.line_speed


def test_routes_hold_the_limits(scenarios):
    svc = SMALL.service
    half_gauge = gen.HALF_GAUGE_M
    for sc in scenarios:
        for r in sc.routes:
            # line speeds tile the route, within the range, each curve at most at its
            # speed of the largest cant deficiency
            assert r.line_speed[0][0] == 0.0 and r.line_speed[-1][1] == r.length_m
            assert all(a[1] == b[0] for a, b in itertools.pairwise(r.line_speed))
            for c in r.curves:
                assert svc.radius_m[0] <= c.radius_m <= svc.radius_m[1]
                assert c.radius_m % 50 == 0
                assert svc.cant_mm[0] / 1000 <= c.cant_m <= svc.cant_mm[1] / 1000 + 1e-12
                assert svc.transition_m[0] <= c.transition_m <= svc.transition_m[1]
                body = c.to_m - c.from_m - 2 * c.transition_m
                assert svc.curve_m[0] - 1e-9 <= body <= svc.curve_m[1] + 1e-9
                assert c.to_m <= r.length_m - gen.CURVE_END_CLEAR_M
                for a, b, v in r.line_speed:
                    if a < c.to_m and c.from_m < b:  # over the curve
                        deficiency = v * v / c.radius_m - 9.81 * c.cant_m / (2 * half_gauge)
                        limit = 9.81 * svc.max_cant_deficiency_mm / 1000 / (2 * half_gauge)
                        assert deficiency <= limit + 1e-9, (r.id, c, v)
            for a, b, v in r.line_speed:
                assert v == round(v) and v <= svc.line_speed_mps[1]
                if not any(a < c.to_m and c.from_m < b for c in r.curves):
                    assert v >= svc.line_speed_mps[0]
            for a, b in itertools.pairwise(sorted(r.curves, key=lambda c: c.from_m)):
                assert b.from_m - a.to_m >= svc.straight_m[0] - 10


def test_trains_are_timetabled_within_the_limits(scenarios):
    svc = SMALL.service
    stopped = 0
    for sc in scenarios:
        directions = {}
        for t in sc.trains:
            r = sc.route(t.route)
            assert t.speed_mps is None and t.profile is not None
            directions.setdefault(t.route, set()).add(t.direction)
            lo, hi = END_MARGIN_M, r.length_m - END_MARGIN_M
            assert t.stops[-1][0] in (lo, hi)  # the run ends at the far terminus...
            ends = t.arrive_s >= sc.duration_s - 1e-6 or t.end_m == t.stops[-1][0]
            assert ends  # ... or when the scenario ends
            for (x, dwell), (y, _) in itertools.pairwise(t.stops):
                assert (y - x) * t.direction > 0
                assert svc.dwell_s[0] <= dwell <= svc.dwell_s[1]
            for x, dwell in t.stops[:-1]:  # it stands at each station it stops at
                u = (x - t.start_m) * t.direction
                t_stop = t.depart_s + t.profile.time_at(u)
                if t_stop + dwell < t.arrive_s:
                    v = t.speed_at(np.array([t_stop + 0.1, t_stop + dwell - 0.1]))
                    assert np.all(v < 1e-6), (t.id, x, v)
                    stopped += 1
            a = t.profile.a_mps2
            assert a.max() <= svc.rate_mps2[1] + 1e-9
            assert -a.min() <= svc.rate_mps2[1] + 1e-9
            v = t.speed_at(np.linspace(t.depart_s, t.arrive_s, 2000))
            assert np.nanmax(v) <= svc.line_speed_mps[1] + 1e-9
            assert 0 <= t.depart_s <= gen.DEPART_FRACTION * sc.duration_s
            assert abs(t.odometry_offset_m) <= SMALL.odometry_offset_m
        assert all(len(d) == 1 for d in directions.values())  # one way along each route
    assert stopped >= 5  # trains stop at intermediate stations, not only at the termini


def test_trains_keep_more_than_the_parser_headway(scenarios):
    """An independent check of the placement of timetabled trains, every 0.1 s."""
    for sc in scenarios[:2]:
        t = np.arange(0.0, sc.duration_s, 0.1)
        for a, b in itertools.combinations(sc.trains, 2):
            if a.route == b.route:
                gap = np.abs(a.chainage_at(t) - b.chainage_at(t))
                assert not np.any(gap[np.isfinite(gap)] < MIN_HEADWAY_M), (a.id, b.id)


def test_patches_lie_in_curves_at_stations_and_elsewhere():
    """Over a few seeds, patches are in curves, where trains brake or accelerate, and on
    straight track at line speed; each holds the lab's distances."""
    seen = set()
    for s in range(4):
        sc = loads(generate(s, SERVICE))
        for p in sc.patches:
            length = sc.route(p.route).length_m
            assert gen.EDGE_M <= p.from_m and p.to_m <= length - gen.EDGE_M
            e = {"route": p.route, "from_m": p.from_m, "to_m": p.to_m}
            e |= {"t_from_s": p.t_from_s, "t_to_s": p.t_to_s if p.t_to_s < math.inf else None}
            seen.update(bench.patch_conditions(sc, e, bench._passes(sc, e)))
    assert seen == {"straight", "curve", "speed_change"}


def test_train_km_by_condition_adds_up():
    sc = loads(generate(2, SMALL))
    by = train_km_by(sc)
    c = by["condition"]
    assert sum(by["scale"].values()) == pytest.approx(sc.train_km)
    assert c["curve"] > 0 and c["speed_change"] > 0 and c["straight"] > 0
    # the conditions overlap only in curves while braking or accelerating
    both = 0.0
    for tr in sc.trains:
        t = np.linspace(tr.depart_s, tr.arrive_s, max(2, math.ceil(tr.duration_s / 0.5) + 1))
        dx = np.abs(np.diff(tr.chainage_at(t))) / 1000
        curve, change = gen.conditions_at(sc, tr, 0.5 * (t[:-1] + t[1:]))
        both += dx[curve & change].sum()
    total = c["straight"] + c["curve"] + c["speed_change"] - both
    assert total == pytest.approx(sc.train_km, rel=1e-9)
    lab = loads(generate(2, replace(SMALL, service=None)))
    cl = train_km_by(lab)["condition"]
    assert cl["straight"] == pytest.approx(lab.train_km) and cl["curve"] == cl["speed_change"] == 0


def test_conditions_at_follow_the_curve_and_the_braking():
    """A hand-made route: a curve at 1000-2000 m, a station at 3000 m."""
    sc = loads(
        """
duration_s = 400
[[route]]
id = "r"
length_m = 5000
line_speed_mps = 20
curves = [{from_m = 1000, to_m = 2000, radius_m = 1500, transition_m = 100, side = "left"}]
[[train]]
id = "a"
route = "r"
accel_mps2 = 0.5
brake_mps2 = 0.5
stops = [{at_m = 3000, dwell_s = 30}]
"""
    )
    tr = sc.trains[0]
    # 0 -> 20 m/s at 0.5 m/s^2: 40 s, 400 m; braking for 3000 m starts 400 m before it
    t_in_curve = tr.time_at(1500.0)
    t_cruise = tr.time_at(700.0)
    t_braking = tr.time_at(2800.0)
    curve, change = gen.conditions_at(sc, tr, np.array([10.0, t_cruise, t_in_curve, t_braking]))
    assert curve.tolist() == [False, False, True, False]
    assert change.tolist() == [True, False, False, True]
    assert curve_profile([1500.0], sc.route("r").curves)[0][0] == pytest.approx(1 / 1500)
    e = {"route": "r", "t_from_s": 0.0, "t_to_s": None}
    for a, b, want in ((1400, 1600, ["curve"]), (2700, 2900, ["speed_change"]), (600, 800, [])):
        p = {**e, "from_m": float(a), "to_m": float(b)}
        assert bench.patch_conditions(sc, p, bench._passes(sc, p)) == (want or ["straight"])


@pytest.mark.parametrize(
    "over, words",
    [
        ({"radius_m": (3000.0, 1000.0)}, "ServiceConfig.radius_m"),
        ({"radius_m": (50.0, 1000.0)}, "ServiceConfig.radius_m"),
        ({"cant_mm": (0.0, 200.0)}, "ServiceConfig.cant_mm"),
        ({"line_speed_mps": (20.0, 70.0)}, "ServiceConfig.line_speed_mps"),
        ({"rate_mps2": (0.05, 0.8)}, "ServiceConfig.rate_mps2"),
        ({"dwell_s": (10.0, 4000.0)}, "ServiceConfig.dwell_s"),
        ({"station_spacing_m": (100.0, 2000.0)}, "ServiceConfig.station_spacing_m"),
        ({"stop_fraction": 1.5}, "ServiceConfig.stop_fraction"),
        ({"max_cant_deficiency_mm": -1.0}, "ServiceConfig.max_cant_deficiency_mm"),
    ],
)
def test_an_invalid_service_config_says_what(over, words):
    with pytest.raises(ConfigError, match=words):
        ServiceConfig(**over)


def test_a_service_that_is_not_a_service_config_is_refused():
    with pytest.raises(ConfigError, match="GenerateConfig.service"):
        GenerateConfig(service={"radius_m": (1000.0, 2000.0)})


def test_the_command_takes_the_profile_and_its_options(tmp_path, capsys):
    out = tmp_path / "s.toml"
    argv = ["fleet", "generate", "--seed", "3", "--profile", "service", "--trains", "8"]
    assert main([*argv, "--radii", "1200-1800", "--out", str(out)]) == 0
    sc = load(out)
    assert all(1200 <= c.radius_m <= 1800 for r in sc.routes for c in r.curves)
    header = out.read_text().splitlines()[0]
    assert "--seed 3 --profile service --trains 8 --radii 1200-1800" in header
    cfg = replace(SERVICE, trains=8, service=replace(SERVICE.service, radius_m=(1200.0, 1800.0)))
    assert out.read_text().splitlines()[2:] == generate(3, cfg).splitlines()[2:]
    capsys.readouterr()
    assert (
        main(["fleet", "generate", "--seed", "3", "--radii", "1200-1800", "--out", str(out)]) == 2
    )
    assert (
        "--radii applies to the service profile: add --profile service" in capsys.readouterr().err
    )
    assert main([*argv, "--speeds", "20-30", "--out", str(out)]) == 2
    assert "give --line-speeds MIN-MAX" in capsys.readouterr().err
