"""The estimator in normal service: the minimum speed, speed following, curves.

Records and the picture: a window that is not estimating (``AdhesionEstimate.estimating``
False) carries no class and is no evidence for the network picture.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from railgrip.services import trackstore

from railgrip.errors import MessageError
from railgrip.estimation import chain
from railgrip.estimation.adhesion import CurvingBias
from railgrip.estimation.classify import _speed_weights
from railgrip.estimation.kbf import estimate
from railgrip.estimation.lsq import GreyBoxWindow
from railgrip.fleet.network import NetworkPicture
from railgrip.io.bus import Request
from railgrip.io.codec import decode, encode
from railgrip.io.trackclient import TrackClient
from railgrip.physics.journey import Journey
from railgrip.physics.params import DEFAULT_SETUP
from railgrip.physics.profile import SpeedProfile
from railgrip.physics.sensors import Odometry
from railgrip.physics.simulate import SimConfig, simulate
from railgrip.physics.track import Curve, TrackSet, save, synthesize, with_curves
from railgrip.records import AdhesionEstimate, CreepEstimate, TrackChunk

BASE = dict(
    fleet="f",
    train="t",
    seq=0,
    route="r",
    direction=1,
    t_ns=10**9,
    window_s=5.0,
    from_m=100.0,
    to_m=100.0,
    speed_mps=0.0,
    adhesion_class="unknown",
    mu_estimate=None,
    confidence=0.0,
    features={},
)


def test_estimating_is_off_the_wire_when_true_and_round_trips_when_false():
    on = AdhesionEstimate(**BASE)
    off = AdhesionEstimate(**BASE, estimating=False)
    assert on.estimating is True
    assert b"estimating" not in encode(on)  # bytes of an estimating window as before the field
    assert decode(encode(off), AdhesionEstimate).estimating is False
    assert decode(encode(on), AdhesionEstimate).estimating is True
    assert "estimating" not in on.to_jsonable() and off.to_jsonable()["estimating"] is False


@pytest.mark.parametrize(
    "change",
    [
        {"adhesion_class": "low", "mu_estimate": 0.05, "confidence": 0.99},
        {"confidence": 0.5},
        {"mu_estimate": 0.2},
    ],
)
def test_a_window_not_estimating_carries_no_class(change):
    with pytest.raises(MessageError) as err:
        AdhesionEstimate(**{**BASE, **change}, estimating=False)
    assert err.value.reason == "bad_value" and "not estimating" in str(err.value)


def test_estimating_must_be_a_bool():
    with pytest.raises(MessageError) as err:
        AdhesionEstimate(**BASE, estimating=1)
    assert err.value.reason == "bad_type"


def test_the_picture_takes_no_evidence_from_a_window_not_estimating():
    pic = NetworkPicture({"r": 500.0})
    assert pic.observe(AdhesionEstimate(**{**BASE, "to_m": 200.0}, estimating=False)) == []
    assert pic.stats["not_estimating"] == 1
    assert pic.stats["informative"] == 0 and pic.stats["unknown"] == 0
    # the same span classed "low" at full confidence is evidence
    low = {**BASE, "to_m": 200.0, "adhesion_class": "low", "mu_estimate": 0.05}
    assert pic.observe(AdhesionEstimate(**{**low, "confidence": 1.0}))
    assert pic.stats["informative"] == 1


# --------------------------------------------------------------------------------------
# The track store carries curvature and cant by chainage, like d(x)
# --------------------------------------------------------------------------------------


def _curved_track():
    base = synthesize("c", 3000.0, seed=11, scale="full")
    curve = Curve(from_m=800.0, to_m=2200.0, radius_m=1200.0, cant_m=0.1, transition_m=100.0)
    return with_curves(base, [curve])


def test_track_chunks_carry_curvature_and_cant_from_the_track_file(tmp_path):
    path = tmp_path / "tracks.npz"
    curved = _curved_track()
    save([curved, synthesize("s", 1000.0, seed=12)], path)
    store = trackstore.StoreState.load([path])
    client = TrackClient(trackstore.local_query(store), "f")
    x = np.array([500.0, 850.0, 1500.0, 2150.0])  # straight, transition, curve, transition
    client.fetch("c", 0.0, 2999.0)
    kappa, cant = client.cached_geometry("c", x)
    np.testing.assert_array_equal(kappa, curved.curvature_at(x))
    np.testing.assert_array_equal(cant, curved.cant_at(x))
    assert kappa[0] == 0.0 and kappa[2] == pytest.approx(1 / 1200.0) and cant[2] == 0.1
    assert 0.0 < kappa[1] < kappa[2]  # halfway along the entry transition: half
    assert kappa[1] == pytest.approx(0.5 / 1200.0)
    # a straight route's chunk carries neither (empty arrays on the wire), read as None
    ((_, chunk),) = trackstore.answer(
        store, Request("railgrip/f/track/s", {"from_m": "0", "to_m": "500"})
    )
    assert chunk.curvature_per_m.shape == (0,) and chunk.cant_m.shape == (0,)
    client.fetch("s", 0.0, 500.0)
    assert client.cached_geometry("s", np.array([100.0])) is None
    # the chunk of a curve carries both on d's grid, and the codec round-trips them
    ((_, chunk),) = trackstore.answer(
        store, Request("railgrip/f/track/c", {"from_m": "1000", "to_m": "1100"})
    )
    back = decode(encode(chunk), TrackChunk)
    assert back.curvature_per_m.shape == back.d_m.shape == back.cant_m.shape
    np.testing.assert_array_equal(back.cant_m, np.full(back.d_m.shape, 0.1))
    # the offline lookup gives the same
    kappa2, cant2 = TrackSet([curved]).geometry("c", x)
    np.testing.assert_array_equal(kappa2, kappa)
    np.testing.assert_array_equal(cant2, cant)


def test_a_chunk_with_curvature_of_another_length_is_refused():
    with pytest.raises(MessageError) as err:
        TrackChunk.sealed(
            route="c", x0_m=0.0, dx_m=0.1, d_m=np.zeros(5), source="t", curvature_per_m=np.zeros(4)
        )
    assert err.value.reason == "bad_shape"


# --------------------------------------------------------------------------------------
# Following the speed sample by sample
# --------------------------------------------------------------------------------------


def test_greybox_follows_the_speed_sample_by_sample():
    # forces made by the linear creep model (eq. 36-37) at a speed ramping 10 -> 30 m/s in
    # the window: the speed-normalised regression recovers f11 and f22 exactly, the paper's
    # form (one window speed) does not
    rng = np.random.default_rng(5)
    n = 500
    V = np.linspace(10.0, 30.0, n)
    y, yd, psi, psid, d = (rng.normal(0, s, n) for s in (1e-3, 1e-2, 1e-3, 1e-2, 1e-3))
    f11, f22 = 7.5e6, 6.8e6
    p = DEFAULT_SETUP
    r0, l, lam = p.contact.r0, p.vehicle.l, p.contact.conicity
    F = 2 * f22 * psi - 2 * f22 * yd / V
    M = -2 * l * lam * f11 / r0 * (y - d) - 2 * l * l * f11 * psid / V
    sample = GreyBoxWindow.from_setup(window=n, average=1, speed_normalised=True)
    out = sample.push(F, M, y, yd, psi, psid, d, V)
    assert out["f22"] == pytest.approx(f22, rel=1e-9) and out["f11"] == pytest.approx(f11, rel=1e-9)
    constant = GreyBoxWindow.from_setup(window=n, average=1).push(F, M, y, yd, psi, psid, d, V)
    assert abs(constant["f22"] / f22 - 1) > 0.02  # the window-constant form is biased


def test_classifier_calibration_follows_the_speed_samples():
    clf = chain.load_classifier()
    speeds = clf.speeds
    lo, hi = speeds[2], speeds[3]  # two neighbouring calibrated speeds
    # a window half at one cell's speed, half at the next: the mean of the two cells' weights
    w = np.empty(speeds.size)
    _speed_weights(speeds, np.r_[np.full(50, lo), np.full(50, hi)], w)
    assert w[2] == pytest.approx(0.5) and w[3] == pytest.approx(0.5) and w.sum() == pytest.approx(1)
    # one speed: the two weights of its bracket, as a number or as constant samples
    _speed_weights(speeds, np.array([0.25 * lo + 0.75 * hi]), w)
    assert (w[2], w[3]) == pytest.approx((0.25, 0.75))
    feats = {"f22": 6.5e6, "mu_fit": 0.3, "saturation": 0.001, "excitation_m": 1e-3}
    assert clf.classify(feats, 22.0) == clf.classify(feats, np.full(200, 22.0))
    # out of the calibrated range for any sample: unknown
    assert clf.classify(feats, np.r_[np.full(10, 22.0), [speeds[-1] + 1.0]])[0] == "unknown"


# --------------------------------------------------------------------------------------
# Simulated service: a stop at a station, a curve
# --------------------------------------------------------------------------------------

X_START_M = 100.0  # [m] chainage of the body centre at t = 0
REACH_M = DEFAULT_SETUP.vehicle.c + DEFAULT_SETUP.vehicle.L  # [m] body centre to FF


@dataclasses.dataclass
class Service:
    res: object  # SimResult of the one train
    X: np.ndarray  # (T, 18) KBF estimates
    frames: list  # its CreepEstimates, 10 samples each
    answers: list  # every frame's AdhesionEstimate (report_every_s 0)


def _answers(est, frames) -> list:
    return [o for o in (est.push(c) for c in frames) if o is not None]


def _serve(track, profile, duration_s, *, level="dry", offset_m=6.0, seed=4) -> Service:
    j = Journey(track, X_START_M, 1, None, duration_s, level, profile=profile)
    res = simulate([j.vehicle_run()], SimConfig(duration_s=duration_s, rate_hz=100.0))
    measured = chain.OPERATIONAL_NOISE.apply(res.outputs[0], np.random.default_rng(seed))
    X = estimate(chain.operational_filter(100.0), measured[None])[0]
    _, x_tag, v_tag = Odometry(offset_m).tag(res.s_m[0], res.v_mps[0], X_START_M, 1)
    frames = [
        CreepEstimate(
            fleet="f",
            train="t",
            seq=q,
            t0_ns=k * 10_000_000,
            rate_hz=100.0,
            route=track.route,
            direction=1,
            chainage_m=x_tag[k : k + 10],
            speed_mps=v_tag[k : k + 10],
            x=X[k : k + 10],
            sensor_seq=q,
        )
        for q, k in enumerate(range(0, X.shape[0], 10))
    ]
    est = chain.make_estimator(chain.load_classifier(), TrackSet([track]), every_frame=True)
    return Service(res, X, frames, _answers(est, frames))


#: 15 m/s for 300 m (the synchronisation locks), braking at 0.8 m/s^2 to a stand, 8 s at
#: the station, away at 0.8 m/s^2 to 15 m/s
STOP_T_S = (0.0, 20.0, 38.75, 46.75, 65.5)
STOP_S_M = (0.0, 300.0, 440.625, 440.625, 581.25)
STOP_PROFILE = SpeedProfile(STOP_T_S, STOP_S_M, (15.0, 15.0, 0.0, 0.0, 15.0), (0, -0.8, 0, 0.8, 0))


@pytest.fixture(scope="module")
def station_stop():
    track = synthesize("stop", 1200.0, seed=21, scale="full")
    return _serve(track, STOP_PROFILE, 72.0)


def test_a_train_at_a_station_is_not_estimating_and_never_low(station_stop):
    sv = station_stop
    v = sv.res.v_mps[0]
    x_stand = X_START_M + STOP_S_M[2] + REACH_M  # FF's true chainage at the stand
    min_v = chain.ESTIMATOR_CONFIG.min_speed_mps
    for o in sv.answers:
        k = round(o.t_ns / 1e7)
        if v[k] < min_v:  # the newest sample is too slow: not estimating, no class
            assert not o.estimating and o.adhesion_class == "unknown" and o.mu_estimate is None
        if o.adhesion_class in ("low", "vlow"):
            assert min(abs(o.from_m - x_stand), abs(o.to_m - x_stand)) > 50.0
    standing = [o for o in sv.answers if v[round(o.t_ns / 1e7)] == 0.0]
    assert len(standing) >= 79  # every 10-sample frame of the 8 s at the station answered
    assert all(not o.estimating for o in standing)
    assert all(o.from_m == pytest.approx(x_stand, abs=0.3) for o in standing)  # synchronised
    # dry rail: nothing low anywhere on the run
    assert not [o for o in sv.answers if o.adhesion_class in ("low", "vlow")]


def test_a_classified_window_within_100_m_of_departure(station_stop):
    sv = station_stop
    x_depart = X_START_M + STOP_S_M[3] + REACH_M
    t_depart_ns = STOP_T_S[3] * 1e9
    after = [o for o in sv.answers if o.t_ns > t_depart_ns]
    first = next(o for o in after if o.adhesion_class != "unknown")
    assert first.estimating and first.adhesion_class == "good"
    assert first.to_m - x_depart <= 100.0
    # the windows started afresh: the first window with features starts after the departure
    first_f22 = next(o for o in after if o.features["f22"] is not None)
    assert first_f22.from_m > x_depart


CURVE = Curve(from_m=500.0, to_m=1900.0, radius_m=1200.0, cant_m=0.1, transition_m=100.0)
CURVE_V = 35.0  # [m/s]: cant deficiency 35^2 / 1200 - 9.81 * 0.1 / (2 l) = 0.36 m/s^2


@pytest.fixture(scope="module")
def curve_run():
    track = with_curves(synthesize("curve", 2200.0, seed=22, scale="full"), [CURVE])
    return track, _serve(track, SpeedProfile.constant(CURVE_V), 1800.0 / CURVE_V)


def _body(res, lo=CURVE.from_m + CURVE.transition_m + 50.0, hi=CURVE.to_m - CURVE.transition_m):
    x_ff = X_START_M + res.s_m[0] + REACH_M
    return (x_ff > lo) & (x_ff < hi)


def test_the_filter_carries_the_curves_steady_forces_as_curving_bias_says(curve_run):
    _, sv = curve_run
    sel = _body(sv.res)
    Fb, Mb = CurvingBias(DEFAULT_SETUP)(1 / CURVE.radius_m, CURVE.cant_m, CURVE_V)
    dF = sv.X[sel, 14].mean() - sv.res.force_y_N[0, sel, 0].mean()
    dM = sv.X[sel, 16].mean() - sv.res.moment_z_Nm[0, sel, 0].mean()
    assert abs(Fb) > 500 and abs(Mb) > 5000  # the steady forces are not small
    assert dF == pytest.approx(float(Fb), rel=0.03)
    assert dM == pytest.approx(float(Mb), rel=0.03)


def test_a_curve_on_dry_rail_is_not_read_as_low_adhesion(curve_run):
    track, sv = curve_run
    in_curve = [o for o in sv.answers if o.from_m > CURVE.from_m and o.features["mu_fit"]]
    assert len(in_curve) > 300  # 35 s of frames in the curve
    assert not [o for o in sv.answers if o.adhesion_class in ("low", "vlow")]
    # with curvature and cant the friction fit finds dry rail (Table 1's mu0 0.55) in the curve
    mu = np.array([o.features["mu_fit"] for o in in_curve])
    assert np.median(mu) > 0.4
    # without them (the same track, read as d(x) alone) the curve's steady forces look like
    # a saturated contact of low friction
    blind = chain.make_estimator(None, lambda route, x: track.d_at(x), every_frame=True)
    assert blind.geometry is None
    seen = [o for o in _answers(blind, sv.frames) if o.from_m > CURVE.from_m]
    mu_blind = np.array([o.features["mu_fit"] for o in seen if o.features["mu_fit"]])
    assert np.median(mu_blind) < 0.2


def test_a_standing_train_answers_not_estimating_at_the_streaming_interval():
    # the streaming chain's estimator (an answer every REPORT_EVERY_S): 3 s standing, then
    # 3 s at 20 m/s; frames of zero states (no simulation needed for the bookkeeping)
    track = synthesize("r", 1000.0, seed=3)
    est = chain.make_estimator(chain.load_classifier(), TrackSet([track]))
    v = np.r_[np.zeros(300), np.full(300, 20.0)]
    x = 300.0 + np.cumsum(v) / 100.0
    answers = []
    for q, k in enumerate(range(0, 600, 10)):
        frame = CreepEstimate(
            fleet="f",
            train="t",
            seq=q,
            t0_ns=k * 10_000_000,
            rate_hz=100.0,
            route="r",
            direction=1,
            chainage_m=x[k : k + 10],
            speed_mps=v[k : k + 10],
            x=np.zeros((10, 18)),
            sensor_seq=q,
        )
        if (o := est.push(frame)) is not None:
            answers.append(o)
    # one answer every 0.5 s while standing and while the windows refill (5 s > 3 s)
    assert [o.t_ns for o in answers] == [round((0.09 + 0.5 * i) * 1e9) for i in range(12)]
    assert [o.seq for o in answers] == list(range(12))
    assert all(not o.estimating and o.adhesion_class == "unknown" for o in answers)
    assert answers[0].from_m == answers[0].to_m == pytest.approx(300.0 + REACH_M)
    assert answers[0].speed_mps == 0.0 and answers[-1].speed_mps == 20.0


#: a curve the train starts in: 1500 m, 100 mm cant at 40 m/s (0.41 m/s^2 cant deficiency),
#: its entry transition behind the train
START_CURVE = Curve(from_m=0.0, to_m=1400.0, radius_m=1500.0, cant_m=0.1, transition_m=90.0)


def test_a_train_starting_in_a_curve_on_very_low_rail_acquires_the_synchronisation():
    """On very low rail the curve's steady creepage saturates the front wheelset's contact:
    its y follows d too loosely for the coarse correlation (it never acquires here), and the
    moment fit over the coarse search locks the fine model instead, at the odometry offset."""
    track = with_curves(synthesize("vcurve", 1400.0, seed=23, scale="full"), [START_CURVE])
    offset = 6.0  # [m] the odometry's
    sv = _serve(track, SpeedProfile.constant(40.0), 20.0, level="vlow", offset_m=offset)
    synced = [o for o in sv.answers if o.features["sync_offset_m"] is not None]
    assert synced, "never synchronised"
    x_lock = X_START_M + sv.res.s_m[0, round(synced[0].t_ns / 1e7)] + REACH_M
    assert x_lock - X_START_M < 560.0  # within 14 s of running
    got = np.array([o.features["sync_offset_m"] for o in synced])
    # the moment fit's registration, within its gate of the truth
    assert np.all(np.abs(got - offset) < 1.5), (got.min(), got.max())
    assert sum(o.features["f22"] is not None for o in sv.answers) >= 20
