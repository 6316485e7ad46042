"""Network fusion (railgrip.fleet.network) on synthetic windowed-detector streams.

The generator below plays the per-train pipeline: every 0.1 s a train reports on the last
``window_s`` of its running (sampled at 50 points), "low"/"vlow" once more than half of those
points were on an active low patch (at the time each point was run over), "good" otherwise.
Variants: random misclassification (``flip``) and a detector that reports late (``lag_s``).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from railgrip.errors import ConfigError, MessageError
from railgrip.fleet.network import (
    FusionConfig,
    NetworkPicture,
    Observation,
    ObservationError,
    mu_band,
)
from railgrip.fleet.scenario import Scenario, Train, loads

MU = {"good": 0.4, "low": 0.06, "vlow": 0.03}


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
) -> list[Observation]:
    """Observations of one train by an ideal windowed detector (see the module docstring).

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
        out.append(Observation(train.id, train.route, float(lo[i]), float(hi[i]), float(t[i]),
                               cls, MU[cls], q))  # fmt: skip
    return out


def fleet_stream(sc: Scenario, **kw) -> list[Observation]:
    """Every train's observations, merged in time order (train order breaks ties)."""
    obs = []
    seed = kw.pop("seed", 0)
    for i, tr in enumerate(sc.trains):
        obs += windowed_stream(tr, sc.patches, seed=seed + i, **kw)
    obs.sort(key=lambda o: o.t_s)
    return obs


def run_picture(sc: Scenario, obs: list[Observation], **settings):
    """Feed ``obs``; the picture and its published history (NetworkSegment-like dicts)."""
    pic = NetworkPicture({r.id: r.length_m for r in sc.routes}, **settings)
    history = []
    for o in obs:
        for k in pic.observe(o):
            d = pic.segment(o.route, k).to_dict()
            d["t_s"] = d["last_update_s"]
            history.append(d)
    return pic, history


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
    bad = [s for s in pic.segments(route) if s.adhesion_class in ("low", "vlow")
           and s.to_m > a - 100 and s.from_m < b + 100]  # fmt: skip
    if not bad:
        return None
    return min(s.from_m for s in bad), max(s.to_m for s in bad)


# --------------------------------------------------------------------------------------
# helpers and validation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "mu, band",
    [(0.4, ">=0.15"), (0.15, ">=0.15"), (0.1499, "0.10-0.15"), (0.10, "0.10-0.15"),
     (0.09, "0.08-0.10"), (0.08, "0.08-0.10"), (0.06, "0.05-0.08"), (0.05, "0.05-0.08"),
     (0.04, "0.03-0.05"), (0.0301, "0.03-0.05"), (0.03, "<=0.03"), (0.0, "<=0.03"),
     (None, "unknown"), (math.nan, "unknown")],
)  # fmt: skip
def test_mu_band(mu, band):
    assert mu_band(mu) == band


@pytest.mark.parametrize(
    "kw, what",
    [(dict(from_m=10.0, to_m=5.0), "from_m"), (dict(adhesion_class="wet"), "adhesion_class"),
     (dict(confidence=1.5), "confidence"), (dict(t_s=math.nan), "t_s"),
     (dict(mu_estimate=-0.1), "mu_estimate"), (dict(train=""), "train"),
     (dict(from_m=-math.inf), "from_m"), (dict(to_m=math.inf), "to_m"),
     (dict(to_m=math.nan), "to_m"), (dict(t_s=-math.inf), "t_s"),
     (dict(confidence=math.nan), "confidence"), (dict(confidence=-0.01), "confidence"),
     (dict(mu_estimate=math.nan), "mu_estimate"), (dict(mu_estimate=math.inf), "mu_estimate"),
     (dict(route=""), "route"), (dict(train=7), "train"), (dict(mu_estimate="0.1"), "mu_estimate"),
     (dict(confidence=True), "confidence")],
)  # fmt: skip
def test_observation_validated(kw, what):
    base = dict(train="a", route="r", from_m=0.0, to_m=100.0, t_s=1.0, adhesion_class="low",
                mu_estimate=0.05, confidence=0.5)  # fmt: skip
    with pytest.raises(ObservationError) as err:
        Observation(**{**base, **kw})
    assert err.value.reason == "invalid_observation"
    assert what in str(err.value)
    assert isinstance(err.value, MessageError)


@pytest.mark.parametrize(
    "kw",
    [{}, dict(from_m=100.0), dict(from_m=-0.0, t_s=0), dict(confidence=1), dict(mu_estimate=None),
     dict(mu_estimate=0), dict(from_m=np.float64(3.0), confidence=np.float64(0.25)),
     dict(adhesion_class="unknown", mu_estimate=None, confidence=0.0)],
)  # fmt: skip
def test_observation_accepts_floats_ints_and_numpy_floats(kw):
    base = dict(train="a", route="r", from_m=0.0, to_m=100.0, t_s=1.0, adhesion_class="low",
                mu_estimate=0.05, confidence=0.5)  # fmt: skip
    o = Observation(**{**base, **kw})
    assert (o.from_m, o.confidence) == ({**base, **kw}["from_m"], {**base, **kw}["confidence"])


def _obs(train="a", route="r", a=0.0, b=150.0, t=0.0, cls="low", mu=0.06, q=0.8):
    return Observation(train, route, a, b, t, cls, mu, q)


def test_unknown_route_and_span_outside_route_are_rejected():
    pic = NetworkPicture({"r": 3000.0})
    with pytest.raises(ObservationError) as err:
        pic.observe(_obs(route="nowhere"))
    assert err.value.reason == "unknown_route" and "nowhere" in str(err.value)
    with pytest.raises(ObservationError) as err:
        pic.observe(_obs(a=3001.0, b=3150.0))
    assert err.value.reason == "outside_route"
    with pytest.raises(ObservationError):
        pic.observe(_obs(a=-200.0, b=-50.0))
    assert pic.stats["observations"] == 0
    # overlapping the end: clipped; the core (2955..3005) is cut at 3000, only segment 59
    pic.observe(_obs(a=2900.0, b=3060.0))
    touched = pic.segments("r", include_unknown=False)
    assert [s.segment for s in touched] == [59] and touched[0].n_passes == 1
    assert pic.segment("r", 59).to_m == 3000.0
    assert pic.n_segments("r") == 60


def test_config_validated_and_exclusive():
    with pytest.raises(ValueError, match="recency"):
        FusionConfig(recency=0.0)
    with pytest.raises(ValueError, match="either config"):
        NetworkPicture({"r": 1000.0}, config=FusionConfig(), tau_s=10.0)
    with pytest.raises(ConfigError):
        NetworkPicture({})
    last = NetworkPicture({"r": 1020.0}).segments("r")[-1]
    assert (last.segment, last.from_m, last.to_m) == (20, 1000.0, 1020.0)


def test_unknown_observations_are_counted_and_ignored():
    pic = NetworkPicture({"r": 3000.0})
    for i in range(20):
        assert pic.observe(_obs(a=400.0 + 3 * i, b=550.0 + 3 * i, t=0.1 * i, cls="unknown",
                                mu=None, q=0.0)) == []  # fmt: skip
    assert pic.stats["unknown"] == 20 and pic.stats["informative"] == 0
    assert pic.segments("r", include_unknown=False) == []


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
    assert (s.n_passes, s.trains, s.last_update_s) == (1, ("a",), pytest.approx(t - 0.1))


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
    assert (s.n_passes, s.trains) == (2, ("a", "b"))


def test_same_train_after_a_gap_is_a_new_pass():
    pic = NetworkPicture({"r": 3000.0}, pass_gap_s=30.0)
    sweep(pic, "a", 0.0, "good", 0.4)
    assert pic.segment("r", 10).n_passes == 1
    sweep(pic, "a", 10.0, "good", 0.4)  # 10 s later: the same pass
    assert pic.segment("r", 10).n_passes == 1
    sweep(pic, "a", 100.0, "good", 0.4)
    assert pic.segment("r", 10).n_passes == 2 and pic.segment("r", 10).trains == ("a",)


def test_passes_are_capped_but_counted():
    pic = NetworkPicture({"r": 3000.0}, max_passes=3)
    for i in range(5):
        sweep(pic, f"t{i}", 100.0 * i, "good", 0.4)
    s = pic.segment("r", 10)
    assert s.n_passes == 5 and s.trains == tuple(f"t{i}" for i in range(5))
    assert len(pic.to_dict()["segments"]["r"]["10"]["passes"]) == 3


def test_ordinal_vote_low_and_vlow_together_beat_good():
    # 40 % good, 30 % low, 30 % vlow at equal confidence: low and vlow together win
    pic = NetworkPicture({"r": 3000.0})
    mids = np.arange(475.0, 575.0 + 1e-9, 2.5)
    classes = ["good", "good", "good", "good", "low", "low", "low", "vlow", "vlow", "vlow"]
    for i, m in enumerate(mids):
        c = classes[i % 10]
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
    pic, _ = run_picture(sc, fleet_stream(sc))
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
    pic, history = run_picture(sc, obs)
    assert reported_ends(pic, "r", 1000.0, 1200.0) == (1000.0, 1200.0)
    spurious = [h for h in history if h["class"] in ("low", "vlow")
                and (h["to_m"] <= 950.0 or h["from_m"] >= 1250.0)]  # fmt: skip
    assert spurious == []


def test_lagging_detector_shifts_the_picture_downstream():
    # a 1 s lag at 40 m/s: reports 40 m late along the direction of travel
    sc = one_patch(40.0, 1, 1000.0, 1200.0)
    pic, _ = run_picture(sc, fleet_stream(sc, lag_s=1.0))
    lo, hi = reported_ends(pic, "r", 1000.0, 1200.0)
    assert 0.0 < lo - 1000.0 <= 50.0 and 0.0 < hi - 1200.0 <= 50.0
    sc = one_patch(40.0, -1, 1000.0, 1200.0)
    pic, _ = run_picture(sc, fleet_stream(sc, lag_s=1.0))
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


def test_cleared_patch_clears_after_one_pass_and_alerts_raise_and_clear_once():
    sc = clearing_scenario()
    obs = fleet_stream(sc)
    pic = NetworkPicture({"r": 3000.0})
    events = []
    state_at = {}
    for o in obs:
        pic.observe(o)
        events += pic.pop_alerts()
        for tag, t in (("before", 250.0), ("after", 330.0)):
            if tag not in state_at and o.t_s >= t:
                state_at[tag] = [s.adhesion_class for s in pic.segments("r", 1000.0, 1200.0)]
                if tag == "before":
                    active = pic.active_alerts("r")
                    assert [(e.from_m, e.to_m, e.adhesion_class) for e in active] == [
                        (1000.0, 1200.0, "vlow")
                    ]
    assert state_at["before"] == ["vlow"] * 4
    # t3 reaches the patch end at 260 + 1150/30 = 298 s: by 330 s it has cleared the picture
    assert state_at["after"] == ["good"] * 4
    patch_segs = {20, 21, 22, 23}
    raised = [e for e in events if e.kind == "raised"]
    cleared = [e for e in events if e.kind == "cleared"]
    # raised only during the first pass (t0 crosses the patch at 32-39 s), the region
    # growing segment by segment; later low passes raise nothing
    assert all(e.t_s < 60.0 for e in raised)
    assert [e.segments for e in raised] == [(20,), (20, 21), (20, 21, 22), (20, 21, 22, 23)]
    assert raised[-1].from_m == 1000.0 and raised[-1].to_m == 1200.0
    assert all(e.adhesion_class == "vlow" and e.confidence >= 0.6 for e in raised)
    # cleared once each, by t3 only
    assert sorted(k for e in cleared for k in e.segments) == sorted(patch_segs)
    assert all(290.0 < e.t_s < 310.0 for e in cleared)
    assert pic.active_alerts() == []
    assert pic.alerts() == events
    s = pic.segment("r", 21)
    assert s.n_passes == 4 and s.trains == ("t0", "t1", "t2", "t3")


def test_observe_reports_every_class_change():
    sc = one_patch(30.0, 1, 1000.0, 1200.0)
    obs = fleet_stream(sc, flip=0.1, seed=7)[::3]
    pic = NetworkPicture({"r": 3000.0})
    before = [s.adhesion_class for s in pic.segments("r")]
    n_changes = 0
    for o in obs:
        changed = set(pic.observe(o))
        after = [s.adhesion_class for s in pic.segments("r")]
        diff = {k for k, (x, y) in enumerate(zip(before, after, strict=True)) if x != y}
        assert diff <= changed
        n_changes += len(diff)
        before = after
    assert n_changes >= 8  # unknown -> good/low along the whole run at least


# --------------------------------------------------------------------------------------
# snapshot
# --------------------------------------------------------------------------------------


def test_snapshot_round_trip_continues_identically():
    sc = clearing_scenario()
    obs = fleet_stream(sc, flip=0.05, seed=3)
    cut = len(obs) // 2
    pic = NetworkPicture({"r": 3000.0}, tau_s=600.0)
    for o in obs[:cut]:
        pic.observe(o)
    pic.pop_alerts()
    pic.observe(obs[cut])  # leave something pending
    text = json.dumps(pic.to_dict(), allow_nan=False)
    twin = NetworkPicture.from_dict(json.loads(text))
    assert twin.to_dict() == pic.to_dict()
    assert twin.config == pic.config
    assert twin.pop_alerts() == pic.pop_alerts()
    for o in obs[cut + 1 :]:
        assert twin.observe(o) == pic.observe(o)
        assert twin.pop_alerts() == pic.pop_alerts()
    assert twin.segments() == pic.segments()
    assert twin.alerts() == pic.alerts() and len(pic.alerts()) >= 8
    assert twin.to_dict() == pic.to_dict()


def test_snapshot_of_whole_window_config_and_bad_snapshots():
    pic = NetworkPicture({"r": 3000.0}, core_m=math.inf)
    sweep(pic, "a", 0.0, "low", 0.06)
    twin = NetworkPicture.from_dict(json.loads(json.dumps(pic.to_dict(), allow_nan=False)))
    assert twin.config.core_m == math.inf and twin.segments() == pic.segments()
    with pytest.raises(ConfigError, match="not a network picture snapshot"):
        NetworkPicture.from_dict({"format": "something/1"})
    damaged = pic.to_dict()
    del damaged["segments"]["r"]["10"]["passes"]
    with pytest.raises(ConfigError, match="damaged"):
        NetworkPicture.from_dict(damaged)


def test_to_json_is_the_snapshot_text_while_the_picture_changes():
    """to_json re-encodes only what changed, and is json.dumps(to_dict()) at every point:
    while segments change, alerts are logged and the log is trimmed, after unknown
    observations (only stats change), and after a restore."""
    sc = clearing_scenario()
    obs = fleet_stream(sc, flip=0.05, seed=5)
    odd = 'x/"\u00e9'  # a route id JSON escapes, never observed: an empty entry
    pic = NetworkPicture({"r": 3000.0, odd: 500.0}, max_events=3)

    def text(p):
        return json.dumps(p.to_dict(), separators=(",", ":"), allow_nan=False)

    assert pic.to_json() == text(pic)
    emitted = 0
    for i, o in enumerate(obs):
        pic.observe(o)
        if i % 97 == 0:
            assert pic.to_json() == text(pic)
        if i % 500 == 0:
            emitted += len(pic.pop_alerts())
    assert pic.to_json() == text(pic)
    emitted += len(pic.pop_alerts())
    assert emitted >= 8 and len(pic.alerts()) == 3  # the log was trimmed
    assert pic.to_json() == text(pic)
    assert pic.to_json() == text(pic)  # unchanged: the same text again
    pic.observe(Observation("u", "r", 100.0, 200.0, 999.0, "unknown", None, 0.0))
    assert pic.to_json() == text(pic) and '"unknown":1' in pic.to_json()
    twin = NetworkPicture.from_dict(json.loads(pic.to_json()))
    assert twin.to_json() == pic.to_json()
    for o in obs[:200]:  # both continue identically (the old times: passes of their own)
        twin.observe(o)
        pic.observe(o)
    assert twin.to_json() == pic.to_json() == text(pic)


# --------------------------------------------------------------------------------------
# cost
# --------------------------------------------------------------------------------------


def test_observe_cost_on_a_fleet_stream():
    # 32 trains on 4 routes (8 each, 2.4 km apart, 20-38 m/s), 60 s at 10 Hz
    trains = "".join(
        f'[[train]]\nid = "t{i}"\nroute = "r{i % 4}"\ndirection = {1 if i % 4 < 2 else -1}\n'
        f"speed_mps = {20 + 6 * (i % 4)}\n"
        f"start_m = {500 + 2400 * (i // 4) if i % 4 < 2 else 19500 - 2400 * (i // 4)}\n"
        for i in range(32)
    )
    routes = "".join(f'[[route]]\nid = "r{j}"\nlength_m = 20000\n' for j in range(4))
    patches = "".join(
        f'[[patch]]\nroute = "r{j}"\nfrom_m = {3000 + 2000 * j}\nto_m = {3300 + 2000 * j}\n'
        'level = "low"\n'
        for j in range(4)
    )
    sc = loads(f"duration_s = 60\n{routes}{patches}{trains}")
    obs = fleet_stream(sc, flip=0.05)
    pic = NetworkPicture({r.id: r.length_m for r in sc.routes})
    t0 = time.perf_counter()
    for o in obs:
        pic.observe(o)
    per_call_us = (time.perf_counter() - t0) / len(obs) * 1e6
    print(f"observe(): {per_call_us:.1f} us per call over {len(obs)} observations")
    assert len(obs) > 10000
    assert per_call_us < 200.0  # >= 5000 observations/s on one core


def test_min_bad_confidence_keeps_a_segment_out_of_low_on_weak_evidence():
    """OPERATIONAL_FUSION's rule: a segment turns bad only with fused confidence >= 0.7."""
    from railgrip.fleet.network import OPERATIONAL_FUSION, FusionConfig, NetworkPicture, Observation

    def feed(pic, conf):
        for k in range(60):  # one train sweeping 0..300 m, windows 150 m long, all "low"
            x = 2.0 * k
            pic.observe(Observation("t", "r", x, x + 150.0, 0.1 * k, "low", 0.05, conf))
        return pic.segment("r", 2)

    weak = feed(NetworkPicture({"r": 1000.0}, config=OPERATIONAL_FUSION), 0.65)
    strong = feed(NetworkPicture({"r": 1000.0}, config=OPERATIONAL_FUSION), 0.95)
    plain = feed(NetworkPicture({"r": 1000.0}, config=FusionConfig()), 0.65)
    assert strong.adhesion_class == "low" and strong.confidence >= 0.7
    assert plain.adhesion_class == "low"  # the default has no such floor
    assert weak.adhesion_class != "low" and weak.adhesion_class != "vlow"
