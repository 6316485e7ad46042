"""Network fusion (railgrip.fleet.network) and its snapshot on synthetic windowed-detector
streams.

The generator below plays the per-train pipeline: every 0.1 s a train reports on the last
``window_s`` of its running (sampled at 50 points), "low"/"vlow" once more than half of those
points were on an active low patch (at the time each point was run over), "good" otherwise.
Variants: random misclassification (``flip``) and a detector that reports late (``lag_s``).
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from railgrip.errors import ConfigError, MessageError
from railgrip.fleet import snapshot
from railgrip.fleet.network import FusionConfig, NetworkPicture, ObservationError, mu_band
from railgrip.fleet.scenario import Scenario, Train, loads
from railgrip.records import AdhesionEstimate, Alert, NetworkSegment

MU = {"good": 0.4, "low": 0.06, "vlow": 0.03, "unknown": None}


def estimate(train, route, a, b, t, cls, mu, q) -> AdhesionEstimate:
    """The adhesion estimate of ``train`` over ``a``..``b`` [m] at ``t`` [s]."""
    return AdhesionEstimate(
        fleet="t",
        train=train,
        seq=0,
        route=route,
        direction=1,
        t_ns=round(t * 1e9),
        window_s=5.0,
        from_m=a,
        to_m=b,
        speed_mps=30.0,
        adhesion_class=cls,
        mu_estimate=mu,
        confidence=q,
        features={},
    )


def segments_of(out: list) -> list[NetworkSegment]:
    return [m for m in out if isinstance(m, NetworkSegment)]


def alerts_of(out: list) -> list[Alert]:
    return [m for m in out if isinstance(m, Alert)]


def windowed_stream(
    train: Train,
    patches,
    *,
    window_s: float = 5.0,
    dt_s: float = 0.1,
    lag_s: float = 0.0,
    flip: float = 0.0,
    seed: int = 0,
    confidence: float = 0.8,
    n_sub: int = 50,
) -> list[AdhesionEstimate]:
    """Estimates of one train by an ideal windowed detector (see the module docstring).

    ``lag_s`` > 0: the observation at time t reports the class of the window that ended at
    t - lag_s but gives the span of the window ending at t (a detector that lags its span).
    ``flip``: that fraction of observations get another class at random, with a confidence
    drawn from U(0.3, 0.9) (seeded).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(train.depart_s + window_s + lag_s, train.arrive_s + 1e-9, dt_s)
    frac = np.linspace(0.0, 1.0, n_sub + 1)[None, :]
    t_cls = (t - lag_s)[:, None] - window_s + frac * window_s
    x_cls = train.chainage_at(t_cls)
    on_low = np.zeros(t_cls.shape)
    on_vlow = np.zeros(t_cls.shape)
    for p in patches:
        if p.route != train.route or not p.is_low:
            continue
        on = (x_cls >= p.from_m) & (x_cls < p.to_m) & (t_cls >= p.t_from_s) & (t_cls < p.t_to_s)
        (on_vlow if p.level == "vlow" else on_low)[on] = 1.0
    f_low, f_vlow = on_low.mean(axis=1), on_vlow.mean(axis=1)
    x_span = train.chainage_at(t[:, None] - window_s + frac * window_s)
    lo, hi = np.nanmin(x_span, axis=1), np.nanmax(x_span, axis=1)
    out = []
    for i in range(t.size):
        cls = "good"
        if f_low[i] + f_vlow[i] > 0.5:
            cls = "vlow" if f_vlow[i] >= f_low[i] else "low"
        q = confidence
        if flip and rng.random() < flip:
            cls = ("good", "low", "vlow")[
                (("good", "low", "vlow").index(cls) + rng.integers(1, 3)) % 3
            ]
            q = float(rng.uniform(0.3, 0.9))
        out.append(
            estimate(
                train.id, train.route, float(lo[i]), float(hi[i]), float(t[i]), cls, MU[cls], q
            )
        )
    return out


def fleet_stream(sc: Scenario, **kw) -> list[AdhesionEstimate]:
    """Every train's estimates, merged in time order (train order breaks ties)."""
    obs = []
    seed = kw.pop("seed", 0)
    for i, tr in enumerate(sc.trains):
        obs += windowed_stream(tr, sc.patches, seed=seed + i, **kw)
    obs.sort(key=lambda o: o.t_ns)
    return obs


def run_picture(sc: Scenario, obs: list[AdhesionEstimate], **settings):
    """Feed ``obs``; the picture, its published segment history and its alert events, as
    dicts of the records' fields (what :func:`railgrip.fleet.score.score` takes)."""
    pic = NetworkPicture({r.id: r.length_m for r in sc.routes}, **settings)
    history, alerts = [], []
    for o in obs:
        for m in pic.observe(o):
            (history if isinstance(m, NetworkSegment) else alerts).append(dataclasses.asdict(m))
    return pic, history, alerts


def one_patch(speed=30.0, direction=1, a=1000.0, b=1200.0, level="low", extra=""):
    return loads(f"""
duration_s = 400
[[route]]
id = "r"
length_m = 3000
[[patch]]
route = "r"
from_m = {a}
to_m = {b}
level = "{level}"
{extra}
[[train]]
id = "t1"
route = "r"
direction = {direction}
speed_mps = {speed}
""")


def reported_ends(pic: NetworkPicture, route: str, a: float, b: float):
    """Outer ends of the low/vlow segments within 100 m of [a, b] (None if there are none)."""
    bad = [
        s
        for s in pic.segments(route)
        if s.adhesion_class in ("low", "vlow") and s.to_m > a - 100 and s.from_m < b + 100
    ]
    if not bad:
        return None
    return min(s.from_m for s in bad), max(s.to_m for s in bad)


def classes(pic: NetworkPicture, route: str) -> list[str]:
    """The class of every segment of ``route`` ("unknown" where never observed)."""
    out = ["unknown"] * pic.n_segments(route)
    for s in pic.segments(route):
        out[s.segment] = s.adhesion_class
    return out


# --------------------------------------------------------------------------------------
# helpers and validation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "mu, band",
    [
        (0.4, ">=0.15"),
        (0.15, ">=0.15"),
        (0.1499, "0.10-0.15"),
        (0.10, "0.10-0.15"),
        (0.09, "0.08-0.10"),
        (0.08, "0.08-0.10"),
        (0.06, "0.05-0.08"),
        (0.05, "0.05-0.08"),
        (0.04, "0.03-0.05"),
        (0.0301, "0.03-0.05"),
        (0.03, "<=0.03"),
        (0.0, "<=0.03"),
        (None, "unknown"),
        (math.nan, "unknown"),
    ],
)
def test_mu_band(mu, band):
    assert mu_band(mu) == band


def _obs(train="a", route="r", a=0.0, b=150.0, t=0.0, cls="low", mu=0.06, q=0.8):
    return estimate(train, route, a, b, t, cls, mu, q)


def test_unknown_route_and_span_outside_route_are_rejected():
    pic = NetworkPicture({"r": 3000.0})
    with pytest.raises(ObservationError) as err:
        pic.observe(_obs(route="nowhere"))
    assert err.value.reason == "unknown_route" and "nowhere" in str(err.value)
    assert isinstance(err.value, MessageError)
    with pytest.raises(ObservationError) as err:
        pic.observe(_obs(a=3001.0, b=3150.0))
    assert err.value.reason == "outside_route"
    with pytest.raises(ObservationError):
        pic.observe(_obs(a=-200.0, b=-50.0))
    assert pic.stats["observations"] == 0
    # overlapping the end: clipped; the core (2955..3005) is cut at 3000, only segment 59
    out = pic.observe(_obs(a=2900.0, b=3060.0))
    touched = pic.segments("r")
    assert [s.segment for s in touched] == [59] and touched[0].n_passes == 1
    assert segments_of(out) == touched  # published: its first pass
    assert pic.segment("r", 59).to_m == 3000.0
    assert pic.segment("r", 58) is None  # never observed
    assert pic.n_segments("r") == 60


def test_config_validated_and_exclusive():
    with pytest.raises(ValueError, match="recency"):
        FusionConfig(recency=0.0)
    with pytest.raises(ValueError, match="alert_gap_m"):
        FusionConfig(alert_gap_m=-1.0)
    with pytest.raises(ValueError, match="either config"):
        NetworkPicture({"r": 1000.0}, config=FusionConfig(), tau_s=10.0)
    with pytest.raises(ConfigError):
        NetworkPicture({})
    with pytest.raises(ConfigError, match="key-safe"):
        NetworkPicture({"a/b": 1000.0})
    with pytest.raises(ConfigError, match="fleet"):
        NetworkPicture({"r": 1000.0}, fleet="")
    pic = NetworkPicture({"r": 1020.0})
    assert pic.n_segments("r") == 21 and pic.bounds("r", 20) == (1000.0, 1020.0)


def test_unknown_observations_are_counted_and_ignored():
    pic = NetworkPicture({"r": 3000.0})
    for i in range(20):
        o = _obs(a=400.0 + 3 * i, b=550.0 + 3 * i, t=0.1 * i, cls="unknown", mu=None, q=0.0)
        assert pic.observe(o) == []
    assert pic.stats["unknown"] == 20 and pic.stats["informative"] == 0
    assert pic.segments("r") == []


def test_records_carry_the_fleet_and_a_seq_per_key():
    pic = NetworkPicture({"r": 3000.0, "q": 1000.0}, fleet="north-fleet")
    seen: dict[tuple, int] = {}
    for i, m in enumerate(np.arange(400.0, 900.0, 2.5)):
        for route in ("r", "q"):
            for rec in pic.observe(_obs(route=route, a=m - 75, b=m + 75, t=0.1 * i, q=0.9)):
                key = (rec.route, rec.segment) if isinstance(rec, NetworkSegment) else rec.route
                assert rec.fleet == "north-fleet" and rec.seq == seen.get(key, 0)
                seen[key] = rec.seq + 1
    assert {k for k in seen if isinstance(k, str)} == {"r", "q"}  # alerts on both routes
    # a query gives the last seq published on the segment's key
    assert all(s.seq == seen[(s.route, s.segment)] - 1 for s in pic.segments())


# --------------------------------------------------------------------------------------
# the fusion rule, by hand
# --------------------------------------------------------------------------------------


def sweep(pic, train, t0, cls, mu, q=0.8, seg=(500.0, 550.0), step=2.5):
    """Midpoints from seg[0]-25 to seg[1]+25 (the whole zone of a 50 m core): coverage 1."""
    mids = np.arange(seg[0] - 25.0, seg[1] + 25.0 + 1e-9, step)
    for i, m in enumerate(mids):
        pic.observe(_obs(train, a=m - 75.0, b=m + 75.0, t=t0 + 0.1 * i, cls=cls, mu=mu, q=q))
    return t0 + 0.1 * (mids.size - 1)


def test_single_full_pass_gives_its_class_mu_and_confidence():
    pic = NetworkPicture({"r": 3000.0})
    t = sweep(pic, "a", 0.0, "low", 0.06, q=0.8)
    s = pic.segment("r", 10)
    assert s.adhesion_class == "low"
    assert s.mu_estimate == pytest.approx(0.06, abs=1e-12)
    assert s.confidence == pytest.approx(0.8, abs=1e-9)  # share 1 * q 0.8 * coverage 1
    # the last observation (midpoint 575 m, core 550..600 m) no longer touches the segment
    assert (s.n_passes, s.trains, s.last_update_s) == (1, ["a"], pytest.approx(t - 0.1))


def test_newer_pass_dominates_with_the_documented_weights():
    tau = 900.0
    pic = NetworkPicture({"r": 3000.0}, tau_s=tau)
    t_end_a = sweep(pic, "a", 0.0, "low", 0.06, q=0.8)
    t_end_b = sweep(pic, "b", 300.0, "good", 0.4, q=0.6)
    s = pic.segment("r", 10)
    e = 0.25 * math.exp(-(t_end_b - t_end_a) / tau)  # older pass: rho * age factor
    share_good = 0.6 / (0.6 + e * 0.8)
    q_mean = (0.6 + e * 0.8) / (1.0 + e)
    assert s.adhesion_class == "good"
    assert s.confidence == pytest.approx(share_good * q_mean * 1.0, rel=1e-9)
    assert s.mu_estimate == pytest.approx((0.6 * 0.4 + e * 0.8 * 0.06) / (0.6 + e * 0.8), rel=1e-9)
    assert (s.n_passes, s.trains) == (2, ["a", "b"])


def test_same_train_after_a_gap_is_a_new_pass():
    pic = NetworkPicture({"r": 3000.0}, pass_gap_s=30.0)
    sweep(pic, "a", 0.0, "good", 0.4)
    assert pic.segment("r", 10).n_passes == 1
    sweep(pic, "a", 10.0, "good", 0.4)  # 10 s later: the same pass
    assert pic.segment("r", 10).n_passes == 1
    sweep(pic, "a", 100.0, "good", 0.4)
    assert pic.segment("r", 10).n_passes == 2 and pic.segment("r", 10).trains == ["a"]


def test_passes_are_capped_but_counted():
    pic = NetworkPicture({"r": 3000.0}, max_passes=3)
    for i in range(5):
        sweep(pic, f"t{i}", 100.0 * i, "good", 0.4)
    s = pic.segment("r", 10)
    assert s.n_passes == 5 and s.trains == [f"t{i}" for i in range(5)]
    assert len(snapshot.to_dict(pic)["segments"]["r"]["10"]["passes"]) == 3


def test_ordinal_vote_low_and_vlow_together_beat_good():
    # 40 % good, 30 % low, 30 % vlow at equal confidence: low and vlow together win
    pic = NetworkPicture({"r": 3000.0})
    mids = np.arange(475.0, 575.0 + 1e-9, 2.5)
    kinds = ["good", "good", "good", "good", "low", "low", "low", "vlow", "vlow", "vlow"]
    for i, m in enumerate(mids):
        c = kinds[i % 10]
        pic.observe(_obs(a=m - 75, b=m + 75, t=0.1 * i, cls=c, mu=MU[c], q=0.8))
    s = pic.segment("r", 10)
    assert s.adhesion_class in ("low", "vlow")
    assert s.confidence == pytest.approx(0.8 * 0.6, abs=0.05)


@pytest.mark.parametrize("h, during", [(0.1, "low"), (0.0, "good")])
def test_class_hysteresis_holds_the_class_during_a_handover(h, during):
    # old full low pass; a new good pass at coverage 0.65: the bad share is
    # (1 - 0.75 k) / (1 + 0.25 k) = 0.44 (between 0.4 and 0.5)
    pic = NetworkPicture({"r": 3000.0}, class_hysteresis=h)
    sweep(pic, "a", 0.0, "low", 0.06)
    for i, m in enumerate(np.arange(477.5, 510.0 + 1e-9, 2.5)):
        pic.observe(_obs("b", a=m - 75.0, b=m + 75.0, t=100.0 + 0.1 * i, cls="good", mu=0.4))
    assert pic.segment("r", 10).adhesion_class == during
    sweep(pic, "b", 102.0, "good", 0.4)  # the same pass runs through
    assert pic.segment("r", 10).adhesion_class == "good"


def test_a_few_observations_do_not_paint_a_class():
    pic = NetworkPicture({"r": 3000.0})
    for i in range(5):  # midpoints 525..537 inside segment 10: coverage 12/100 < 0.5
        pic.observe(_obs(a=450.0 + 3 * i, b=600.0 + 3 * i, t=0.1 * i))
    s = pic.segment("r", 10)
    assert (s.adhesion_class, s.confidence, s.mu_estimate, s.n_passes) == ("unknown", 0.0, None, 1)


# --------------------------------------------------------------------------------------
# localisation, noise, lag, clearing on synthetic fleets
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("speed", [20.0, 30.0, 40.0])
@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("offset", [0.0, 20.0])
def test_perfect_windowed_detector_localises_ends_within_half_a_segment(speed, direction, offset):
    a, b = 1000.0 + offset, 1200.0 + offset
    sc = one_patch(speed, direction, a, b)
    pic, _, _ = run_picture(sc, fleet_stream(sc))
    ends = reported_ends(pic, "r", a, b)
    assert ends is not None
    assert abs(ends[0] - a) <= 25.0 and abs(ends[1] - b) <= 25.0
    if offset == 0.0:  # ends on segment boundaries: exact
        assert ends == (a, b)
    for s in pic.segments("r", 1075.0, 1125.0):
        assert s.adhesion_class == "low" and s.confidence >= 0.6


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_noisy_detector_still_localises_and_paints_nothing_spurious(seed):
    sc = one_patch(30.0, 1, 1000.0, 1200.0)
    obs = fleet_stream(sc, flip=0.1, seed=seed)
    pic, history, _ = run_picture(sc, obs)
    assert reported_ends(pic, "r", 1000.0, 1200.0) == (1000.0, 1200.0)
    spurious = [
        h
        for h in history
        if h["adhesion_class"] in ("low", "vlow") and (h["to_m"] <= 950.0 or h["from_m"] >= 1250.0)
    ]
    assert spurious == []


def test_lagging_detector_shifts_the_picture_downstream():
    # a 1 s lag at 40 m/s: reports 40 m late along the direction of travel
    sc = one_patch(40.0, 1, 1000.0, 1200.0)
    pic, _, _ = run_picture(sc, fleet_stream(sc, lag_s=1.0))
    lo, hi = reported_ends(pic, "r", 1000.0, 1200.0)
    assert 0.0 < lo - 1000.0 <= 50.0 and 0.0 < hi - 1200.0 <= 50.0
    sc = one_patch(40.0, -1, 1000.0, 1200.0)
    pic, _, _ = run_picture(sc, fleet_stream(sc, lag_s=1.0))
    lo, hi = reported_ends(pic, "r", 1000.0, 1200.0)
    assert -50.0 <= lo - 1000.0 < 0.0 and -50.0 <= hi - 1200.0 < 0.0


def clearing_scenario() -> Scenario:
    # three trains over an active patch, it clears at 250 s, one more train at 290 s
    trains = "".join(
        f'[[train]]\nid = "t{i}"\nroute = "r"\ndepart_s = {d}\nspeed_mps = 30\n'
        for i, d in enumerate([0, 80, 160, 260])
    )
    return loads(f"""
duration_s = 400
[[route]]
id = "r"
length_m = 3000
[[patch]]
route = "r"
from_m = 1000
to_m = 1200
level = "vlow"
t_to_s = 250
{trains}""")


def test_cleared_patch_clears_after_one_pass_with_one_alert_raised_and_cleared_once():
    sc = clearing_scenario()
    pic = NetworkPicture({"r": 3000.0})
    events: list[Alert] = []
    state_at = {}
    for o in fleet_stream(sc):
        events += alerts_of(pic.observe(o, wall_ns=o.t_ns + 5))
        for tag, t in (("before", 250.0), ("after", 330.0)):
            if tag not in state_at and o.t_ns / 1e9 >= t:
                state_at[tag] = classes(pic, "r")[20:24]
                if tag == "before":
                    (active,) = pic.active_alerts("r")
                    assert (active.from_m, active.to_m, active.severity) == (1000.0, 1200.0, "vlow")
                    assert active.trains == ["t0", "t1", "t2"] and active.n_passes == 3
    assert state_at["before"] == ["vlow"] * 4
    # t3 reaches the patch end at 260 + 1150/30 = 298 s: by 330 s it has cleared the picture
    assert state_at["after"] == ["good"] * 4
    # one alert: raised during the first pass (t0 crosses the patch at 32-39 s), growing
    # segment by segment, updated as each later train passes, cleared once by t3
    assert {e.alert_id for e in events} == {"r:1"}
    assert [e.kind for e in events].count("raised") == 1 and events[0].kind == "raised"
    assert [e.kind for e in events].count("cleared") == 1 and events[-1].kind == "cleared"
    grown = [tuple(e.segments) for e in events if e.t_s < 60.0]
    assert grown == [(20,), (20, 21), (20, 21, 22), (20, 21, 22, 23)]
    assert events[3].from_m == 1000.0 and events[3].to_m == 1200.0
    assert all(e.severity == "vlow" and e.raised_s == events[0].t_s for e in events)
    assert all(e.confidence >= 0.6 for e in events[:-1])
    # then each later train: an update when it begins its pass, another when that pass
    # reports very low (t1, t2); t3 (the patch has cleared) shrinks it segment by segment
    whole, t012 = [20, 21, 22, 23], ["t0", "t1", "t2"]
    assert [(e.segments, e.trains, e.n_passes) for e in events[4:]] == [
        (whole, ["t0"], 1),
        (whole, ["t0", "t1"], 2),
        (whole, ["t0", "t1"], 2),
        (whole, t012, 3),
        (whole, t012, 3),
        ([21, 22, 23], t012, 3),
        ([22, 23], t012, 3),
        ([23], t012, 3),
        ([23], t012, 3),
    ]
    assert [e.kind for e in events[4:]] == ["updated"] * 8 + ["cleared"]
    # the last pass: the time of the estimate that began or reported it (t1 80 s after t0,
    # t2 160 s, t3 260 s), kept when the region shrinks away from t3's newest estimates
    last = [e.last_pass_s for e in events[4:]]
    assert last[:5] == [e.t_s for e in events[4:9]] and last[5:] == [last[4]] * 4
    assert [round(x - events[0].last_pass_s) for x in (last[0], last[2], last[4])] == [78, 158, 258]
    assert 290.0 < events[-1].t_s < 310.0 and events[-1].segments == [23]
    assert events[-1].wall_ns == round(events[-1].t_s * 1e9) + 5  # the wall clock given
    assert events[0].raised_wall_ns == events[0].wall_ns
    assert pic.active_alerts() == []
    s = pic.segment("r", 21)
    assert s.n_passes == 4 and s.trains == ["t0", "t1", "t2", "t3"]


def test_observe_reports_every_class_change():
    sc = one_patch(30.0, 1, 1000.0, 1200.0)
    obs = fleet_stream(sc, flip=0.1, seed=7)[::3]
    pic = NetworkPicture({"r": 3000.0})
    before = classes(pic, "r")
    n_changes = 0
    for o in obs:
        changed = {m.segment for m in segments_of(pic.observe(o))}
        after = classes(pic, "r")
        diff = {k for k, (x, y) in enumerate(zip(before, after, strict=True)) if x != y}
        assert diff <= changed
        n_changes += len(diff)
        before = after
    assert n_changes >= 8  # unknown -> good/low along the whole run at least


# --------------------------------------------------------------------------------------
# snapshot
# --------------------------------------------------------------------------------------


def unnumbered(records: list) -> list:
    """The records with seq 0 (a restored picture numbers its streams from 0 again)."""
    return [dataclasses.replace(m, seq=0) for m in records]


def test_snapshot_round_trip_continues_identically():
    sc = clearing_scenario()
    obs = fleet_stream(sc, flip=0.05, seed=3)
    cut = len(obs) // 2
    pic = NetworkPicture({"r": 3000.0}, tau_s=600.0, fleet="f")
    for o in obs[:cut]:
        pic.observe(o)
    assert pic.active_alerts()  # an alert open across the restart
    text = json.dumps(snapshot.to_dict(pic), allow_nan=False)
    twin = snapshot.from_dict(json.loads(text), fleet="f")
    assert snapshot.to_dict(twin) == snapshot.to_dict(pic)
    assert twin.config == pic.config and twin.fleet == "f"
    n_events = 0
    for o in obs[cut:]:
        a, b = pic.observe(o), twin.observe(o)
        # the same records but for seq, which a restored picture counts from 0 again
        assert unnumbered(a) == unnumbered(b)
        n_events += len(alerts_of(a))
    assert n_events >= 3
    assert unnumbered(twin.segments()) == unnumbered(pic.segments())
    assert snapshot.to_dict(twin) == snapshot.to_dict(pic)


def test_snapshot_of_whole_window_config_and_bad_snapshots():
    pic = NetworkPicture({"r": 3000.0}, core_m=math.inf)
    sweep(pic, "a", 0.0, "low", 0.06)
    twin = snapshot.from_dict(json.loads(json.dumps(snapshot.to_dict(pic), allow_nan=False)))
    assert twin.config.core_m == math.inf
    assert unnumbered(twin.segments()) == unnumbered(pic.segments())
    assert unnumbered(twin.active_alerts()) == unnumbered(pic.active_alerts())
    assert len(pic.active_alerts()) == 1
    with pytest.raises(ConfigError, match="not a network picture snapshot"):
        snapshot.from_dict({"format": "something/1"})
    damaged = snapshot.to_dict(pic)
    del damaged["segments"]["r"]["10"]["passes"]
    with pytest.raises(ConfigError, match="damaged"):
        snapshot.from_dict(damaged)
    orphan = snapshot.to_dict(pic)  # an alerting segment no alert holds
    orphan["alerts"]["r"]["active"] = []
    with pytest.raises(ConfigError, match="damaged"):
        snapshot.from_dict(orphan)
    elsewhere = snapshot.to_dict(pic)
    elsewhere["alerts"]["nowhere"] = elsewhere["alerts"]["r"]
    with pytest.raises(ConfigError, match="damaged"):
        snapshot.from_dict(elsewhere)


def test_a_snapshot_of_the_older_format_restores_with_no_doubt_counted():
    sc = clearing_scenario()
    obs = fleet_stream(sc, flip=0.05, seed=3)
    pic = NetworkPicture({"r": 3000.0}, tau_s=600.0, fleet="f")
    for o in obs[: len(obs) // 2]:
        pic.observe(o)
    now = snapshot.to_dict(pic)
    older = json.loads(json.dumps(now))
    older["format"] = snapshot.OLDER_FORMAT
    for segs in older["segments"].values():
        for sd in segs.values():
            sd["passes"] = [v[:-1] for v in sd["passes"]]  # no u
    twin = snapshot.to_dict(snapshot.from_dict(older, fleet="f"))
    for segs in now["segments"].values():
        for sd in segs.values():
            sd["passes"] = [[*v[:-1], 0] for v in sd["passes"]]
    assert twin == now
    with pytest.raises(ConfigError, match="damaged"):
        snapshot.from_dict({**older, "segments": None})


def test_to_json_is_the_snapshot_text_while_the_picture_changes():
    """to_json re-encodes only what changed, and is json.dumps(to_dict()) at every point:
    while segments change and alerts come and go, after unknown observations (only stats
    change), and after a restore."""
    sc = clearing_scenario()
    obs = fleet_stream(sc, flip=0.05, seed=5)
    odd = "x.Y:z+9_-" * 14  # every kind of id character, 126 of them, never observed
    pic = NetworkPicture({"r": 3000.0, odd: 500.0})

    def text(p):
        return json.dumps(snapshot.to_dict(p), separators=(",", ":"), allow_nan=False)

    assert snapshot.to_json(pic) == text(pic)
    emitted = 0
    for i, o in enumerate(obs):
        emitted += len(alerts_of(pic.observe(o)))
        if i % 97 == 0:
            assert snapshot.to_json(pic) == text(pic)
    assert emitted >= 6
    assert snapshot.to_json(pic) == text(pic)
    assert snapshot.to_json(pic) == text(pic)  # unchanged: the same text again
    pic.observe(_obs("u", a=100.0, b=200.0, t=999.0, cls="unknown", mu=None, q=0.0))
    assert snapshot.to_json(pic) == text(pic) and '"unknown":1' in snapshot.to_json(pic)
    twin = snapshot.from_dict(json.loads(snapshot.to_json(pic)))
    assert snapshot.to_json(twin) == snapshot.to_json(pic)
    for o in obs[:200]:  # both continue identically (the old times: passes of their own)
        twin.observe(o)
        pic.observe(o)
    assert snapshot.to_json(twin) == snapshot.to_json(pic) == text(pic)


# --------------------------------------------------------------------------------------
# cost
# --------------------------------------------------------------------------------------


def test_min_bad_confidence_keeps_a_segment_out_of_low_on_weak_evidence():
    """OPERATIONAL_FUSION's rule: a segment turns bad only with fused confidence >= 0.7."""
    from railgrip.fleet.network import OPERATIONAL_FUSION

    def feed(pic, conf):
        for k in range(60):  # one train sweeping 0..300 m, windows 150 m long, all "low"
            x = 2.0 * k
            pic.observe(_obs("t", a=x, b=x + 150.0, t=0.1 * k, cls="low", mu=0.05, q=conf))
        return pic.segment("r", 2)

    weak = feed(NetworkPicture({"r": 1000.0}, config=OPERATIONAL_FUSION), 0.65)
    strong = feed(NetworkPicture({"r": 1000.0}, config=OPERATIONAL_FUSION), 0.95)
    plain = feed(NetworkPicture({"r": 1000.0}, config=FusionConfig()), 0.65)
    assert strong.adhesion_class == "low" and strong.confidence >= 0.7
    assert plain.adhesion_class == "low"  # the default has no such floor
    assert weak.adhesion_class != "low" and weak.adhesion_class != "vlow"


def _doubtful_pass(bad: dict[float, str]) -> list[AdhesionEstimate]:
    """Train "a" classes 0..600 m good, then 100 s later train "b" runs the same windows
    (105 m, every 0.5 s at 21 m/s, newest end at x) and classes the windows ending at the
    keys of ``bad`` as their values, every other one unknown (the shape of the soak's false
    alarms, docs/NOTES.md "Fleet picture in service")."""
    out = []
    for k in range(10, 58):
        x = 10.5 * k
        out.append(_obs("a", a=x - 105.0, b=x, t=0.5 * k, cls="good", mu=0.4, q=1.0))
    for k in range(10, 58):
        x = 10.5 * k
        cls = bad.get(x, "unknown")
        q, mu = (0.0, None) if cls == "unknown" else (1.0, MU[cls])
        out.append(_obs("b", a=x - 105.0, b=x, t=100.0 + 0.5 * k, cls=cls, mu=mu, q=q))
    return out


def _shown_bad(pic, stream) -> set[int]:
    """The segments ever published low / vlow while ``stream`` is fed into ``pic``."""
    bad = set()
    for e in stream:
        for m in segments_of(pic.observe(e)):
            if m.adhesion_class in ("low", "vlow"):
                bad.add(m.segment)
    return bad


def test_a_pass_of_unknown_windows_does_not_overrule_an_older_good_pass():
    """Doubt hands nothing over: a pass whose windows over a segment were mostly unknown,
    with two very low ones 1 s apart, leaves the older pass's good standing; the same two
    windows without the unknown one between them (or with it very low too: a patch that
    appeared) overrule it (bad share 1 / (1 + recency) = 0.8 > 0.75)."""
    from railgrip.fleet.network import operational_picture

    two = {430.5: "vlow", 409.5: "vlow"}  # 420.0 between them unknown
    doubtful = _doubtful_pass(two)
    assert _shown_bad(operational_picture({"r": 1000.0}), doubtful) == set()
    no_doubt = [e for e in doubtful if e.adhesion_class != "unknown" or e.train == "a"]
    assert {19, 20} <= _shown_bad(operational_picture({"r": 1000.0}), no_doubt)
    appeared = _doubtful_pass({**two, 420.0: "vlow"})
    assert {19, 20} <= _shown_bad(operational_picture({"r": 1000.0}), appeared)
    # the doubt is part of the snapshot: a restored picture goes on the same way
    pic = operational_picture({"r": 1000.0})
    i = next(i for i, e in enumerate(doubtful) if e.train == "b" and e.to_m == 420.0)
    _shown_bad(pic, doubtful[: i + 1])
    again = snapshot.from_dict(json.loads(snapshot.to_json(pic)))
    assert _shown_bad(again, doubtful[i + 1 :]) == set()
    assert again.segment("r", 20).adhesion_class == "good"


def _sweep(pic, patches, *, v=30.0, window_m=150.0, x_end=2000.0, t0=0.0, train="a"):
    """One train at ``v`` [m/s] along 0..x_end with windows of ``window_m`` every 0.5 s, a
    detector that says low once 30 % of its window is on a patch, good below 10 %, unknown
    between (the shape of the estimator's answers across a patch end, docs/NOTES.md)."""
    k = 0
    while True:
        b = 0.5 * v * k
        a = b - window_m
        if b > x_end:
            return
        if a >= 0.0:
            on = sum(max(0.0, min(b, q) - max(a, p)) for p, q in patches) / window_m
            cls = "low" if on >= 0.3 else "good" if on <= 0.1 else "unknown"
            q_ = 0.99 if cls != "unknown" else 0.0
            pic.observe(_obs(train, a=a, b=b, t=t0 + 0.5 * k, cls=cls, mu=0.05, q=q_))
        k += 1


def _bad_runs(pic, route="r"):
    """The chainage spans [m] of the runs of low / vlow segments."""
    runs = []
    for s in pic.segments(route):
        if s.adhesion_class in ("low", "vlow"):
            if runs and abs(runs[-1][1] - s.from_m) < 1e-9:
                runs[-1][1] = s.to_m
            else:
                runs.append([s.from_m, s.to_m])
    return [tuple(r) for r in runs]


def test_operational_fusion_places_ends_to_a_chain_and_keeps_close_patches_apart():
    """Chain segments, whole-window attribution and the bad share of OPERATIONAL_FUSION: two
    patches 150 m apart are two regions, each end within 30 m of the truth (the segment, plus
    the detector's tolerance: a good window may hold 15 m of the patch)."""
    from railgrip.fleet.network import CHAIN_M, operational_picture

    patches = [(1000.0, 1100.0), (1250.0, 1400.0)]
    pic = operational_picture({"r": 2000.0})
    assert pic.config.segment_m == CHAIN_M == pytest.approx(66 * 0.3048, abs=1e-12)
    _sweep(pic, patches)
    runs = _bad_runs(pic)
    assert len(runs) == 2, runs
    for (a, b), (p, q) in zip(runs, patches, strict=True):
        assert abs(a - p) <= 30.0 and abs(b - q) <= 30.0, (runs, patches)
    # a second train the other way keeps them apart
    _sweep(pic, patches, v=22.0, t0=100.0, train="b")
    assert len(_bad_runs(pic)) == 2
    # what a bad share of one half would give: the ends spread by the good windows' tolerance
    half = operational_picture({"r": 2000.0})
    half.config = dataclasses.replace(half.config, bad_share=0.5)
    _sweep(half, patches)
    (a0, b0), (a1, b1) = runs
    spread = _bad_runs(half)
    assert spread[0][0] <= a0 and spread[-1][1] >= b1
