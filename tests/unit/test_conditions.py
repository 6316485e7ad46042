"""The classifier's condition axes: curves (the front wheelset's steady creepage) and braking.

Closed forms and invariants: the trilinear weights reproduce the point they interpolate
(linear precision) and sum to one; Gaussians whose means are linear in the conditions are
interpolated exactly; the straight, constant-speed condition of a calibration with condition
cells classifies exactly as the calibration without them; a class without statistics in a
cell takes no part there; the steady creepage against a direct solve of the linear model;
the estimator's deceleration against a constant-rate ramp; the calibration's weighted
statistics against numpy's weighted covariance.
"""

import copy
import json

import numpy as np
import pytest

from railgrip.errors import ConfigError
from railgrip.estimation.adhesion import BRAKING_BASELINE_S, CurvingBias
from railgrip.estimation.chain import make_estimator
from railgrip.estimation.classify import (
    CONDITIONS,
    DEFAULT_PATH,
    FORMAT,
    TOP_SLACK,
    Classifier,
    _cell_weights,
)
from railgrip.physics.params import DEFAULT_SETUP
from railgrip.physics.vehicle import WHEELSET_DOF, linear_curving_steady_state
from railgrip.records import CreepEstimate
from railgrip.reproduce.calibration import (
    BRAKE_FROM_MPS,
    BRAKE_HOLD_S,
    BRAKING_MPS2,
    CONDITION_SEEDS,
    CURVE_CREEPAGE,
    SCALES,
    _weighted_stats,
    braking_rate,
    calibrate,
    condition_cases,
    curve_radius_m,
    extend_braking_nodes,
    merge_planes,
    missing_planes,
    runs_filling,
)

NAMES = ("pole_freq_hz_avg", "pole_damping_avg")
SPEEDS = np.array([10.0, 20.0, 30.0])
CG = np.array([0.0, 1e-3, 2e-3])  # curve creepage nodes [-]
BG = np.array([0.0, 0.5])  # braking nodes [m/s^2]
EXC = (1e-3, 4e-3)


def _mean(cls_shift, c, b, v, e):
    """A class mean linear in (curve creepage, braking, speed), per excitation cell."""
    return [cls_shift + 1.0 + 300.0 * c + 0.8 * b + 0.01 * v + 0.1 * e, 2.0 + 0.5 * b - 100.0 * c]


COV = [[0.04, 0.01], [0.01, 0.09]]


def conditioned(drop=None) -> dict:
    """A calibration with the condition axes; ``drop`` (class, cell (ic, ib, iv)) left None."""
    classes = {}
    for cls, shift in (("good", 0.0), ("vlow", 3.0)):
        mean = [
            [[[_mean(shift, c, b, v, e) for e in range(2)] for v in SPEEDS] for b in BG] for c in CG
        ]
        cov = [[[[COV, COV] for _ in SPEEDS] for _ in BG] for _ in CG]
        if drop is not None and drop[0] == cls:
            ic, ib, iv = drop[1]
            mean[ic][ib][iv] = None
            cov[ic][ib][iv] = None
        classes[cls] = {"mean": mean, "cov": cov, "mu_true": 0.4 if cls == "good" else 0.03}
    return {
        "format": FORMAT,
        "speeds_mps": SPEEDS.tolist(),
        "conditions": {CONDITIONS[0]: CG.tolist(), CONDITIONS[1]: BG.tolist()},
        "excitation_m": [[[list(EXC) for _ in SPEEDS] for _ in BG] for _ in CG],
        "min_excitation_m": 5e-4,
        "sets": {"without_track": {"features": list(NAMES), "classes": classes}},
    }


def straight_only(doc: dict) -> dict:
    """The same calibration's (0, 0) condition alone, in the format without conditions."""
    out = copy.deepcopy(doc)
    del out["conditions"]
    out["format"] = "railgrip-calibration/2"
    out["excitation_m"] = doc["excitation_m"][0][0]
    for m in out["sets"]["without_track"]["classes"].values():
        m["mean"], m["cov"] = m["mean"][0][0], m["cov"][0][0]
    return out


def test_cell_weights_are_a_partition_of_unity_with_linear_precision():
    rng = np.random.default_rng(3)
    nodes = np.stack(np.meshgrid(CG, BG, SPEEDS, indexing="ij"), axis=-1).reshape(-1, 3)
    w = np.empty(nodes.shape[0])
    for _ in range(50):
        n = int(rng.integers(1, 40))
        C = rng.uniform(0, CG[-1], n)
        B = rng.uniform(0, BG[-1], n)
        V = rng.uniform(SPEEDS[0], SPEEDS[-1], n)
        _cell_weights(CG, BG, SPEEDS, C, B, V, w)
        assert w.min() >= 0 and w.sum() == pytest.approx(1.0, abs=1e-12)
        # the weights reproduce the window's mean point (trilinear: exact for linear functions)
        np.testing.assert_allclose(w @ nodes, [C.mean(), B.mean(), V.mean()], rtol=1e-12)
    # a node carries all the weight
    _cell_weights(CG, BG, SPEEDS, np.array([1e-3]), np.array([0.5]), np.array([20.0]), w)
    assert w[(1 * BG.size + 1) * SPEEDS.size + 1] == 1.0 and w.sum() == 1.0


def test_means_linear_in_the_conditions_are_interpolated_exactly():
    clf = Classifier(conditioned(), feature_set="without_track")
    c, b, v = 0.7e-3, 0.3, 17.0
    phi = np.array(_mean(0.0, c, b, v, 0))  # the good class's mean there, excitation cell 0
    post, d2 = clf.posterior(phi, v, np.log(EXC[0]), curve_creepage=c, braking_mps2=b)
    assert d2 == pytest.approx(0.0, abs=1e-18)  # at the good class's interpolated mean
    assert post["good"] > 0.999
    # over a window the mean of its samples' weights: still exact for linear means
    C, B, V = np.linspace(0, 2 * c, 9), np.full(9, b), np.linspace(12.0, 22.0, 9)
    phi = np.array(_mean(0.0, C.mean(), b, V.mean(), 0))
    _, d2 = clf.posterior(phi, V, np.log(EXC[0]), curve_creepage=C, braking_mps2=B)
    assert d2 == pytest.approx(0.0, abs=1e-18)


def test_the_straight_condition_is_the_calibration_without_conditions():
    doc = conditioned()
    full = Classifier(doc, feature_set="without_track")
    plain = Classifier(straight_only(doc), feature_set="without_track")
    rng = np.random.default_rng(8)
    for _ in range(30):
        phi = rng.normal([2.5, 2.0], 1.5)
        f = {NAMES[0]: phi[0], NAMES[1]: phi[1], "excitation_m": rng.uniform(1e-3, 4e-3)}
        V = rng.uniform(10.0, 30.0, 7)
        got = full.decide(f, V)
        assert got == full.decide(f, V, curve_creepage=np.zeros(7), braking_mps2=0.0)
        assert got == plain.decide(f, V)  # bit for bit


def test_outside_the_grid_or_on_uncalibrated_cells_is_unknown():
    f = {NAMES[0]: 1.3, NAMES[1]: 2.0, "excitation_m": 1e-3}
    clf = Classifier(conditioned(), feature_set="without_track")
    assert clf.decide(f, 20.0, curve_creepage=2.1e-3)[3] == "condition"
    assert clf.decide(f, 20.0, braking_mps2=0.52)[3] == "condition"
    # within TOP_SLACK of the top node (an odometer's scale error): the top node's answer
    top = BG[-1] * (1.0 + TOP_SLACK)
    assert clf.decide(f, 20.0, braking_mps2=top) == clf.decide(f, 20.0, braking_mps2=BG[-1])
    assert clf.decide(f, 20.0, braking_mps2=top * 1.001)[3] == "condition"
    # the speed grid's top alike
    vtop = SPEEDS[-1] * (1.0 + TOP_SLACK)
    assert clf.decide(f, vtop) == clf.decide(f, SPEEDS[-1])
    assert clf.decide(f, vtop * 1.001)[3] == "speed"
    assert clf.decide(f, 20.0, curve_creepage=1e-3)[0] == "good"
    # vlow without statistics at (1e-3, 0, 20 m/s): there only good takes part
    part = Classifier(conditioned(("vlow", (1, 0, 1))), feature_set="without_track")
    post, _ = part.posterior(np.array([1.3, 2.0]), 20.0, np.log(1e-3), curve_creepage=1e-3)
    assert set(post) == {"good"} and post["good"] == 1.0
    post, _ = part.posterior(np.array([1.3, 2.0]), 20.0, np.log(1e-3), curve_creepage=0.0)
    assert set(post) == {"good", "vlow"}  # straight: both
    # a vlow-like window there is no good window either: an outlier, never "good"
    vl = dict(f, **{NAMES[0]: _mean(3.0, 1e-3, 0, 20, 0)[0]})
    assert part.decide(vl, 20.0, curve_creepage=1e-3)[3] == "outlier"


def test_curve_creepage_is_the_linear_models_steady_creepage():
    bias = CurvingBias(DEFAULT_SETUP)
    c, p = DEFAULT_SETUP.contact, DEFAULT_SETUP.vehicle
    iy, ipsi = (int(i) for i in WHEELSET_DOF[0])
    for R, h, V in ((1000.0, 0.15, 30.0), (2500.0, 0.06, 45.0), (1500.0, 0.0, 12.0)):
        q = linear_curving_steady_state(DEFAULT_SETUP, V, 1.0 / R, h)
        sx = -c.conicity * q[iy] / c.r0 - p.l / R
        want = np.hypot(sx, q[ipsi])
        assert float(bias.creepage(1.0 / R, h, V)) == pytest.approx(want, rel=1e-9)
        assert float(bias.creepage(0.0, 0.0, V)) == 0.0
    # the calibration's curves ask their node's creepage
    r = curve_radius_m(1.2e-3, 0.05, 30.0, bias)
    assert float(bias.creepage(1.0 / r, 0.05, 30.0)) == pytest.approx(1.2e-3, rel=1e-3)
    assert curve_radius_m(1e-5, 0.15, 15.0, bias) is None  # the cant's excess alone asks more


class Asked:
    """A classifier by the declared interface: records the conditions it is given."""

    def __init__(self):
        self.asked = []

    def classify(self, features, speed_mps, **conditions):
        self.asked.append((np.asarray(speed_mps), conditions))
        return "unknown", None, 0.0


def _asked_conditions(v, rate=100.0):
    """The conditions an estimator asks its classifier for, pushed the speeds ``v``."""
    t = np.arange(v.size) / rate
    s = np.cumsum(v) / rate
    X = np.zeros((t.size, 18))
    X[:, 0] = 1e-3 * np.sin(2 * np.pi * s / 20.0)
    clf = Asked()
    est = make_estimator(clf, None, every_frame=True)
    for j, k in enumerate(range(0, t.size, 10)):
        sl = slice(k, k + 10)
        est.push(
            CreepEstimate(
                fleet="f",
                train="t",
                seq=j,
                t0_ns=k * 10_000_000,
                rate_hz=rate,
                route="r",
                direction=1,
                chainage_m=100.0 + s[sl],
                speed_mps=v[sl],
                x=X[sl],
                sensor_seq=j,
            )
        )
    return clf.asked


def test_the_estimator_gives_the_deceleration_it_brakes_with():
    # a train braking at 0.8 m/s^2 from 30 m/s: each window's braking condition is 0.8 m/s^2
    # sample by sample (the speed's fall over BRAKING_BASELINE_S), none at constant speed
    rate, a = 100.0, 0.8
    t = np.arange(2000) / rate
    asked = _asked_conditions(np.where(t < 10.0, 30.0, 30.0 - a * (t - 10.0)), rate)
    # windows wholly braking from BRAKING_BASELINE_S after the onset
    braking = [c for V, c in asked if V.max() <= 30.0 - a * BRAKING_BASELINE_S + 1e-9]
    steady = [c for V, c in asked if V.min() == 30.0]
    assert braking and steady and all(c == {} for c in steady)
    for c in braking:
        np.testing.assert_allclose(c["braking_mps2"], a, rtol=1e-9)
        np.testing.assert_array_equal(c["curve_creepage"], 0.0)


def test_the_deceleration_is_the_speeds_fall_over_half_a_second():
    # an odometer's speed in steps of 0.01 m/s (rounded): at constant speed no window brakes
    # beyond 0.02 m/s^2 (0.01 m/s over BRAKING_BASELINE_S), braking at 0.8 m/s^2 reads 0.8
    # within 0.02 m/s^2 from 0.5 s after its onset (a sample-to-sample difference would read
    # 0 or 1 m/s^2 at every step)
    rate, a = 100.0, 0.8
    t = np.arange(2500) / rate
    true = np.where(t < 10.0, 30.004, 30.004 - a * (t - 10.0))
    v = np.round(true, 2)
    asked = _asked_conditions(v, rate)
    steady = [c for V, c in asked if V.min() >= 29.99]
    braking = [c for V, c in asked if V.max() < 30.0 - 0.6 * a]  # from 0.6 s after the onset
    assert steady and braking
    for c in steady:
        assert c == {} or np.max(c["braking_mps2"]) <= 0.01 / BRAKING_BASELINE_S + 1e-9
    for c in braking:
        np.testing.assert_allclose(c["braking_mps2"], a, atol=0.01 / BRAKING_BASELINE_S + 1e-9)
    assert max(np.max(c["braking_mps2"]) for c in braking) < BRAKING_MPS2[-1] * (1 + TOP_SLACK)


def test_weighted_statistics_are_numpys_weighted_mean_and_covariance():
    rng = np.random.default_rng(2)
    X = rng.normal([1.0, -2.0, 5.0], [0.3, 0.5, 1.0], (200, 3))
    w = rng.uniform(0.0, 1.0, 200)
    m, cov = _weighted_stats(X, w)
    want_m = np.average(X, axis=0, weights=w)
    floor = np.diag((0.01 * np.abs(want_m) + 1e-6) ** 2)
    np.testing.assert_allclose(m, want_m, rtol=1e-12)
    np.testing.assert_allclose(cov, np.cov(X, rowvar=False, aweights=w) + floor, rtol=1e-10)


def _slide_classifier(fallback=True) -> Classifier:
    """A with-track classifier over :func:`conditioned`'s statistics (its first two features
    those of the without-track set, the third independent, unit variance), with the
    without-track slide evidence: low and very low coincide there (a slide looks the same on
    both) and lie far from good."""
    doc = conditioned()
    cls = doc["sets"]["without_track"]["classes"]
    cls["low"] = copy.deepcopy(cls["vlow"]) | {"mu_true": 0.06}
    wt = copy.deepcopy(doc["sets"]["without_track"])
    for m in wt["classes"].values():  # three features: the first two's statistics, padded
        m["mean"] = np.pad(np.array(m["mean"]), [(0, 0)] * 4 + [(0, 1)]).tolist()
        m["cov"] = np.pad(np.array(m["cov"]), [(0, 0)] * 4 + [(0, 1), (0, 1)]).tolist()
        m["cov"] = (np.array(m["cov"]) + np.diag([0, 0, 1.0])).tolist()
    doc["sets"]["with_track"] = wt | {"features": ["f22", "log_mu_fit", "log_saturation"]}
    kw = {"min_confidence": 0.97, "reject_good_d2": 10.0}
    back = Classifier(doc, feature_set="without_track", **kw) if fallback else None
    return Classifier(doc, feature_set="with_track", slide_fallback=back, **kw)


#: without-track features of a slide in :func:`_slide_classifier` (very low's mean at 0.4
#: m/s^2 and 20 m/s), no with-track features
SLID = {NAMES[0]: _mean(3.0, 0, 0.4, 20.0, 0)[0], NAMES[1]: 2.2, "excitation_m": 1e-3}
SLID |= {"f22": None, "mu_fit": None, "saturation": None}


def test_a_braking_window_without_track_features_is_low_where_the_axle_slides():
    clf = _slide_classifier()
    got = clf.decide(SLID, 20.0, braking_mps2=0.4)
    assert got[0] == "low" and got[3] == "slide" and got[2] >= 0.97
    assert got[1] == pytest.approx((0.06 + 0.03) / 2)  # equal posteriors of low and very low
    # not braking, or without a fallback: unknown, the features missing
    assert clf.decide(SLID, 20.0)[3] == "missing"
    assert _slide_classifier(fallback=False).decide(SLID, 20.0, braking_mps2=0.4)[3] == "missing"
    # good adhesion's without-track features while braking: no slide, still unknown
    good = SLID | {NAMES[0]: _mean(0.0, 0, 0.4, 20.0, 0)[0], NAMES[1]: 2.2}
    assert clf.decide(good, 20.0, braking_mps2=0.4)[3] == "missing"


def test_a_braking_window_with_track_features_unlike_any_class_takes_the_slide_evidence():
    # the with-track features exist but lie far from every class (a partial slide: the
    # calibration's low and very low runs slid outright); the without-track set says slide
    clf = _slide_classifier()
    far = SLID | {"f22": 1e6 * (3.0 + 1.0 + 0.8 * 0.4 + 0.2), "mu_fit": 1.0, "saturation": 50.0}
    # (the third feature, log(50.01), is 3.9 from its mean 0 in unit variance; the first two
    # lie 3 apart from good's: an outlier, squared distance above 35.4, to every class)
    plain = _slide_classifier(fallback=False).decide(far, 20.0, braking_mps2=0.4)
    assert plain[:3] == ("unknown", None, 0.0) and plain[3] == "outlier"
    got = clf.decide(far, 20.0, braking_mps2=0.4)
    assert got[0] == "low" and got[3] == "slide"
    assert got[:3] == clf.decide(SLID, 20.0, braking_mps2=0.4)[:3]  # the same evidence
    # not braking: still an outlier; good's without-track features: no slide, an outlier
    assert clf.decide(far, 20.0)[3] == "outlier"
    good = far | {NAMES[0]: _mean(0.0, 0, 0.4, 20.0, 0)[0], NAMES[1]: 2.2}
    assert clf.decide(good, 20.0, braking_mps2=0.4)[3] == "outlier"


def test_a_features_resolution_floors_its_spread_in_the_condition_cells_only():
    doc = conditioned()
    sd = 0.5  # COV's first feature: sd 0.2, floored to 0.5; the second (0.3) has none
    plain = Classifier(doc, feature_set="without_track")
    floored = Classifier(doc, feature_set="without_track", resolution={NAMES[0]: sd})
    # at a condition node (curve creepage 1e-3, 20 m/s, the first excitation cell) the
    # window's Gaussian is that node's: the squared distance of a step dx in the first
    # feature is dx^2 (C^-1)_00 with C the floored covariance
    c, v, dx = 1e-3, 20.0, 1.0
    phi = np.array(_mean(0.0, c, 0.0, v, 0)) + [dx, 0.0]
    for clf, cov in ((plain, COV), (floored, [[sd**2, 0.01], [0.01, 0.09]])):
        _, d2 = clf.posterior(phi, v, np.log(EXC[0]), curve_creepage=c)
        assert d2 == pytest.approx(dx**2 * np.linalg.inv(cov)[0, 0], rel=1e-9)
    # straight at constant speed: the calibration's Gaussians, the same answers bit for bit
    rng = np.random.default_rng(11)
    for _ in range(200):
        f = {NAMES[0]: rng.uniform(0.5, 5.0), NAMES[1]: rng.uniform(1.0, 3.0)}
        f["excitation_m"] = float(np.exp(rng.uniform(np.log(EXC[0]), np.log(EXC[1]))))
        V = rng.uniform(10.0, 30.0, 5)
        assert floored.decide(f, V) == plain.decide(f, V)
    # a spread above the floor is kept: a floor below sd 0.2 changes nothing
    low = Classifier(doc, feature_set="without_track", resolution={NAMES[0]: 0.1})
    assert low.posterior(phi, v, np.log(EXC[0]), curve_creepage=c) == plain.posterior(
        phi, v, np.log(EXC[0]), curve_creepage=c
    )
    for bad in (0.0, -1.0, float("nan"), "0.1"):
        with pytest.raises(ConfigError, match="resolution"):
            Classifier(doc, feature_set="without_track", resolution={NAMES[0]: bad})


def test_straight_cells_come_only_from_a_straight_calibration(tmp_path):
    out = tmp_path / "cal.json"
    with pytest.raises(ConfigError, match="straight-only"):
        calibrate(out, straight_from=DEFAULT_PATH, progress=lambda s: None)  # has conditions
    assert not out.exists()


def _blank_curve_braking(doc):
    """``doc`` with its braking-in-a-curve planes uncalibrated (as no runs would leave them)."""
    out = copy.deepcopy(doc)
    for ic in range(1, len(CURVE_CREEPAGE)):
        for ib in range(1, len(BRAKING_MPS2)):
            out["excitation_m"][ic][ib] = [None] * len(doc["speeds_mps"])
            for s in out["sets"].values():
                for c in s["classes"].values():
                    c["mean"][ic][ib] = [None] * len(doc["speeds_mps"])
                    c["cov"][ic][ib] = [None] * len(doc["speeds_mps"])
    return out


def _shift(x):
    """Every number of a nested list plus one."""
    if isinstance(x, list):
        return [_shift(v) for v in x]
    return None if x is None else x + 1.0


def test_merge_fills_only_the_missing_planes_and_keeps_every_other_cell_bit_for_bit():
    shipped = json.loads(DEFAULT_PATH.read_text())
    existing = _blank_curve_braking(shipped)
    planes = missing_planes(existing)
    assert planes == [(ic, ib) for ic in (1, 2, 3) for ib in (1, 2, 3)]
    # a recalibration whose every cell differs from the existing one's
    new = copy.deepcopy(shipped)
    for s in new["sets"].values():
        for c in s["classes"].values():
            c["mean"] = _shift(c["mean"])
            for ic, ib in planes:  # the curve's cells at constant speed, shifted
                c["mean"][ic][ib] = _shift(c["mean"][ic][0])
                c["cov"][ic][ib] = c["cov"][ic][0]
    for ic, ib in planes:
        new["excitation_m"][ic][ib] = _shift(new["excitation_m"][ic][0])
    merged = merge_planes(existing, new, planes)
    assert missing_planes(merged) == []
    nc, nb = len(CURVE_CREEPAGE), len(BRAKING_MPS2)
    for ic in range(nc):
        for ib in range(nb):
            src = new if (ic, ib) in planes else existing
            assert json.dumps(merged["excitation_m"][ic][ib]) == json.dumps(
                src["excitation_m"][ic][ib]
            )
            for fs, s in merged["sets"].items():
                for c, cl in s["classes"].items():
                    for k in ("mean", "cov"):
                        got = json.dumps(cl[k][ic][ib])
                        assert got == json.dumps(src["sets"][fs]["classes"][c][k][ic][ib])
    with pytest.raises(ConfigError, match="speeds_mps"):
        merge_planes(existing, {**new, "speeds_mps": new["speeds_mps"][:-1]}, planes)
    # everything outside the planes is the existing file's, serialised byte for byte
    strip = _blank_curve_braking(merged)
    strip["meta"] = existing["meta"] = None
    assert json.dumps(strip, indent=1) == json.dumps(existing, indent=1)


def test_missing_from_fills_only_braking_planes(tmp_path):
    shipped = json.loads(DEFAULT_PATH.read_text())
    out = tmp_path / "cal.json"
    src = tmp_path / "src.json"
    # a curve plane at constant speed uncalibrated: not what braking runs fill
    doc = _blank_curve_braking(shipped)
    for s in doc["sets"].values():
        for c in s["classes"].values():
            c["mean"][2][0] = [None] * len(doc["speeds_mps"])
    src.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"\(2, 0\)"):
        calibrate(out, missing_from=src, progress=lambda s: None)
    full = copy.deepcopy(shipped)
    for ic in range(1, len(CURVE_CREEPAGE)):
        for ib in range(1, len(BRAKING_MPS2)):
            full["sets"]["with_track"]["classes"]["good"]["mean"][ic][ib] = [0.0]
    src.write_text(json.dumps(full))
    with pytest.raises(ConfigError, match="nothing to fill"):
        calibrate(out, missing_from=src, progress=lambda s: None)
    bad = copy.deepcopy(shipped)
    bad["conditions"][CONDITIONS[1]] = [0.0, 0.5]
    src.write_text(json.dumps(bad))
    with pytest.raises(ConfigError, match="not this calibration's"):
        calibrate(out, missing_from=src, progress=lambda s: None)
    assert not out.exists()


def _drop_top_braking_node(doc):
    """``doc`` on the grid without BRAKING_MPS2's last node (its planes cut off)."""
    out = copy.deepcopy(doc)
    out["conditions"][CONDITIONS[1]] = list(BRAKING_MPS2[:-1])
    for ic in range(len(CURVE_CREEPAGE)):
        del out["excitation_m"][ic][-1]
        for s in out["sets"].values():
            for c in s["classes"].values():
                del c["mean"][ic][-1]
                del c["cov"][ic][-1]
    return out


def test_a_calibration_without_the_top_braking_node_gets_its_planes_to_fill():
    shipped = json.loads(DEFAULT_PATH.read_text())
    short = _drop_top_braking_node(shipped)
    ext = extend_braking_nodes(short)
    top = len(BRAKING_MPS2) - 1
    assert ext["conditions"][CONDITIONS[1]] == list(BRAKING_MPS2)
    assert missing_planes(ext) == [(ic, top) for ic in range(len(CURVE_CREEPAGE))]
    # every other cell as it was, and the extension of a full grid is the grid itself
    assert _drop_top_braking_node(ext) == short
    assert extend_braking_nodes(shipped) is shipped
    # the runs that fill them: braking at the top node, on the straight and in curves
    select = runs_filling(missing_planes(ext))
    cases = [c for c, _, _ in condition_cases()]
    picked = [c for c in cases if select(c)]
    assert picked and all(braking_rate(c) == BRAKING_MPS2[-1] for c in picked)
    assert {bool(c.curves) for c in picked} == {True, False}
    assert len(picked) == sum(braking_rate(c) == BRAKING_MPS2[-1] for c in cases)
    # only the straight plane: only the straight runs
    straight = [c for c in cases if runs_filling([(0, top)])(c)]
    assert straight and not any(c.curves for c in straight)


def test_braking_in_a_curve_runs_enter_at_their_node():
    bias = CurvingBias()
    runs = [c for c, _, _ in condition_cases() if braking_rate(c) > 0.0 and c.curves]
    # 3 decelerations x 5 (node, cant) pairs (150 mm cannot ask 0.6e-3 at 45 m/s) x 36
    assert len(runs) == 3 * 5 * len(SCALES) * 4 * len(CONDITION_SEEDS)
    nodes = set()
    for c in runs:
        (cv,) = c.curves
        s = float(bias.creepage(np.array([1.0 / cv.radius_m]), cv.cant_m, BRAKE_FROM_MPS)[0])
        node = min(CURVE_CREEPAGE[1:], key=lambda n: abs(n - s))
        assert s == pytest.approx(node, rel=2e-3)
        nodes.add((node, cv.cant_m, c.profile.at(BRAKE_HOLD_S + 10.0)[1]))
    # every deceleration at every node: the speed 10 s into the braking
    assert {round(v, 6) for _, _, v in nodes} == {41.0, 37.0, 35.0}
