"""What the inertial set's design model can observe (railgrip.reproduce.inertial_greybox):
closed forms for the unobservable static shift, and the rank tests' findings that
docs/NOTES.md "Inertial sensors" reports."""

from __future__ import annotations

import numpy as np

from railgrip.estimation import kbf
from railgrip.physics.params import DEFAULT_SETUP
from railgrip.reproduce.inertial_greybox import _design, observability
from railgrip.sensorsets import INERTIAL


def _vec(names, **kw):
    v = np.zeros(len(names))
    for k, x in kw.items():
        v[names.index(k)] = x
    return v


def test_a_common_lateral_shift_is_invisible_to_the_inertial_set():
    m = kbf.design_model(sensors=INERTIAL)
    shift = _vec(list(m.state_names), yFF=1.0, yFR=1.0, yBF=1.0, yV=1.0)
    # the suspension sees no relative displacement: nothing moves, no sensor reads anything
    np.testing.assert_allclose(m.A @ shift, 0.0, atol=1e-9)
    np.testing.assert_allclose(m.C @ shift, 0.0, atol=1e-9)


def test_with_the_gravitational_stiffness_a_creep_force_offset_hides_the_shift():
    A, C, names = _design(gravitational=True)  # scaled states
    scale = np.array([1e-3, 2e-2, 3e-4, 3e-3] * 3 + [1e-3, 2e-2] + [1e3, 1e3, 2e3, 2e3])
    kgy = DEFAULT_SETUP.contact.Kgy
    shift = _vec(list(names), yFF=1e-3, yFR=1e-3, yBF=1e-3, yV=1e-3)
    assert np.abs(A @ (shift / scale)).max() > 1e-3  # the shift alone now pulls the wheelsets
    hidden = shift + _vec(list(names), F_FF=kgy * 1e-3, F_FR=kgy * 1e-3)
    np.testing.assert_allclose(A @ (hidden / scale), 0.0, atol=1e-9)
    np.testing.assert_allclose(C @ (hidden / scale), 0.0, atol=1e-9)


def test_the_rank_tests_findings():
    obs = observability()
    plain, grav = obs["design"], obs["design + Kgy (y - d)"]
    assert (plain["rank"], plain["states"], grav["rank"]) == (13, 18, 14)
    # the unobservable part is static: the PBH test fails at the zero eigenvalues only
    assert plain["pbh_fails_at_abs_eigenvalue"] and max(plain["pbh_fails_at_abs_eigenvalue"]) < 1e-5
    assert plain["common_lateral_shift_unobservable"]
    for parts in (plain["unobservable_part"], grav["unobservable_part"]):
        for q in ("yFF", "psiFF", "F_FF", "M_FF"):
            assert parts[q] > 0.3, q
        for q in ("psiFF'", "yFF' - yBF'"):
            assert parts[q] < 1e-6, q
    assert plain["unobservable_part"]["F_FF + F_FR"] < 1e-6
