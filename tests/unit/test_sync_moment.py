"""Fine registration by the yaw-moment creep model (estimation/sync.refine_offset_by_moment).

Paper eq. 37 (docs/MODEL.md "Creepages", linear limit): the front wheelset's combined yaw moment is
algebraic in the irregularity under it now,

    M = -kc (y - d(x_true)) - kd psi',   kc = 2 l lambda f11 / r0,   kd = 2 l^2 f11 / V,

so the d(x + delta) that best explains M beside y and psi' gives the registration without
the dynamic lag of the y-d correlation. Data here: y and psi' of the front wheelset from the
simulator (noise free, realistic motion), d from ``track.synthesize`` (via ``case_track``),
M from eq. 37 itself with Kalker's f11 (``ContactParams.f11_kalker``). Sign convention under
test: the returned ``delta_m`` is what to add to the given chainage, x_true = x_given + delta.
"""

import numpy as np
import pytest

from railgrip.estimation.sync import acquire_offset_by_moment, refine_offset_by_moment
from railgrip.physics.params import DEFAULT_SETUP
from railgrip.reproduce.runs import X_START_M, Case, case_track, run_cases

C, P = DEFAULT_SETUP.contact, DEFAULT_SETUP.vehicle
REACH_M = P.c + P.L  # [m] body centre to the front wheelset
DURATION_S = 20.0
WINDOW = 500  # [samples] 5 s at 100 Hz, the estimator's window
CASES = {
    "paper": Case("full", "dry"),  # 20 m/s, the paper's seed
    "double40": Case("double", "dry", speed_mps=40.0),
    "half15": Case("half", "dry", speed_mps=15.0),
}


class Window:
    """One 5 s window of the front wheelset: true chainage, y, psi', d and eq. 37's M."""

    def __init__(self, run, case, k0):
        sl = slice(k0, k0 + WINDOW)
        self.track = case_track(case, DURATION_S)
        self.x_true = X_START_M + run.result.s_m[0, sl] + REACH_M
        state = run.result.state[0, sl]
        self.y, self.psi_dot = state[:, 0], state[:, 15]
        f11 = C.f11_kalker
        kc = 2 * P.l * C.conicity * f11 / C.r0
        kd = 2 * P.l**2 * f11 / case.speed_mps
        self.M = -kc * (self.y - self.track.d_at(self.x_true)) - kd * self.psi_dot


@pytest.fixture(scope="module")
def windows():
    runs = run_cases(list(CASES.values()), duration_s=DURATION_S)
    return {
        (name, k0): Window(run, case, k0)
        for (name, case), run in zip(CASES.items(), runs, strict=True)
        for k0 in (500, 1000, 1500)
    }


@pytest.mark.parametrize("delta", [-3.1, -0.73, 0.0, 0.42, 2.6])
@pytest.mark.parametrize("name", list(CASES))
def test_recovers_a_known_registration_error(windows, name, delta):
    # Measured: error <= 1.4 mm over 162 windows (6 seeds x 3 scales x 3 speeds); 1 cm is
    # the brief's tolerance, a fifth of the 5 cm search grid.
    for k0 in (500, 1000, 1500):
        w = windows[(name, k0)]
        fit = refine_offset_by_moment(w.x_true - delta, w.y, w.psi_dot, w.M, w.track.d_at)
        assert fit.ok, (name, k0, fit)
        assert fit.delta_m == pytest.approx(delta, abs=0.01), (name, k0)
        assert fit.gain > 0.99  # exact model: d explains all of M beyond y and psi'


def test_sign_convention_delta_is_added_to_the_given_chainage(windows):
    w = windows[("paper", 1000)]
    ahead = refine_offset_by_moment(w.x_true + 1.5, w.y, w.psi_dot, w.M, w.track.d_at)
    behind = refine_offset_by_moment(w.x_true - 1.5, w.y, w.psi_dot, w.M, w.track.d_at)
    assert ahead.delta_m == pytest.approx(-1.5, abs=0.01)
    assert behind.delta_m == pytest.approx(+1.5, abs=0.01)
    # x_given + delta is the true chainage
    np.testing.assert_allclose(w.x_true + 1.5 + ahead.delta_m, w.x_true, atol=0.01)


def test_noisy_moment_still_registers(windows):
    # KBF moment estimates have R^2 ~ 0.998 (chain.py), i.e. noise ~5 % of std(M). Measured
    # with 5 % white noise: error <= 1.9 cm over 162 windows, gain >= 0.994.
    rng = np.random.default_rng(5)
    for (name, k0), w in sorted(windows.items()):
        M = w.M + 0.05 * np.std(w.M) * rng.standard_normal(w.M.size)
        fit = refine_offset_by_moment(w.x_true - 1.0, w.y, w.psi_dot, M, w.track.d_at)
        assert fit.ok, (name, k0)
        assert fit.delta_m == pytest.approx(1.0, abs=0.03), (name, k0)
        assert 0.98 < fit.gain <= 1.0 + 1e-12


def test_gain_is_the_partial_r2_of_d_with_the_physical_sign(windows):
    """Independent implementation: for each grid offset, regress M on [y, psi', 1] and on
    [y, psi', 1, d(x + delta)] with lstsq; the gain is the fraction of the first residual
    sum of squares that d removes, maximised over offsets where d's coefficient is > 0."""
    w = windows[("double40", 1000)]
    rng = np.random.default_rng(11)
    M = w.M + 0.2 * np.std(w.M) * rng.standard_normal(w.M.size)
    x = w.x_true - 0.8
    search, grid = 2.0, 0.05
    fit = refine_offset_by_moment(x, w.y, w.psi_dot, M, w.track.d_at, search_m=search, grid_m=grid)
    deltas = np.arange(-search, search + 0.5 * grid, grid)
    B = np.column_stack([w.y, w.psi_dot, np.ones_like(w.y)])
    r0 = M - B @ np.linalg.lstsq(B, M, rcond=None)[0]
    best, j_best = -1.0, -1
    for j, dl in enumerate(deltas):
        A = np.column_stack([B, w.track.d_at(x + dl)])
        theta = np.linalg.lstsq(A, M, rcond=None)[0]
        r1 = M - A @ theta
        partial_r2 = 1.0 - (r1 @ r1) / (r0 @ r0)
        if theta[3] > 0 and partial_r2 > best:
            best, j_best = partial_r2, j
    assert fit.gain == pytest.approx(best, rel=1e-9)
    assert abs(fit.delta_m - deltas[j_best]) <= 0.5 * grid + 1e-12  # parabola within a cell
    assert fit.delta_m == pytest.approx(0.8, abs=0.05)


@pytest.mark.parametrize("level_m", [0.0, 1e-3])
def test_flat_irregularity_is_not_ok(windows, level_m):
    # A constant d is in the span of the intercept: nothing left to explain M with.
    w = windows[("paper", 1000)]
    fit = refine_offset_by_moment(
        w.x_true, w.y, w.psi_dot, w.M, lambda x: np.full(np.shape(x), level_m)
    )
    assert not fit.ok
    assert fit.gain < 0.01


def test_irregularity_of_another_track_is_not_ok(windows):
    # d of an unrelated realisation: measured gain <= 0.13 over 162 windows (min_gain 0.2).
    from railgrip.physics.track import synthesize

    for (name, k0), w in sorted(windows.items()):
        case = CASES[name]
        other = synthesize("other", w.track.x_end_m - w.track.x0_m, seed=77, scale=case.scale)
        fit = refine_offset_by_moment(w.x_true, w.y, w.psi_dot, w.M, other.d_at)
        assert not fit.ok, (name, k0, fit)


def test_registration_beyond_the_search_is_not_ok(windows):
    # 6 m error, +/- 4 m search: the peak is outside (measured: not ok in 162 of 162 windows).
    for (name, k0), w in sorted(windows.items()):
        fit = refine_offset_by_moment(w.x_true - 6.0, w.y, w.psi_dot, w.M, w.track.d_at)
        assert not fit.ok, (name, k0, fit)


def test_wrong_sign_moment_at_the_true_registration_is_not_ok(windows):
    # -M: d's coefficient is negative at the true registration. With delta = 0 the
    # anti-correlated lobe of d (about half a kinematic wavelength away) is outside the
    # +/- 4 m search; measured: not ok in 162 of 162 windows.
    for (name, k0), w in sorted(windows.items()):
        fit = refine_offset_by_moment(w.x_true, w.y, w.psi_dot, -w.M, w.track.d_at)
        assert not fit.ok, (name, k0, fit)


def test_wrong_sign_moment_is_not_ok_when_the_search_reaches_the_anticorrelated_lobe(windows):
    # Paper case, window 10-15 s, registration error 2.5 m: the fit returns ok=True,
    # delta = -2.73 m, gain 0.30 (in a scan, 21 of 162 windows with |error| in 1-3 m).
    w = windows[("paper", 1000)]
    fit = refine_offset_by_moment(w.x_true - 2.5, w.y, w.psi_dot, -w.M, w.track.d_at)
    assert not fit.ok, fit


def test_track_on_another_grid_is_read_resampled_at_the_search_step(windows):
    # The scan reads d on a table of step grid_m (0.05 m): exact for railgrip's 0.1 m
    # grids (the test above, 1e-9), the track resampled for a grid that is not a multiple
    # of it. Here the same alignment on a 0.07 m grid: the fit against the independent
    # point-by-point lstsq scan of the test above, within the resampling error.
    from railgrip.physics.track import Track

    w = windows[("paper", 1000)]
    tr = w.track
    grid07 = tr.x0_m + 0.07 * np.arange(int((tr.x_end_m - tr.x0_m) / 0.07))
    coarse = Track("r07", float(grid07[0]), 0.07, tr.d_at(grid07))
    fit = refine_offset_by_moment(w.x_true - 0.6, w.y, w.psi_dot, w.M, coarse.d_at)
    deltas = np.arange(-4.0, 4.0 + 0.025, 0.05)
    B = np.column_stack([w.y, w.psi_dot, np.ones_like(w.y)])
    r0 = w.M - B @ np.linalg.lstsq(B, w.M, rcond=None)[0]
    gains = []
    for dl in deltas:
        A = np.column_stack([B, coarse.d_at(w.x_true - 0.6 + dl)])
        theta = np.linalg.lstsq(A, w.M, rcond=None)[0]
        r1 = w.M - A @ theta
        gains.append(1.0 - (r1 @ r1) / (r0 @ r0) if theta[3] > 0 else 0.0)
    assert fit.ok
    assert fit.gain == pytest.approx(max(gains), abs=1e-3)
    assert fit.delta_m == pytest.approx(0.6, abs=0.01)


def test_non_finite_chainage_is_a_track_error(windows):
    from railgrip.errors import TrackError

    w = windows[("paper", 1000)]
    x = w.x_true.copy()
    x[7] = np.nan
    with pytest.raises(TrackError, match="not finite"):
        refine_offset_by_moment(x, w.y, w.psi_dot, w.M, w.track.d_at)


@pytest.mark.parametrize("delta", [-47.3, -8.6, 0.0, 21.45, 55.2])
def test_acquisition_by_moment_finds_an_offset_far_beyond_the_fine_search(windows, delta):
    w = windows[("paper", 1000)]
    got = acquire_offset_by_moment(
        w.x_true - delta, w.y, w.psi_dot, w.M, w.track.d_at, search_m=60.0
    )
    assert got.ok and got.gain > 0.99 and got.psr > 2.0
    assert got.delta_m == pytest.approx(delta, abs=0.03)
    # the fine search cannot reach it: its peak sits elsewhere or on its edge
    fine = refine_offset_by_moment(w.x_true - delta, w.y, w.psi_dot, w.M, w.track.d_at)
    assert delta == 0.0 or not (fine.ok and abs(fine.delta_m - delta) < 0.5)


def test_acquisition_by_moment_refuses_a_periodic_track():
    # d a pure 12 m sinusoid: every whole wavelength explains M as well, no distinct peak
    x = np.linspace(300.0, 500.0, WINDOW)
    rng = np.random.default_rng(3)
    y = 1e-3 * rng.standard_normal(x.size)
    psi_dot = 1e-2 * rng.standard_normal(x.size)

    def d(u):
        return 1e-3 * np.sin(2 * np.pi * np.asarray(u) / 12.0)

    M = 1e6 * (d(x + 2.0) - y)
    got = acquire_offset_by_moment(x, y, psi_dot, M, d, search_m=60.0)
    assert got.gain > 0.99  # explained, but not uniquely
    assert got.psr == pytest.approx(1.0, abs=0.05) and not got.ok
