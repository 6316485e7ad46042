"""Why the with-track features fail on the inertial set: what the grey box needs, what the
filter can observe, and how good y - d must be (docs/NOTES.md "Inertial sensors").

- :func:`observability`: the unobservable subspace of the inertial set's design model (no
  pseudo-measurements, no bias states), with and without the lateral gravitational stiffness
  on y - d (the track's d(x) then a known input), by the Kalman rank and the PBH test, and
  which single states or combinations it leaves unobservable.
- :func:`state_table`: R^2 of the filter's estimates of the grey box's inputs (eq. 38: psiFF,
  yFF', F_FF; eq. 39: yFF - d, psiFF', M_FF), whole-run and band-passed, with the MEMS parts
  and with exact channels; beside them the band-passed double integral of the axle-box
  accelerometers.
- :func:`pseudo_sweep`: the same with the filter's yFF pseudo-measurement loosened.
- :func:`eq39_table`: f11 of eq. 39 per 5 s window with y - d from the truth, the filter and
  the accelerometers, and with the truth plus a fraction of the accelerometers' error.

``python -m railgrip.reproduce.inertial_greybox OUT.json`` writes all three (a few minutes).
"""

from __future__ import annotations

import json
import sys

import numpy as np
import scipy.signal as ss

from railgrip.estimation import kbf
from railgrip.estimation.inertial import OPERATIONAL, operational_filter
from railgrip.estimation.lsq import greybox_parts
from railgrip.physics.params import DEFAULT_SETUP
from railgrip.physics.sensors import MemsSensors, channel_truth
from railgrip.physics.vehicle import front_half
from railgrip.records import LEVELS
from railgrip.sensorsets import INERTIAL

#: [Hz] the band of the band-passed comparisons (4th-order Butterworth, forwards and back)
BAND_HZ = (0.3, 20.0)
RATE_HZ = 100.0
#: typical magnitude of each design state (its scaling for the rank tests): displacement 1 mm,
#: lateral rate 2 cm/s, yaw 0.3 mrad, yaw rate 3 mrad/s, forces 1 kN, moments 2 kN m
STATE_SCALE = np.array([1e-3, 2e-2, 3e-4, 3e-3] * 3 + [1e-3, 2e-2] + [1e3, 1e3, 2e3, 2e3])
#: the functionals whose observability :func:`observability` reports
FUNCTIONALS = {
    "yFF": {"yFF": 1},
    "yFF - yBF": {"yFF": 1, "yBF": -1},
    "yFF'": {"yFF'": 1},
    "yFF' - yBF'": {"yFF'": 1, "yBF'": -1},
    "psiFF": {"psiFF": 1},
    "psiFF - psiBF": {"psiFF": 1, "psiBF": -1},
    "psiFF'": {"psiFF'": 1},
    "F_FF": {"F_FF": 1},
    "F_FF + F_FR": {"F_FF": 1, "F_FR": 1},
    "M_FF": {"M_FF": 1},
}


def _unobservable(A: np.ndarray, C: np.ndarray, tol: float = 1e-8) -> np.ndarray:
    """An orthonormal basis (n, k) of the unobservable subspace of (A, C) in scaled states."""
    n = A.shape[0]
    As = A / np.abs(np.linalg.eigvals(A)).max()
    blocks = [C]
    for _ in range(1, n):
        blocks.append(blocks[-1] @ As)
    O = np.vstack(blocks)
    O = O / np.linalg.norm(O, axis=1, keepdims=True).clip(1e-300)
    _, s, vh = np.linalg.svd(O)
    r = int(np.sum(s > tol * s[0]))
    return vh[r:].T


def _pbh_eigenvalues(A: np.ndarray, C: np.ndarray, tol: float = 1e-9) -> list[float]:
    """|lambda| of the eigenvalues of A at which [lambda I - A; C] loses rank."""
    n = A.shape[0]
    out = []
    for lam in np.unique(np.round(np.linalg.eigvals(A), 8)):
        sv = np.linalg.svd(np.vstack([lam * np.eye(n) - A, C]), compute_uv=False)
        if np.sum(sv > tol * sv[0]) < n:
            out.append(float(abs(lam)))
    return out


def _design(gravitational: bool):
    """(A, C, state names) of the inertial design in scaled states; ``gravitational`` adds
    -Kgy y to each wheelset's lateral equation (the force state then the creep part alone,
    d(x) a known input, which no observability test sees)."""
    m = kbf.design_model(sensors=INERTIAL)
    A, C = m.A.copy(), m.C.copy()
    if gravitational:
        fh = front_half(DEFAULT_SETUP)
        Minv = np.linalg.inv(fh.M)
        for y in ("yFF", "yFR"):
            i = m.state_names.index(y)
            A[i + 1, i] -= DEFAULT_SETUP.contact.Kgy * Minv[fh.index(y), fh.index(y)]
        for j, ch in enumerate(INERTIAL.channels):
            if ch.derivative == 2:  # an accelerometer reads its DOF's equation of motion
                i = m.state_names.index(ch.dof)
                C[j, : A.shape[0]] = ch.gain * A[i + 1]
    S = np.diag(STATE_SCALE)
    return np.linalg.inv(S) @ A @ S, C @ S, m.state_names


def observability() -> dict:
    """Rank, the eigenvalues where the PBH test fails and each functional's part in the
    unobservable subspace (0: observable; near 1: wholly unobservable), without and with the
    gravitational stiffness."""
    out = {}
    for name, grav in (("design", False), ("design + Kgy (y - d)", True)):
        A, C, names = _design(grav)
        N = _unobservable(A, C)
        parts = {}
        for label, terms in FUNCTIONALS.items():
            c = np.zeros(A.shape[0])
            for state, w in terms.items():
                c[names.index(state)] = w
            cs = c * STATE_SCALE
            parts[label] = round(float(np.linalg.norm(N.T @ (cs / np.linalg.norm(cs)))), 3)
        shift = np.zeros(A.shape[0])
        for y in ("yFF", "yFR", "yBF", "yV"):
            shift[names.index(y)] = 1.0
        s = shift / STATE_SCALE
        s /= np.linalg.norm(s)
        out[name] = {
            "rank": int(A.shape[0] - N.shape[1]),
            "states": int(A.shape[0]),
            "pbh_fails_at_abs_eigenvalue": sorted({round(v, 6) for v in _pbh_eigenvalues(A, C)}),
            "common_lateral_shift_unobservable": bool(np.linalg.norm(s - N @ (N.T @ s)) < 1e-6),
            "unobservable_part": parts,
        }
    return out


def _bp(x: np.ndarray) -> np.ndarray:
    b, a = ss.butter(4, BAND_HZ, btype="band", fs=RATE_HZ)
    return ss.filtfilt(b, a, x)


def _r2(est: np.ndarray, truth: np.ndarray) -> float:
    return float(100.0 * (1.0 - np.var(est - truth) / np.var(truth)))


def _runs(levels, seed: int, scale: str = "full"):
    from railgrip.reproduce.runs import Case, run_cases

    cases = [Case(scale, lv, seed=seed) for lv in levels]
    return run_cases(cases, duration_s=30.0, rate_hz=500.0)


def _accel_y(Y: np.ndarray) -> np.ndarray:
    """yFF [m] in the band: the mean of the two front axle-box accelerometers, band-passed,
    integrated twice (band-passed after each integral)."""
    a = _bp(Y[:, :2].mean(axis=1))
    return _bp(np.cumsum(_bp(np.cumsum(a) / RATE_HZ)) / RATE_HZ)


def state_table(seed: int = 31, levels=("dry", "vlow")) -> dict:
    """R^2 [%] (whole run after 5 s / band-passed) of the grey box's inputs, full scale."""
    out = {}
    for lv, r in zip(levels, _runs(levels, seed), strict=True):
        res = r.result
        truth = channel_truth(res, INERTIAL)
        o, d = res.outputs[0, ::5], res.d_m[0, ::5, 0]
        F, M = res.force_y_N[0, ::5, 0], res.moment_z_Nm[0, ::5, 0]
        k = slice(500, None)
        row = {}
        for label, mems in (("mems", MemsSensors()), ("exact", MemsSensors(exact=INERTIAL.names))):
            Y = mems.measure(truth, RATE_HZ, np.random.default_rng(4500))
            X = kbf.estimate(OPERATIONAL.build(mems), Y)[0]
            pairs = {
                "yFF": (X[:, 0], o[:, 0]),
                "yFF - d": (X[:, 0] - d, o[:, 0] - d),
                "yFF'": (X[:, 1], o[:, 1]),
                "psiFF": (X[:, 2], o[:, 2]),
                "psiFF'": (X[:, 3], o[:, 3]),
                "F_FF": (X[:, 14], F),
                "M_FF": (X[:, 16], M),
            }
            row[label] = {
                q: [round(_r2(e[k], t[k]), 1), round(_r2(_bp(e)[k], _bp(t)[k]), 1)]
                for q, (e, t) in pairs.items()
            }
            if label == "mems":
                ya, kk = _accel_y(Y[0]), slice(500, -500)
                yb, db = _bp(o[:, 0]), _bp(d)
                row["accelerometers_band"] = {
                    "yFF": round(_r2(ya[kk], yb[kk]), 1),
                    "yFF - d": round(_r2(ya[kk] - db[kk], yb[kk] - db[kk]), 1),
                }
        for fc in (0.3, 1.0):
            b, a = ss.butter(4, fc, fs=RATE_HZ)
            s = (o[:, 0] - d)[k]
            row[f"yFF - d variance below {fc} Hz [%]"] = round(
                float(100 * np.var(ss.filtfilt(b, a, s - s.mean())) / np.var(s)), 1
            )
        out[lv] = row
    return out


def pseudo_sweep(seed: int = 31, levels=("dry", "vlow"), stds=(3e-3, 3e-2, 1e-1, 1.0)) -> dict:
    """R^2 [%] of yFF (whole run after 5 s and band-passed), yFF - d (band-passed), yFF' and
    M_FF with the tuned design's yFF pseudo-measurement at each std [m], full scale."""
    import dataclasses

    mems = MemsSensors()
    runs = _runs(levels, seed)
    data = []
    for k, r in enumerate(runs):
        Y = mems.measure(channel_truth(r.result, INERTIAL), RATE_HZ, np.random.default_rng(4500))
        data.append((levels[k], r.result, Y))
    out = {}
    for std in stds:
        f = dataclasses.replace(OPERATIONAL, pseudo_std_m=std).build(mems)
        row = {}
        for lv, res, Y in data:
            X = kbf.estimate(f, Y)[0]
            o, d, M = res.outputs[0, ::5], res.d_m[0, ::5, 0], res.moment_z_Nm[0, ::5, 0]
            k = slice(500, None)
            xb, yb, db = _bp(X[:, 0]), _bp(o[:, 0]), _bp(d)
            row[lv] = {
                "yFF": round(_r2(X[k, 0], o[k, 0]), 1),
                "yFF band": round(_r2(xb[k], yb[k]), 1),
                "yFF - d band": round(_r2(xb[k] - db[k], yb[k] - db[k]), 1),
                "yFF'": round(_r2(X[k, 1], o[k, 1]), 1),
                "M_FF": round(_r2(X[k, 16], M[k]), 1),
            }
        out[f"{std:g}"] = row
    return out


def _f11(yd, psid, M, V: float) -> list[float]:
    """f11 [N] of eq. 39-43 per 5 s window from 15 s, every 1 s (mean of f11a and f11b)."""
    cp, l = DEFAULT_SETUP.contact, DEFAULT_SETUP.vehicle.l
    out = []
    for w0 in range(1500, yd.size - 499, 100):
        sl = slice(w0, w0 + 500)
        th, *_ = np.linalg.lstsq(np.column_stack([yd[sl], psid[sl]]), M[sl], rcond=None)
        out.append(float(greybox_parts(np.ones(2), th, V, cp.r0, l, cp.conicity)["f11"]))
    return out


def eq39_table(seeds=(51, 52), levels=LEVELS, V: float = 20.0) -> dict:
    """f11 [MN] mean and std over the windows of ``seeds``, full scale, by the source of
    y - d (psi' and M from the filter but in the first row), and the R^2 [%] of y - d with a
    fraction alpha of the accelerometers' error added to the truth."""
    f = operational_filter()
    mems = MemsSensors()
    rows: dict[str, dict[str, list]] = {}
    r2s: dict[str, list] = {}
    for seed in seeds:
        for k, r in enumerate(_runs(levels, seed)):
            res = r.result
            Y = mems.measure(
                channel_truth(res, INERTIAL), RATE_HZ, np.random.default_rng(4500 + 10 * seed + k)
            )
            X = kbf.estimate(f, Y)[0]
            o, d, M = res.outputs[0, ::5], res.d_m[0, ::5, 0], res.moment_z_Nm[0, ::5, 0]
            true_yd = _bp(o[:, 0] - d)
            err = (_accel_y(Y[0]) - _bp(d)) - true_yd
            psid, Mf = _bp(X[:, 3]), _bp(X[:, 16])
            variants = {
                "truth (y - d, psi', M)": (o[:, 0] - d, o[:, 3], M),
                "truth, band-passed": (true_yd, _bp(o[:, 3]), _bp(M)),
                "filter y - d": (X[:, 0] - d, X[:, 3], X[:, 16]),
                "true y - d": (true_yd, psid, Mf),
            }
            for alpha in (0.1, 0.25, 0.5, 1.0):
                variants[f"true y - d + {alpha} x accelerometer error"] = (
                    true_yd + alpha * err,
                    psid,
                    Mf,
                )
                kk = slice(500, -500)
                r2s.setdefault(f"alpha {alpha}", []).append(
                    _r2((true_yd + alpha * err)[kk], true_yd[kk])
                )
            for name, (yd, p, m) in variants.items():
                rows.setdefault(name, {}).setdefault(levels[k], []).extend(_f11(yd, p, m, V))
    table = {
        name: {lv: [round(np.mean(v) / 1e6, 2), round(np.std(v) / 1e6, 2)] for lv, v in by.items()}
        for name, by in rows.items()
    }
    return {
        "f11_MN_mean_std": table,
        "y_minus_d_r2": {k: [round(min(v), 1), round(max(v), 1)] for k, v in r2s.items()},
    }


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m railgrip.reproduce.inertial_greybox OUT.json", file=sys.stderr)
        return 2
    doc = {
        "band_hz": list(BAND_HZ),
        "observability": observability(),
        "states_seed31_full": state_table(),
        "pseudo_std_m_seed31_full": pseudo_sweep(),
        "eq39_seeds51_52_full_20mps": eq39_table(),
    }
    with open(argv[0], "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")
    print(json.dumps(doc["observability"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
