"""Calibration of the interpretation from simulation (``railgrip calibrate``).

Simulates the Mk.3 at every speed of :data:`SPEEDS` (the calibrated range, 5-45 m/s), at
the three irregularity scales, the four adhesion levels and :data:`TRAIN_SEEDS` (track
realisations), 30 s each (below 15 m/s the same distance, :func:`duration_s`), with the
operational sensor noise and random odometry offsets (synchronisation at work); runs the
operational Kalman-Bucy filter and the per-train post-processing on the noisy measurements
exactly as the lsq service does; and fits the
class-conditional Gaussians of :mod:`railgrip.estimation.classify` to the features of the
windows after :data:`SETTLE_S` (transient, window fill, sync acquisition).

The result is ``railgrip/data/calibration_mk3.json``. Held-out seeds
(:data:`TEST_SEEDS`) are for evaluation (``railgrip reproduce postproc``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from railgrip.errors import ConfigError
from railgrip.estimation.chain import OPERATIONAL_NOISE, make_estimator, operational_filter
from railgrip.estimation.classify import (
    CONDITIONS,
    FEATURE_SETS,
    feature_vector,
    fit_calibration,
)
from railgrip.estimation.kbf import estimate
from railgrip.physics.params import DEFAULT_SETUP
from railgrip.physics.sensors import Odometry
from railgrip.physics.track import track_geometry
from railgrip.records import (
    CLASSIFIER_CLASSES,
    LEVEL_CLASS,
    LEVELS,
    AdhesionEstimate,
    CreepEstimate,
)
from railgrip.reproduce.runs import X_START_M, Case, CaseRun, case_track, run_cases

#: [m/s] calibrated speed range: from the estimator's minimum speed
#: (``EstimatorConfig.min_speed_mps``) to the top of the envelope of normal service
SPEEDS = (5.0, 7.5, 10.0, 12.5, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
SCALES = ("half", "full", "double")
TRAIN_SEEDS = (101, 102, 103, 104)  # track realisations used for calibration
TEST_SEEDS = (201, 202)  # held out, for evaluation
SETTLE_S = 15.0  # [s] windows ending before this are not used (sync acquisition + window)
DURATION_S = 30.0  # [s]
#: [m/s] below this speed a run lasts ``DURATION_S * SLOW_FROM_MPS / V`` and settles for
#: ``SETTLE_S * SLOW_FROM_MPS / V``: the same distance as at this speed (the synchronisation's
#: acquisition needs its 150 m correlation window of running, 30 s at 5 m/s)
SLOW_FROM_MPS = 15.0


def duration_s(speed_mps: float) -> float:
    """[s] length of a calibration run at ``speed_mps`` [m/s]."""
    return DURATION_S * max(1.0, SLOW_FROM_MPS / speed_mps)


def settle_s(speed_mps: float) -> float:
    """[s] windows of a run at ``speed_mps`` [m/s] ending before this are not used."""
    return SETTLE_S * max(1.0, SLOW_FROM_MPS / speed_mps)


ODOMETRY_OFFSET_RANGE_M = 20.0  # [m] offsets drawn uniformly in +/- this


@dataclass
class ProcessedRun:
    """A simulated case run through KBF and post-processing."""

    case: Case
    run: CaseRun
    offset_m: float  # odometry offset applied to the tags [m]
    results: list[AdhesionEstimate]
    x_est: np.ndarray  # (T, 18) KBF estimates
    #: per answer, its window's speed and conditions sample by sample (``keep_conditions``:
    #: ``speed_mps`` and AdhesionEstimator.last_conditions, absent straight at constant speed)
    conditions: list | None = None


def process(
    runs: list[CaseRun],
    *,
    offsets: Iterable[float] | None = None,
    scale_error: float = 0.0,
    classifier=None,
    track: bool = True,
    frame: int = 10,
    duration_s: float = DURATION_S,
    keep_conditions: bool = False,
) -> list[ProcessedRun]:
    """KBF + post-processing of simulated runs, frame by frame, as in the services."""
    runs = list(runs)
    offsets = [0.0] * len(runs) if offsets is None else list(offsets)
    f = operational_filter(100.0)
    X = estimate(f, np.stack([r.measured for r in runs]))
    out = []
    for i, r in enumerate(runs):
        c = r.case
        tr = case_track(c, duration_s)

        def look(route, x, tr=tr):
            return tr.d_at(x)

        def geometry(route, x, tr=tr):
            return track_geometry(tr, x)

        est = make_estimator(
            classifier,
            look if track else None,
            every_frame=True,
            geometry=geometry if track and tr.is_curved else None,
        )
        speed = c.speed_mps if c.profile is None else r.result.v_mps[0]
        _, x_tag, v_tag = Odometry(offsets[i], scale_error).tag(
            r.result.s_m[0], speed, X_START_M, 1
        )
        res, conds = [], []
        T = X.shape[1]
        for j, k in enumerate(range(0, T, frame)):
            sl = slice(k, min(k + frame, T))
            creep = CreepEstimate(
                fleet="calibration",
                train=f"run{i}",
                seq=j,
                t0_ns=k * 10_000_000,
                rate_hz=100.0,
                route="paper",
                direction=1,
                chainage_m=x_tag[sl],
                speed_mps=v_tag[sl],
                x=X[i, sl],
                sensor_seq=j,
            )
            o = est.push(creep)
            if o is not None:
                res.append(o)
                if keep_conditions:
                    conds.append({**(est.last_conditions or {}), "speed_mps": est.last_speeds})
        out.append(ProcessedRun(c, r, offsets[i], res, X[i], conds if keep_conditions else None))
    return out


def calibration_cases(seeds=TRAIN_SEEDS, speeds=SPEEDS, scales=SCALES) -> list[Case]:
    return [
        Case(scale, level, speed_mps=v, seed=s)
        for v in speeds
        for scale in scales
        for level in LEVELS
        for s in seeds
    ]


def simulate_cases(
    cases: list[Case], rng_seed: int = 0, duration: float = DURATION_S
) -> tuple[list[CaseRun], list[float]]:
    runs = run_cases(cases, duration_s=duration, noise=OPERATIONAL_NOISE, noise_seed=rng_seed)
    rng = np.random.default_rng(rng_seed)
    offsets = rng.uniform(-ODOMETRY_OFFSET_RANGE_M, ODOMETRY_OFFSET_RANGE_M, len(runs))
    return runs, offsets.tolist()


def calibrate(
    out: Path,
    *,
    progress=print,
    straight_from: Path | None = None,
    conditions: bool = True,
    missing_from: Path | None = None,
    jobs: int = 1,
) -> dict:
    """Run the calibration and write the calibration file; return the document.

    ``straight_from``: take the straight, constant-speed cells (the (0, 0) condition) from
    that calibration file instead of simulating them (they are what this function makes of
    the same seeds: the straight runs do not depend on the conditions); ``conditions``:
    add the curve and braking cells (:func:`calibrate_conditions`); ``missing_from``: a
    format-3 calibration kept bit for bit but for its planes no class calibrates
    (:func:`missing_planes`, with the braking nodes it lacks: :func:`extend_braking_nodes`),
    which must be braking planes: only their runs (:func:`runs_filling`) are simulated and
    their planes merged in (:func:`merge_planes`); ``jobs``: worker processes of the
    condition runs."""
    t0 = time.perf_counter()
    if missing_from is not None:
        doc = _fill_missing(Path(missing_from), progress, jobs)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=1) + "\n")
        progress(f"calibration written to {out} in {time.perf_counter() - t0:.0f} s")
        return doc
    if straight_from is not None:
        doc = json.loads(Path(straight_from).read_text())
        if doc.get("conditions"):
            raise ConfigError(
                f"{straight_from} has condition cells: --straight-from takes a straight "
                "calibration (`railgrip calibrate --straight-only`)"
            )
        progress(f"calibrate: straight cells from {straight_from}")
    else:
        doc = _calibrate_straight(progress, t0)
    if conditions:
        doc = calibrate_conditions(doc, progress=progress, jobs=jobs)
        doc["meta"]["straight_from"] = None if straight_from is None else Path(straight_from).name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    progress(f"calibration written to {out} in {time.perf_counter() - t0:.0f} s")
    return doc


def braking_rate(case: Case) -> float:
    """[m/s^2] the deceleration a condition run brakes with, 0 for one at constant speed."""
    if case.profile is None:
        return 0.0
    return float(max(0.0, -np.min(case.profile.a_mps2)))


def extend_braking_nodes(doc: dict) -> dict:
    """A format-3 calibration whose braking nodes are the first of BRAKING_MPS2 (and whose
    curve creepage nodes are CURVE_CREEPAGE) on the grid of both, the planes of the nodes
    it lacks uncalibrated (None): what :func:`missing_planes` finds and ``--missing-from``
    fills. ConfigError for any other grid."""
    import copy

    if not doc.get("conditions"):
        raise ConfigError("--missing-from takes a format-3 file (one with condition cells)")
    cgrid = [float(x) for x in doc["conditions"][CONDITIONS[0]]]
    bgrid = [float(x) for x in doc["conditions"][CONDITIONS[1]]]
    if cgrid != list(CURVE_CREEPAGE) or bgrid != list(BRAKING_MPS2[: len(bgrid)]):
        raise ConfigError(
            f"its condition nodes {cgrid} x {bgrid} are not this calibration's "
            f"{list(CURVE_CREEPAGE)} x {list(BRAKING_MPS2)} or the first of them"
        )
    extra = len(BRAKING_MPS2) - len(bgrid)
    if extra == 0:
        return doc
    out = copy.deepcopy(doc)
    out["conditions"][CONDITIONS[1]] = list(BRAKING_MPS2)
    nv = len(out["speeds_mps"])
    for ic in range(len(CURVE_CREEPAGE)):
        out["excitation_m"][ic] += [[None] * nv for _ in range(extra)]
        for s in out["sets"].values():
            for c in s["classes"].values():
                c["mean"][ic] += [[None] * nv for _ in range(extra)]
                c["cov"][ic] += [[None] * nv for _ in range(extra)]
    return out


def runs_filling(planes) -> Callable[[Case], bool]:
    """The predicate on condition runs (:func:`condition_cases`) of those whose windows
    fill the condition planes ``planes`` (curve creepage index, braking index), braking
    ones only: braking at the plane's node, in a curve for ic > 0, on the straight for 0.
    ConfigError for a plane of constant speed (ib 0): its runs are the curves' and the
    straight calibration's, which the whole calibration makes."""
    planes = [tuple(p) for p in planes]
    still = [p for p in planes if p[1] == 0]
    if still:
        raise ConfigError(
            f"planes {still} are not calibrated and are not braking: run the whole calibration"
        )
    want = {(ic > 0, BRAKING_MPS2[ib]) for ic, ib in planes}

    def select(case: Case) -> bool:
        a = braking_rate(case)
        return a > 0.0 and (bool(case.curves), a) in want

    return select


def _fill_missing(path: Path, progress, jobs: int) -> dict:
    """``path``'s calibration on this grid (:func:`extend_braking_nodes`) with the braking
    planes it does not calibrate fitted to their runs (see :func:`calibrate`)."""
    try:
        doc = extend_braking_nodes(json.loads(path.read_text()))
        planes = missing_planes(doc)
        if not planes:
            raise ConfigError("every condition plane is calibrated, nothing to fill")
        select = runs_filling(planes)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    progress(f"calibrate: keeping {path}, filling planes {planes} (braking)")
    t0 = time.perf_counter()
    new = calibrate_conditions(doc, progress=progress, jobs=jobs, select=select)
    out = merge_planes(doc, new, planes)
    n_runs = sum(select(c) for c, _, _ in condition_cases())
    out["meta"].setdefault("conditions", {})["braking_mps2"] = list(BRAKING_MPS2)
    out["meta"]["conditions"].setdefault("filled", []).append(
        {
            "planes": [list(p) for p in planes],
            "runs": n_runs,
            "seconds": round(time.perf_counter() - t0, 1),
            "jobs": jobs,
        }
    )
    return out


def _calibrate_straight(progress, t0: float) -> dict:
    """The straight, constant-speed calibration (format 2: speed x excitation)."""
    cases = calibration_cases()
    samples: dict = {
        fs: [[{c: [] for c in CLASSIFIER_CLASSES} for _ in SCALES] for _ in SPEEDS]
        for fs in FEATURE_SETS
    }
    exc_cells = [[[] for _ in SCALES] for _ in SPEEDS]
    mu: dict = {c: [] for c in CLASSIFIER_CLASSES}
    for i, v in enumerate(SPEEDS):  # one batch per speed keeps memory small
        batch = [c for c in cases if c.speed_mps == v]
        dur, settle = duration_s(v), settle_s(v)
        runs, offsets = simulate_cases(batch, rng_seed=int(v), duration=dur)
        for pr in process(runs, offsets=offsets, duration_s=dur):
            cls = LEVEL_CLASS[pr.case.level]
            j = SCALES.index(pr.case.scale)
            mu[cls].append(float(pr.run.result.mu[0, :, 0].mean()))
            for o in pr.results:
                if o.t_ns / 1e9 < settle or o.features.get("excitation_m") is None:
                    continue
                exc_cells[i][j].append(o.features["excitation_m"])
                for fs, names in FEATURE_SETS.items():
                    phi = feature_vector(o.features, names)
                    if phi is not None:
                        samples[fs][i][j][cls].append(phi)
        progress(f"calibrate: {v:g} m/s done ({time.perf_counter() - t0:.0f} s)")
    meta = {
        "made_by": "railgrip calibrate",
        "speeds_mps": list(SPEEDS),
        "scales": list(SCALES),
        "seeds": list(TRAIN_SEEDS),
        "duration_s": [duration_s(v) for v in SPEEDS],
        "settle_s": [settle_s(v) for v in SPEEDS],
        "noise_std": list(OPERATIONAL_NOISE.std),
        "odometry_offset_range_m": ODOMETRY_OFFSET_RANGE_M,
        "n_samples": {
            fs: [[{c: len(cell[c]) for c in CLASSIFIER_CLASSES} for cell in row] for row in grid]
            for fs, grid in samples.items()
        },
    }
    excitation = [[float(np.median(cell)) for cell in row] for row in exc_cells]
    all_exc = np.concatenate([np.asarray(c) for row in exc_cells for c in row])
    min_exc = 0.8 * float(np.percentile(all_exc, 1))
    return fit_calibration(
        samples,
        excitation,
        {c: float(np.mean(m)) for c, m in mu.items()},
        list(SPEEDS),
        min_exc,
        meta,
    )


# ----------------------------------------------------------------------------------------
# Curves and braking: the condition cells (railgrip.estimation.classify CONDITIONS)
# ----------------------------------------------------------------------------------------

#: [-] nodes of the front wheelset's steady creepage in a curve (CurvingBias.creepage):
#: 0 (straight) up to what a 1000 m curve with 150 mm cant asks at 20 m/s (1.9e-3)
CURVE_CREEPAGE = (0.0, 0.6e-3, 1.2e-3, 2.0e-3)
#: [m/s^2] nodes of the deceleration braked with (0.3-1.0 m/s^2 typical of service braking,
#: ASSUMPTION; 0.8 the envelope's target)
BRAKING_MPS2 = (0.0, 0.4, 0.8, 1.0)
#: [m/s] speeds of the constant curves (below 15 m/s curve cells are not calibrated: such
#: windows are unknown)
CURVE_SPEEDS = (15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
#: [m] cants the curve runs take at each node and speed (two, so that the cells cover
#: cant deficiency and cant excess at the same steady creepage)
CURVE_CANTS_M = (0.05, 0.15)
#: [s] a curve run: straight running for CURVE_LEAD_S (the synchronisation acquires there,
#: as a train in service enters a curve synchronised: in the curve itself rail that the
#: cant deficiency saturates may never let the coarse correlation acquire), a clothoid of
#: CURVE_TRANSITION_M, then the constant curve to the end
CURVE_DURATION_S = 45.0
CURVE_LEAD_S = 15.0  # [s]
CURVE_TRANSITION_M = 80.0  # [m]
#: [m/s] braking runs: at the top of the envelope for BRAKE_HOLD_S (the synchronisation
#: locks), then braking at each node of BRAKING_MPS2 to BRAKE_TO_MPS
BRAKE_FROM_MPS, BRAKE_TO_MPS, BRAKE_HOLD_S = 45.0, 5.0, 20.0
#: [m/s] speed at which a braking-in-a-curve run's radius asks its creepage node: the
#: speed it enters the curve at (the radii of the 45 m/s constant curves)
CURVE_BRAKE_REF_MPS = BRAKE_FROM_MPS
#: effective number of windows (sum of weights)^2 / sum of squares a class needs in a cell
#: at every scale; fewer (e.g. a class whose axle slides there: no features) and the class
#: takes no part in windows weighted on that cell
MIN_EFFECTIVE_WINDOWS = 30.0


def curve_radius_m(creepage: float, cant_m: float, speed_mps: float, bias=None) -> float | None:
    """[m] the largest radius of a curve with cant ``cant_m`` [m] on which the front
    wheelset's steady creepage at ``speed_mps`` [m/s] is ``creepage`` [-]
    (CurvingBias.creepage, on a 0.1 % grid of curvatures 1/20000 .. 1/300 m^-1), or None
    where even the gentlest curve asks more (the cant's excess alone) or the tightest less."""
    from railgrip.estimation.adhesion import CurvingBias

    bias = CurvingBias() if bias is None else bias
    k = np.geomspace(1 / 20000.0, 1 / 300.0, 4000)
    s = bias.creepage(k, cant_m, speed_mps)
    if not s[0] < creepage:
        return None
    i = int(np.argmax(s >= creepage))
    if i == 0:
        return None
    f = (creepage - s[i - 1]) / (s[i] - s[i - 1])
    return float(1.0 / (k[i - 1] + f * (k[i] - k[i - 1])))


#: [m] body centre to the front wheelset (the curve starts where the front wheelset is
#: after CURVE_LEAD_S)
DEFAULT_REACH_M = DEFAULT_SETUP.vehicle.c + DEFAULT_SETUP.vehicle.L
#: track realisations of the condition cells (three of TRAIN_SEEDS: the cost)
CONDITION_SEEDS = TRAIN_SEEDS[:3]


def condition_cases(seeds=CONDITION_SEEDS, scales=SCALES) -> list[tuple[Case, float, float]]:
    """(case, duration [s], settle [s]) of the condition cells' runs: constant curves at
    every node of CURVE_CREEPAGE above 0, speed of CURVE_SPEEDS and cant of CURVE_CANTS_M;
    braking on straight track at every node of BRAKING_MPS2 above 0; braking at those
    nodes in constant curves at every node of CURVE_CREEPAGE above 0 and cant."""
    from railgrip.estimation.adhesion import CurvingBias
    from railgrip.physics.profile import SpeedProfile
    from railgrip.physics.track import Curve

    bias = CurvingBias()

    def cells(dur: float, **case) -> list[tuple[Case, float, float]]:
        # one run of every scale x level x seed, in that order (the runs' noise seeds follow it)
        return [
            (Case(sc, lv, seed=sd, **case), dur, SETTLE_S)
            for sc in scales
            for lv in LEVELS
            for sd in seeds
        ]

    def braking(a: float) -> tuple[SpeedProfile, float]:
        # from BRAKE_FROM_MPS after BRAKE_HOLD_S to BRAKE_TO_MPS at a [m/s^2]; its duration [s]
        prof = SpeedProfile.ramp(
            BRAKE_FROM_MPS,
            BRAKE_TO_MPS,
            a,
            t_start_s=BRAKE_HOLD_S,
            s0_m=BRAKE_FROM_MPS * BRAKE_HOLD_S,
        )
        return prof, BRAKE_HOLD_S + (BRAKE_FROM_MPS - BRAKE_TO_MPS) / a

    def curve(s0: float, h: float, v_radius: float, v_lead: float, end_m: float):
        # the constant curve asking creepage s0 with cant h at v_radius, entered through the
        # clothoid after CURVE_LEAD_S at v_lead, to end_m of running; None where none asks it
        r = curve_radius_m(s0, h, v_radius, bias)
        if r is None:
            return None
        start = X_START_M + v_lead * CURVE_LEAD_S + DEFAULT_REACH_M
        return (Curve(start, X_START_M + end_m + 99.0, r, h, CURVE_TRANSITION_M),)

    out = []
    for v in CURVE_SPEEDS:
        for s0 in CURVE_CREEPAGE[1:]:
            for h in CURVE_CANTS_M:
                cv = curve(s0, h, v, v, v * CURVE_DURATION_S)
                if cv is not None:
                    out += cells(CURVE_DURATION_S, speed_mps=v, curves=cv)
    for a in BRAKING_MPS2[1:]:
        prof, dur = braking(a)
        out += cells(dur, profile=prof)
    # braking in a curve: the braking runs' profile in a constant curve entered on the
    # straight at BRAKE_FROM_MPS after CURVE_LEAD_S, its radius solved for each node and
    # cant at CURVE_BRAKE_REF_MPS (the creepage follows the speed as the train brakes)
    for a in BRAKING_MPS2[1:]:
        prof, dur = braking(a)
        for s0 in CURVE_CREEPAGE[1:]:
            for h in CURVE_CANTS_M:
                cv = curve(s0, h, CURVE_BRAKE_REF_MPS, BRAKE_FROM_MPS, float(prof.at(dur)[0]))
                if cv is not None:
                    out += cells(dur, profile=prof, curves=cv)
    return out


def missing_planes(doc: dict) -> list[tuple[int, int]]:
    """(curve creepage index, braking index) of the condition planes of a format-3
    calibration that no class of any feature set calibrates at any speed."""
    nc, nb = len(doc["conditions"][CONDITIONS[0]]), len(doc["conditions"][CONDITIONS[1]])
    out = []
    for ic in range(nc):
        for ib in range(nb):
            if all(
                m is None
                for s in doc["sets"].values()
                for c in s["classes"].values()
                for m in c["mean"][ic][ib]
            ):
                out.append((ic, ib))
    return out


def merge_planes(existing: dict, new: dict, planes: Iterable[tuple[int, int]]) -> dict:
    """``existing`` (format 3) with the condition planes ``planes`` (curve creepage index,
    braking index) taken from ``new`` (the same grid): excitation, every class's mean and
    covariance, their effective windows. Everything else is ``existing``'s as it is."""
    import copy

    planes = [tuple(p) for p in planes]
    for k in ("format", "speeds_mps", "conditions"):
        if existing[k] != new[k]:
            raise ConfigError(f"calibrations to merge differ in {k!r}")
    out = copy.deepcopy(existing)
    for ic, ib in planes:
        out["excitation_m"][ic][ib] = copy.deepcopy(new["excitation_m"][ic][ib])
        for fs, s in out["sets"].items():
            for c, cl in s["classes"].items():
                src = new["sets"][fs]["classes"][c]
                cl["mean"][ic][ib] = copy.deepcopy(src["mean"][ic][ib])
                cl["cov"][ic][ib] = copy.deepcopy(src["cov"][ic][ib])
    ew_new = new.get("meta", {}).get("conditions", {}).get("effective_windows", {})
    ew = out.get("meta", {}).get("conditions", {}).get("effective_windows")
    if ew is not None:
        keys = {f"{ic},{ib},{iv}" for ic, ib in planes for iv in range(len(out["speeds_mps"]))}
        for fs, per in ew_new.items():
            for c, cells in per.items():
                for k, v in cells.items():
                    if k in keys:
                        ew.setdefault(fs, {}).setdefault(c, {})[k] = v
    return out


def _weighted_stats(X: np.ndarray, w: np.ndarray) -> tuple[list, list]:
    """Weighted mean and covariance (reliability weights) with the straight cells' floor."""
    W = w.sum()
    m = (w[:, None] * X).sum(axis=0) / W
    D = X - m
    cov = (w[:, None, None] * D[:, :, None] * D[:, None, :]).sum(axis=0) / (W - (w * w).sum() / W)
    cov = 0.5 * (cov + cov.T)  # symmetric to rounding, as np.cov is
    floor = np.diag((0.01 * np.abs(m) + 1e-6) ** 2)
    return m.tolist(), (cov + floor).tolist()


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    i = np.argsort(x)
    c = np.cumsum(w[i])
    return float(x[i][np.searchsorted(c, 0.5 * c[-1])])


def _condition_group(job) -> tuple[list, dict]:
    """One group of condition runs (same duration, speed and curves): simulated and
    processed; per scale its windows' (excitation, cell indices, weights) and per feature
    set, class and scale their (features, cell indices, weights)."""
    from railgrip.estimation.classify import _cell_weights

    gi, dur, settle, batch, speeds = job
    cg, bg = np.array(CURVE_CREEPAGE), np.array(BRAKING_MPS2)
    nv = speeds.size
    acc = {fs: {c: [[] for _ in SCALES] for c in CLASSIFIER_CLASSES} for fs in FEATURE_SETS}
    exc_acc = [[] for _ in SCALES]
    w = np.empty(cg.size * bg.size * nv)
    runs, offsets = simulate_cases(batch, rng_seed=1000 + gi, duration=dur)
    for pr in process(runs, offsets=offsets, duration_s=dur, keep_conditions=True):
        cls = LEVEL_CLASS[pr.case.level]
        j = SCALES.index(pr.case.scale)
        for o, cond in zip(pr.results, pr.conditions, strict=True):
            if o.t_ns / 1e9 < settle or o.features.get("excitation_m") is None:
                continue
            if "curve_creepage" not in cond:  # straight, constant speed
                continue
            V = np.asarray(cond["speed_mps"], dtype=float)
            C = np.minimum(cond["curve_creepage"], cg[-1])
            B = np.minimum(cond["braking_mps2"], bg[-1])
            if V.min() < speeds[0] or V.max() > speeds[-1]:
                continue
            _cell_weights(cg, bg, speeds, np.ascontiguousarray(C), np.ascontiguousarray(B), V, w)
            idx = np.flatnonzero(w > 0.0)
            idx = idx[idx >= nv]  # the (0, 0) condition stays the straight runs'
            if idx.size == 0:
                continue
            wi = w[idx].copy()
            exc_acc[j].append((o.features["excitation_m"], idx, wi))
            for fs, names in FEATURE_SETS.items():
                phi = feature_vector(o.features, names)
                if phi is not None:
                    acc[fs][cls][j].append((phi, idx, wi))
    return exc_acc, acc


def calibrate_conditions(
    straight: dict,
    *,
    progress=print,
    seeds=CONDITION_SEEDS,
    jobs: int = 1,
    select=None,
) -> dict:
    """The calibration ``straight`` (format 2 or 3: its (0, 0) condition is kept as it is)
    with the condition cells of CURVE_CREEPAGE x BRAKING_MPS2 x its speeds fitted to the
    windows of :func:`condition_cases`: each window adds its features to every cell with
    its interpolation weight there (the mean over its samples, as the classifier weighs
    cells), so that a cell's Gaussian is the weighted mean and covariance of the windows
    around it. Cells without enough windows of a class (MIN_EFFECTIVE_WINDOWS) are None
    for that class. ``jobs``: worker processes over the run groups; ``select``: a predicate
    on a case, only the groups it holds for run (each group keeps its noise seed, so a
    selected group's windows are those of the full calibration)."""
    from railgrip.estimation.classify import FORMAT

    t0 = time.perf_counter()
    speeds = np.array(straight["speeds_mps"], dtype=float)
    cg, bg = np.array(CURVE_CREEPAGE), np.array(BRAKING_MPS2)
    nc, nb, nv, ne = cg.size, bg.size, speeds.size, len(SCALES)
    # per feature set, class, scale: lists of (phi, cell indices, weights)
    acc = {fs: {c: [[] for _ in SCALES] for c in CLASSIFIER_CLASSES} for fs in FEATURE_SETS}
    exc_acc = [[] for _ in SCALES]  # (excitation, cell indices, weights)
    cases = condition_cases(seeds)
    groups: dict = {}
    for case, dur, settle in cases:
        groups.setdefault(
            (dur, settle, case.speed_mps if case.profile is None else -1, case.curves), []
        ).append(case)
    todo = [
        (gi, dur, settle, batch, speeds)
        for gi, ((dur, settle, _, _), batch) in enumerate(groups.items())
        if select is None or select(batch[0])
    ]
    progress(f"calibrate conditions: {len(todo)} groups, {sum(len(t[3]) for t in todo)} runs")

    def merge(result, k):
        e, a = result
        for j in range(ne):
            exc_acc[j] += e[j]
            for fs in FEATURE_SETS:
                for c in CLASSIFIER_CLASSES:
                    acc[fs][c][j] += a[fs][c][j]
        progress(
            f"calibrate conditions: group {k + 1}/{len(todo)} done "
            f"({time.perf_counter() - t0:.0f} s)"
        )

    if jobs <= 1:
        for k, job in enumerate(todo):
            merge(_condition_group(job), k)
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for k, result in enumerate(ex.map(_condition_group, todo)):
                merge(result, k)

    def per_cell(items):
        """cell -> (rows, weights)."""
        out: dict = {}
        for val, idx, wi in items:
            for i, wv in zip(idx.tolist(), wi.tolist(), strict=True):
                out.setdefault(i, ([], []))
                out[i][0].append(val)
                out[i][1].append(wv)
        return out

    def grid_of(fn):
        return [[[fn(ic, ib, iv) for iv in range(nv)] for ib in range(nb)] for ic in range(nc)]

    exc_cells = [per_cell(items) for items in exc_acc]
    straight_exc = straight["excitation_m"]
    if straight.get("conditions"):
        straight_exc = straight_exc[0][0]

    def exc_at(ic, ib, iv):
        if ic == 0 and ib == 0:
            return straight_exc[iv]
        i = (ic * nb + ib) * nv + iv
        vals = []
        for j in range(ne):
            cell = exc_cells[j].get(i)
            vals.append(
                None if cell is None else _weighted_median(np.array(cell[0]), np.array(cell[1]))
            )
        return vals

    doc = {
        "format": FORMAT,
        "speeds_mps": list(straight["speeds_mps"]),
        "conditions": {CONDITIONS[0]: list(CURVE_CREEPAGE), CONDITIONS[1]: list(BRAKING_MPS2)},
        "excitation_m": grid_of(exc_at),
        "min_excitation_m": straight["min_excitation_m"],
        "meta": {},
        "sets": {},
    }
    n_eff: dict = {}
    for fs in FEATURE_SETS:
        cal = straight["sets"][fs]
        classes = {}
        for c in CLASSIFIER_CLASSES:
            old = cal["classes"][c]
            if straight.get("conditions"):
                old_mean, old_cov = old["mean"][0][0], old["cov"][0][0]
            else:
                old_mean, old_cov = old["mean"], old["cov"]
            cells = [per_cell(acc[fs][c][j]) for j in range(ne)]
            n_eff.setdefault(fs, {})[c] = {}

            def stats(ic, ib, iv, cells=cells, old_mean=old_mean, old_cov=old_cov, fs=fs, c=c):
                if ic == 0 and ib == 0:
                    return old_mean[iv], old_cov[iv]
                i = (ic * nb + ib) * nv + iv
                out_m, out_c, effs = [], [], []
                for j in range(ne):
                    cell = cells[j].get(i)
                    if cell is None:
                        effs.append(0.0)
                        continue
                    X, wv = np.array(cell[0]), np.array(cell[1])
                    effs.append(float(wv.sum() ** 2 / (wv * wv).sum()))
                    m, cv = _weighted_stats(X, wv)
                    out_m.append(m)
                    out_c.append(cv)
                n_eff[fs][c][f"{ic},{ib},{iv}"] = [round(e, 1) for e in effs]
                if min(effs) < MIN_EFFECTIVE_WINDOWS:
                    return None, None
                return out_m, out_c

            st = grid_of(stats)
            classes[c] = {
                "mean": [[[x[0] for x in row] for row in plane] for plane in st],
                "cov": [[[x[1] for x in row] for row in plane] for plane in st],
                "mu_true": old["mu_true"],
            }
        doc["sets"][fs] = {"features": list(FEATURE_SETS[fs]), "classes": classes}
    doc["meta"] = {
        **{k: v for k, v in straight.get("meta", {}).items() if k != "conditions"},
        "conditions": {
            "curve_creepage": list(CURVE_CREEPAGE),
            "braking_mps2": list(BRAKING_MPS2),
            "curve_speeds_mps": list(CURVE_SPEEDS),
            "curve_cants_m": list(CURVE_CANTS_M),
            "curve_duration_s": CURVE_DURATION_S,
            "curve_lead_s": CURVE_LEAD_S,
            "curve_transition_m": CURVE_TRANSITION_M,
            "braking_from_to_mps": [BRAKE_FROM_MPS, BRAKE_TO_MPS],
            "braking_hold_s": BRAKE_HOLD_S,
            "seeds": list(seeds),
            "min_effective_windows": MIN_EFFECTIVE_WINDOWS,
            "effective_windows": n_eff,
            "seconds": round(time.perf_counter() - t0, 1),
        },
    }
    progress(f"calibrate conditions: {time.perf_counter() - t0:.0f} s")
    return doc
