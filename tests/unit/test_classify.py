"""Interpretation: calibrated quadratic discriminant (estimation/classify) and its calibration.

Hand-built calibrations here have known Gaussians, so posteriors and Mahalanobis distances
have closed forms (checked against scipy.stats.multivariate_normal, an independent
implementation). The shipped ``railgrip/data/calibration_mk3.json`` is then checked on the
paper's static tests (section 4.1: 20 m/s, full scale, the paper's track, which is not one of
the calibration's track seeds) run through the operational chain by
``reproduce.calibration.process``.
"""

import copy
import json
import math

import numpy as np
import pytest
from scipy.stats import chi2, multivariate_normal

from railgrip.errors import ConfigError
from railgrip.estimation.classify import (
    DEFAULT_PATH,
    FEATURE_SETS,
    FORMAT,
    Classifier,
    feature_vector,
    fit_calibration,
)
from railgrip.physics.params import POLACH
from railgrip.records import CLASSIFIER_CLASSES, LEVEL_CLASS
from railgrip.reproduce.calibration import SETTLE_S, SPEEDS, process, simulate_cases
from railgrip.reproduce.runs import Case, run_cases

NAMES = FEATURE_SETS["without_track"]  # ("pole_freq_hz_avg", "pole_damping_avg")
EXC = (1e-3, 4e-3)  # [m] RMS y_FF of the two excitation cells
MIN_EXC = 5e-4  # [m]
#: class -> mean at (speed 20, speed 30) x (exc 1 mm, exc 4 mm), 2 features
MEANS = {
    "good": np.array([[[1.5, 1.0], [1.7, 0.8]], [[1.9, 1.2], [2.1, 1.0]]]),
    "vlow": np.array([[[2.5, 5.0], [2.7, 4.8]], [[2.9, 5.2], [3.1, 5.0]]]),
}
COV20 = np.array([[0.01, 0.002], [0.002, 0.04]])
COV30 = np.array([[0.02, -0.001], [-0.001, 0.09]])
MU_TRUE = {"good": 0.42, "vlow": 0.03}


def hand_calibration() -> dict:
    cov = np.array([[COV20, COV20], [COV30, COV30]])
    return {
        "format": FORMAT,
        "speeds_mps": [20.0, 30.0],
        "excitation_m": [list(EXC), list(EXC)],
        "min_excitation_m": MIN_EXC,
        "sets": {
            "without_track": {
                "features": list(NAMES),
                "classes": {
                    c: {"mean": MEANS[c].tolist(), "cov": cov.tolist(), "mu_true": MU_TRUE[c]}
                    for c in MEANS
                },
            }
        },
    }


def feats(phi, exc=EXC[0]):
    return {NAMES[0]: float(phi[0]), NAMES[1]: float(phi[1]), "excitation_m": exc}


@pytest.fixture
def clf():
    return Classifier(hand_calibration(), feature_set="without_track")


# --------------------------------------------------------------------------------------
# Hand-built calibration
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", ["good", "vlow"])
@pytest.mark.parametrize("i_v, V", [(0, 20.0), (1, 30.0)])
@pytest.mark.parametrize("i_e", [0, 1])
def test_class_means_are_classified_with_confidence(clf, cls, i_v, V, i_e):
    got, mu, conf = clf.classify(feats(MEANS[cls][i_v, i_e], EXC[i_e]), V)
    assert got == cls
    assert conf > 0.99
    assert mu == pytest.approx(MU_TRUE[cls], abs=0.01 * (0.42 - 0.03))


def test_posterior_is_bayes_with_equal_priors(clf):
    # independent: scipy's Gaussian densities at a point between the classes, 20 m/s, 1 mm
    phi = np.array([2.1, 2.6])
    post, d2 = clf.posterior(phi, 20.0, math.log(EXC[0]))
    pdf = {c: multivariate_normal(MEANS[c][0, 0], COV20).pdf(phi) for c in MEANS}
    for c in MEANS:
        assert post[c] == pytest.approx(pdf[c] / sum(pdf.values()), rel=1e-9)
    d2_ref = min(
        float((phi - MEANS[c][0, 0]) @ np.linalg.solve(COV20, phi - MEANS[c][0, 0])) for c in MEANS
    )
    assert d2 == pytest.approx(d2_ref, rel=1e-12)


def test_interpolation_in_speed_is_linear(clf):
    # 25 m/s is halfway: mean and covariance are the averages of the 20 and 30 m/s cells
    m = MEANS["good"][:, 0]
    mid = 0.5 * (m[0] + m[1])
    _, d2 = clf.posterior(mid, 25.0, math.log(EXC[0]))
    assert d2 == pytest.approx(0.0, abs=1e-20)
    # a quarter of the way, the mean is 0.75 m20 + 0.25 m30
    _, d2 = clf.posterior(0.75 * m[0] + 0.25 * m[1], 22.5, math.log(EXC[0]))
    assert d2 == pytest.approx(0.0, abs=1e-20)
    # at the 20 m/s mean seen from 25 m/s: closed form with the averaged covariance
    diff = m[0] - mid
    expected = float(diff @ np.linalg.solve(0.5 * (COV20 + COV30), diff))
    post, d2 = clf.posterior(m[0], 25.0, math.log(EXC[0]))
    assert d2 == pytest.approx(expected, rel=1e-12)
    assert expected > 1.0  # the check can tell the cells apart


def test_interpolation_in_excitation_is_linear_in_log(clf):
    # 2 mm is halfway between 1 and 4 mm in log: the average of the two cells' means
    m = MEANS["vlow"][0]
    _, d2 = clf.posterior(0.5 * (m[0] + m[1]), 20.0, math.log(2e-3))
    assert d2 == pytest.approx(0.0, abs=1e-20)
    # beyond the largest cell the nearest one is used (clamped)
    _, d2 = clf.posterior(m[1], 20.0, math.log(0.05))
    assert d2 == pytest.approx(0.0, abs=1e-20)


def test_posterior_between_four_cells_is_scipy_on_the_bilinear_gaussians(clf):
    # 24 m/s and 2.5 mm: inside the grid on both axes; weights by hand, densities by scipy
    wv = 0.4
    we = math.log(2.5e-3 / EXC[0]) / math.log(EXC[1] / EXC[0])
    cov = (1 - wv) * COV20 + wv * COV30
    phi = np.array([2.3, 2.95])
    pdf, d2s = {}, []
    for c in MEANS:
        m = MEANS[c]
        mean = (1 - we) * ((1 - wv) * m[0, 0] + wv * m[1, 0]) + we * (
            (1 - wv) * m[0, 1] + wv * m[1, 1]
        )
        pdf[c] = multivariate_normal(mean, cov).pdf(phi)
        d2s.append(float((phi - mean) @ np.linalg.solve(cov, phi - mean)))
    post, d2 = clf.posterior(phi, 24.0, math.log(2.5e-3))
    for c in MEANS:
        assert post[c] == pytest.approx(pdf[c] / sum(pdf.values()), rel=1e-9)
    assert d2 == pytest.approx(min(d2s), rel=1e-12)
    assert 0.05 < post["good"] < 0.95  # a point where both classes matter


@pytest.mark.parametrize("V", [19.9, 30.7, 0.0, math.nan])  # the grid: 20-30 m/s, +2 % at the top
def test_speed_outside_the_calibration_is_unknown(clf, V):
    assert clf.classify(feats(MEANS["good"][0, 0]), V) == ("unknown", None, 0.0)


def test_speeds_at_the_grid_ends_are_in_range(clf):
    assert clf.classify(feats(MEANS["good"][0, 0]), 20.0)[0] == "good"
    assert clf.classify(feats(MEANS["good"][1, 0]), 30.0)[0] == "good"
    assert clf.classify(feats(MEANS["good"][1, 0]), 30.6)[0] == "good"  # within TOP_SLACK


@pytest.mark.parametrize("missing", ["absent", "none", "nan", "inf"])
def test_missing_feature_is_unknown(clf, missing):
    f = feats(MEANS["good"][0, 0])
    if missing == "absent":
        del f[NAMES[1]]
    else:
        f[NAMES[1]] = {"none": None, "nan": math.nan, "inf": math.inf}[missing]
    assert clf.classify(f, 20.0) == ("unknown", None, 0.0)


@pytest.mark.parametrize("exc", [0.9 * MIN_EXC, 0.0, None, math.nan])
def test_too_little_excitation_is_unknown(clf, exc):
    assert clf.classify(feats(MEANS["vlow"][0, 0], exc), 20.0) == ("unknown", None, 0.0)
    # just above the threshold it answers (clamped to the smallest cell)
    assert clf.classify(feats(MEANS["vlow"][0, 0], 1.01 * MIN_EXC), 20.0)[0] == "vlow"


def test_far_outlier_is_unknown(clf):
    # 20 sigma beyond the vlow mean: far from both classes, though vlow is the nearer
    sd = np.sqrt(np.diag(COV20))
    phi = MEANS["vlow"][0, 0] + 20 * sd
    post, d2 = clf.posterior(phi, 20.0, math.log(EXC[0]))
    assert post["vlow"] > 0.99 and d2 > chi2.ppf(1 - 1e-7, 2)
    assert clf.classify(feats(phi), 20.0) == ("unknown", None, 0.0)
    # 4 sigma is still an answer
    assert clf.classify(feats(MEANS["vlow"][0, 0] + 4 * sd * [1, 0]), 20.0)[0] == "vlow"


def overlapping() -> dict:
    """The hand calibration with vlow moved to 3 sigma of good (same covariances)."""
    cal = hand_calibration()
    shift = 3 * np.sqrt(np.diag(COV20))
    cal["sets"]["without_track"]["classes"]["vlow"]["mean"] = (MEANS["good"] + shift).tolist()
    return cal


#: equal covariances: the two densities are equal halfway between the means
MIDPOINT = MEANS["good"][0, 0] + 1.5 * np.sqrt(np.diag(COV20))


def test_overlap_is_unknown():
    clf = Classifier(overlapping(), feature_set="without_track")
    post, d2 = clf.posterior(MIDPOINT, 20.0, math.log(EXC[0]))
    assert post["good"] == pytest.approx(0.5, abs=1e-12)
    assert d2 < chi2.ppf(1 - 1e-7, 2)  # not an outlier: the overlap is what says unknown
    got, _, conf = clf.classify(feats(MIDPOINT), 20.0)
    assert got == "unknown" and conf < clf.min_confidence
    # a looser threshold answers there
    lax = Classifier(overlapping(), feature_set="without_track", min_confidence=0.4)
    assert lax.classify(feats(MIDPOINT), 20.0)[0] in ("good", "vlow")


def test_overlap_unknown_has_no_mu_and_zero_confidence_as_documented():
    clf = Classifier(overlapping(), feature_set="without_track")
    assert clf.classify(feats(MIDPOINT), 20.0) == ("unknown", None, 0.0)


def test_a_bad_class_good_adhesion_explains_too_is_unknown():
    """reject_good_d2: vlow only where the squared Mahalanobis distance to good exceeds it."""
    sd = np.sqrt(np.diag(COV20))
    phi = MEANS["good"][0, 0] + 4.5 * sd  # past vlow's mean (3 sd), away from good
    diff = phi - MEANS["good"][0, 0]
    d2_good = float(diff @ np.linalg.solve(COV20, diff))  # independent: numpy, not _qda
    plain = Classifier(overlapping(), feature_set="without_track")
    cls, mu, conf = plain.classify(feats(phi), 20.0)
    assert cls == "vlow" and conf >= plain.min_confidence
    above = Classifier(overlapping(), feature_set="without_track", reject_good_d2=d2_good * 0.99)
    assert above.classify(feats(phi), 20.0) == (cls, mu, conf)  # good rejected: unchanged
    gated = Classifier(overlapping(), feature_set="without_track", reject_good_d2=d2_good * 1.01)
    assert gated.classify(feats(phi), 20.0) == ("unknown", None, 0.0)
    # good answers are not gated
    assert gated.classify(feats(MEANS["good"][0, 0]), 20.0)[0] == "good"
    with pytest.raises(ConfigError, match="reject_good_d2"):
        Classifier(overlapping(), feature_set="without_track", reject_good_d2=0.0)


def test_wrong_format_is_a_config_error():
    cal = hand_calibration()
    cal["format"] = "railgrip-calibration/1"
    with pytest.raises(ConfigError, match="railgrip calibrate"):
        Classifier(cal, feature_set="without_track")
    with pytest.raises(ConfigError):
        Classifier(
            {k: v for k, v in hand_calibration().items() if k != "format"},
            feature_set="without_track",
        )
    with pytest.raises(ConfigError, match="with_track"):
        Classifier(hand_calibration(), feature_set="with_track")


def test_unreadable_calibration_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="railgrip calibrate"):
        Classifier.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError):
        Classifier.load(bad)
    good = tmp_path / "cal.json"
    good.write_text(json.dumps(hand_calibration()))
    c = Classifier.load(good, feature_set="without_track", min_confidence=0.5)
    assert c.min_confidence == 0.5 and c.names == NAMES


# --------------------------------------------------------------------------------------
# feature_vector and fit_calibration
# --------------------------------------------------------------------------------------


def test_feature_vector_transforms_and_units():
    names = ("f22", "log_mu_fit", "log_saturation")  # [MN], log mu_fit, log(saturation + 0.01)
    v = feature_vector({"f22": 6.5e6, "mu_fit": 0.03, "saturation": 0.99}, names)
    np.testing.assert_allclose(v, [6.5, math.log(0.03), math.log(1.0)], rtol=1e-15)
    assert feature_vector({"f22": 6.5e6, "mu_fit": 0.03, "saturation": -0.005}, names)[2] == (
        pytest.approx(math.log(0.005))
    )
    for bad in (
        {"mu_fit": 0.0},
        {"mu_fit": None},
        {"saturation": -0.02},
        {"f22": None},
        {"f22": math.nan},
    ):
        f = {"f22": 6.5e6, "mu_fit": 0.03, "saturation": 0.5} | bad
        assert feature_vector(f, names) is None, bad


def test_fit_calibration_stores_class_gaussians_that_classify():
    rng = np.random.default_rng(4)
    speeds, exc = [20.0, 30.0], [[1e-3, 4e-3], [1e-3, 4e-3]]
    truth = {"good": (1.6, 1.0), "low": (2.0, 3.0), "vlow": (2.8, 5.0)}
    samples = {
        "without_track": [
            [
                {c: list(rng.normal(truth[c], [0.1, 0.2], (200, 2))) for c in CLASSIFIER_CLASSES}
                for _ in exc[0]
            ]
            for _ in speeds
        ]
    }
    doc = fit_calibration(
        samples, exc, {"good": 0.42, "low": 0.06, "vlow": 0.03}, speeds, 5e-4, {"made_by": "test"}
    )
    doc = json.loads(json.dumps(doc))  # a JSON document
    X = np.array(samples["without_track"][1][0]["low"])
    cell = doc["sets"]["without_track"]["classes"]["low"]
    np.testing.assert_allclose(cell["mean"][1][0], X.mean(axis=0), rtol=1e-12)
    floor = np.diag((0.01 * np.abs(X.mean(axis=0)) + 1e-6) ** 2)  # the documented floor
    np.testing.assert_allclose(cell["cov"][1][0], np.cov(X, rowvar=False) + floor, rtol=1e-12)
    clf = Classifier(doc, feature_set="without_track")
    for c, m in truth.items():
        assert clf.classify(feats(m, 2e-3), 25.0)[0] == c


def test_fit_calibration_needs_k_plus_2_samples_per_cell():
    rng = np.random.default_rng(0)
    samples = {"without_track": [[{c: list(rng.normal(size=(4, 2))) for c in CLASSIFIER_CLASSES}]]}
    fit_calibration(samples, [[1e-3]], dict.fromkeys(CLASSIFIER_CLASSES, 0.1), [20.0], 5e-4, {})
    samples["without_track"][0][0]["vlow"] = samples["without_track"][0][0]["vlow"][:3]
    with pytest.raises(ConfigError, match="too few samples"):
        fit_calibration(samples, [[1e-3]], dict.fromkeys(CLASSIFIER_CLASSES, 0.1), [20.0], 5e-4, {})


# --------------------------------------------------------------------------------------
# The shipped calibration
# --------------------------------------------------------------------------------------


def test_shipped_calibration_covers_the_issue_range():
    from railgrip.reproduce.calibration import BRAKING_MPS2, CURVE_CREEPAGE

    doc = json.loads(DEFAULT_PATH.read_text())
    assert doc["format"] == FORMAT
    assert doc["speeds_mps"] == list(SPEEDS)
    assert doc["speeds_mps"][0] <= 15.0 and doc["speeds_mps"][-1] >= 40.0  # issue 4 item 5
    cond = doc["conditions"]
    assert cond == {"curve_creepage": list(CURVE_CREEPAGE), "braking_mps2": list(BRAKING_MPS2)}
    nc, nb = len(CURVE_CREEPAGE), len(BRAKING_MPS2)
    # the straight, constant-speed condition (0, 0): the speed x excitation grid
    exc = np.array(doc["excitation_m"][0][0])
    assert exc.shape == (len(SPEEDS), 3)  # half, full, double
    assert np.all(np.diff(exc, axis=1) > 0)  # RMS y_FF grows with the irregularity scale
    assert 0 < doc["min_excitation_m"] < exc.min()
    clf = Classifier(doc, feature_set="with_track")
    assert clf.n_cells == nc * nb * len(SPEEDS)
    # every class is calibrated on the straight cells and on the curves' cells at 15-45 m/s
    # without braking; good also while braking at every speed
    cal = clf.calibrated.reshape(len(CLASSIFIER_CLASSES), nc, nb, len(SPEEDS))
    assert cal[:, 0, 0].all()
    assert cal[:, :, 0, list(SPEEDS).index(15.0) :].all()
    assert cal[list(clf.models).index("good"), 0].all()
    for fs, names in FEATURE_SETS.items():
        s = doc["sets"][fs]
        assert tuple(s["features"]) == names and set(s["classes"]) == set(CLASSIFIER_CLASSES)
        k = len(names)
        sub = Classifier(doc, feature_set=fs)
        for c in CLASSIFIER_CLASSES:
            m = sub.models[c]
            assert m.mean.shape == (sub.n_cells, 3, k)
            ok = sub.calibrated[list(sub.models).index(c)]
            cov = m.cov[ok]
            assert np.all(np.linalg.eigvalsh(cov) > 0)  # positive definite where calibrated
            np.testing.assert_allclose(cov, np.swapaxes(cov, -1, -2), rtol=1e-12)
        # the mean true friction of each class's runs: Table 1's mu0 (good: dry and wet)
        mu = {c: s["classes"][c]["mu_true"] for c in CLASSIFIER_CLASSES}
        assert mu["good"] == pytest.approx((POLACH["dry"].mu0 + POLACH["wet"].mu0) / 2, rel=0.01)
        assert mu["low"] == pytest.approx(POLACH["low"].mu0, rel=0.01)
        assert mu["vlow"] == pytest.approx(POLACH["vlow"].mu0, rel=0.01)


def test_shipped_calibration_classifies_the_papers_static_runs():
    """Full scale, dry and very low, 20 m/s, the paper's track (seed 2012; calibrated on
    seeds 101-104), odometry 7 m out, through KBF, sync, lsq and the classifier.

    Asserted: at least 95 % of the windows after SETTLE_S (15 s) are right (the issue's
    per-class target) and none is the other class (a wrong answer is worse than unknown).
    Measured: 150 of 150 windows right for both."""
    clf = Classifier.load(feature_set="with_track")
    cases = [Case("full", "dry"), Case("full", "vlow")]
    from railgrip.estimation.chain import OPERATIONAL_NOISE

    runs = run_cases(cases, noise=OPERATIONAL_NOISE, noise_seed=9)
    for pr in process(runs, offsets=[7.0, -7.0], classifier=clf):
        want = LEVEL_CLASS[pr.case.level]
        late = [o for o in pr.results if o.t_ns / 1e9 >= SETTLE_S]
        assert len(late) == 150
        got = [o.adhesion_class for o in late]
        assert sum(g == want for g in got) / len(got) >= 0.95, (pr.case.label, got)
        assert set(got) <= {want, "unknown"}
        # process applied the offset (and its sign). Dry: within 0.014 m; very low: the
        # moment fit is biased in saturation, measured up to 0.87 m (test_adhesion).
        sync = [o.features["sync_offset_m"] for o in late]
        np.testing.assert_allclose(sync, pr.offset_m, atol=0.1 if pr.case.level == "dry" else 1.0)
        assert all(o.confidence >= 0.9 for o in late if o.adhesion_class == want)


def test_simulate_cases_is_seeded():
    cases = [Case("half", "low", speed_mps=25.0, seed=101), Case("half", "dry", seed=102)]
    runs_a, off_a = simulate_cases(cases, rng_seed=5)
    runs_b, off_b = simulate_cases(copy.deepcopy(cases), rng_seed=5)
    _, off_c = simulate_cases(cases, rng_seed=6)
    assert off_a == off_b and off_a != off_c
    assert all(abs(o) <= 20.0 for o in off_a + off_c)  # ODOMETRY_OFFSET_RANGE_M
    for a, b in zip(runs_a, runs_b, strict=True):
        np.testing.assert_array_equal(a.measured, b.measured)
    assert runs_a[0].measured.shape == (3000, 14)  # 30 s at 100 Hz
    assert not np.array_equal(runs_a[0].measured, runs_a[0].result.outputs[0])  # noisy
