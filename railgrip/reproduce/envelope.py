r"""The envelope of normal service (``railgrip reproduce envelope --out DIR``).

The paper's tests run at one constant speed on straight track. This target measures the
operational chain (:mod:`railgrip.estimation.chain`: the operational filter, the offline
post-processing with track data, the shipped calibration) where trains in service run:

* **R^2 per cell**: the front wheelset's combined creep + gravitational yaw moment M_FF,
  the Table 4 measure (:func:`railgrip.reproduce.part2.r2_percent`, first
  :data:`~railgrip.reproduce.part2.TRANSIENT_S` excluded), for every level x scale on

  - ``curve``: a curve of :data:`CURVE_RADIUS_M` with :data:`CURVE_CANT_M` cant and
    :data:`CURVE_TRANSITION_M` clothoid transitions at :data:`CURVE_SPEED_MPS` (cant
    deficiency 0.41 m/s^2), the filter's estimate less the curve's steady non-creep moment
    (:class:`railgrip.estimation.adhesion.CurvingBias`, as the estimator takes it off;
    ``curve_raw`` without);
  - ``acceleration``: away from a station stand to the top speed (the highest of
    :data:`COMPARE_SPEEDS`) at :data:`RATE_MPS2`, scored from the minimum speed
    (``EstimatorConfig.min_speed_mps``) to :data:`ACCEL_SCORED_TO_MPS`;
  - ``braking``: into the station at :data:`RATE_MPS2` from :data:`BRAKE_FROM_MPS` after
    :data:`BRAKE_HOLD_S` at it, scored while braking above the minimum speed (where the
    wheels slide the creep moment vanishes and R^2 with it: ``braking_detail``);

* **speed change against constant speed**: R^2 of constant-speed runs at
  :data:`COMPARE_SPEEDS` (straight track, t >= 5 s), beside the acceleration run's R^2 over
  the :data:`SPEED_WINDOW_S` of the ramp centred on the time it passes that speed (the last
  window of the ramp for its top speed);
* **classification per class** (good: dry and wet; low; very low) on the constant-speed
  straight runs, in the body of the curve (transitions excluded; ``curve_entered``: the
  same curve entered after :data:`BRAKE_HOLD_S` of straight running, synchronised, as a
  train in service enters a curve), while braking and while accelerating: the fraction of
  the windows classed as their level's class (``unknown`` counts as wrong), the fraction
  decided, the count of each class given and of the unknown ones by why, overall and by
  scale (the straight runs also by speed); windows of the straight and curve runs from
  :func:`railgrip.reproduce.calibration.settle_s` on (the synchronisation has locked);
* **departure**: the distance [m] from the front wheelset's place at the station stop of
  the braking and acceleration run (:func:`stop_profile`: at the braking speed, braking to
  a stand, :data:`DWELL_S` there, away to the top speed) to the end of the first window
  with a class after the departure.

Irregularity: the paper's synthetic trace (:func:`railgrip.reproduce.runs.paper_track`) on
irregularity seeds :data:`SEEDS` (``--quick``: the first); a cell's R^2 is the minimum over
the seeds. Sensor noise: the operational noise, drawn as Table 4 draws it
(``default_rng(NOISE_SEED + i)`` for case i of a batch of the 12 cells), so that the
constant-speed cell at 20 m/s is Table 4's with the operational filter.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from railgrip.estimation.adhesion import CurvingBias
from railgrip.estimation.chain import ESTIMATOR_CONFIG, OPERATIONAL_NOISE, load_classifier
from railgrip.estimation.kbf import FORCE_INDEX
from railgrip.physics.params import DEFAULT_SETUP
from railgrip.physics.profile import SpeedProfile
from railgrip.physics.track import Curve
from railgrip.records import ADHESION_CLASSES, CLASSIFIER_CLASSES, LEVEL_CLASS, LEVELS
from railgrip.reproduce.calibration import ProcessedRun, process, settle_s
from railgrip.reproduce.compare import Row, at_least, at_most, fmt, section
from railgrip.reproduce.part1 import _plt, _save, write_json
from railgrip.reproduce.part2 import NOISE_SEED, TRANSIENT_S, r2_percent, truth_of
from railgrip.reproduce.runs import (
    PAPER_DURATION_S,
    PAPER_SEED,
    SCALES,
    X_START_M,
    case_track,
    run_cases,
    static_cases,
)

#: [m] a 1500 m curve with 100 mm cant and 100 m transitions (issue 13: 1000-3000 m with cant)
CURVE_RADIUS_M = 1500.0
CURVE_CANT_M = 0.1  # [m]
CURVE_TRANSITION_M = 100.0  # [m]
CURVE_FROM_M = X_START_M + 50.0  # [m] chainage where the entry transition starts
#: [m/s]: cant deficiency 40^2 / 1500 - 9.81 * 0.1 / (2 l) = 0.41 m/s^2 (l = 0.75 m)
CURVE_SPEED_MPS = 40.0
RATE_MPS2 = 0.8  # [m/s^2] acceleration and braking (issue 13's target)
ACCEL_SCORED_TO_MPS = 40.0  # [m/s] the 0 -> 40 m/s acceleration of the target
COMPARE_SPEEDS = (10.0, 20.0, 30.0, 45.0)  # [m/s] constant-speed comparison
QUICK_SPEEDS = (10.0, 20.0)
BRAKE_FROM_MPS = 40.0  # [m/s]
BRAKE_HOLD_S = 20.0  # [s] at the braking speed before braking (the synchronisation locks)
DWELL_S = 8.0  # [s] at the station
SPEED_WINDOW_S = 5.0  # [s] ramp window scored at each comparison speed
SEEDS = (PAPER_SEED, 301, 302)  # irregularity seeds (ASSUMPTION: ours)
QUICK_DURATION_S = 20.0  # [s] constant-speed and curve runs with --quick
R2_TARGET = 85.0  # [%] per cell on curves and in acceleration / braking (issue 13)
SPEED_CHANGE_TOL = 1.0  # [R^2 points] through a speed change against constant speed
CLASS_TARGET = 0.95  # per class on curves and while braking
DEPARTURE_TARGET_M = 100.0  # [m] first classified window from the departure
FIGURE_R2_FLOOR = 80.0  # [%] panel (a) draws lower R^2 (slides) at this
REACH_M = DEFAULT_SETUP.vehicle.c + DEFAULT_SETUP.vehicle.L  # [m] body centre to FF
I_M = FORCE_INDEX["M_FF"]


def curve(duration_s: float) -> Curve:
    """The curve of a ``duration_s`` run at :data:`CURVE_SPEED_MPS`: it starts ahead of the
    train and ends just beyond the front wheelset's last position."""
    to_m = X_START_M + CURVE_SPEED_MPS * duration_s + REACH_M + 50.0
    return Curve(CURVE_FROM_M, to_m, CURVE_RADIUS_M, CURVE_CANT_M, CURVE_TRANSITION_M)


def curve_entered(duration_s: float, lead_s: float) -> Curve:
    """:func:`curve` for a run of ``lead_s + duration_s`` that runs ``lead_s`` on straight
    track first (the synchronisation acquires there): its entry transition starts where
    the front wheelset is after ``lead_s``."""
    start = X_START_M + CURVE_SPEED_MPS * lead_s + REACH_M
    to_m = X_START_M + CURVE_SPEED_MPS * (lead_s + duration_s) + REACH_M + 50.0
    return Curve(start, to_m, CURVE_RADIUS_M, CURVE_CANT_M, CURVE_TRANSITION_M)


def stop_profile(from_mps: float, hold_s: float, dwell_s: float, top_mps: float) -> SpeedProfile:
    """A station stop: ``from_mps`` for ``hold_s``, braking at :data:`RATE_MPS2` to a stand,
    ``dwell_s`` at the station, away at :data:`RATE_MPS2` to ``top_mps`` and on at it."""
    t_brake = from_mps / RATE_MPS2
    t_accel = top_mps / RATE_MPS2
    s_stop = from_mps * hold_s + 0.5 * from_mps * t_brake
    return SpeedProfile(
        [
            0.0,
            hold_s,
            hold_s + t_brake,
            hold_s + t_brake + dwell_s,
            hold_s + t_brake + dwell_s + t_accel,
        ],
        [0.0, from_mps * hold_s, s_stop, s_stop, s_stop + 0.5 * top_mps * t_accel],
        [from_mps, from_mps, 0.0, 0.0, top_mps],
        [0.0, -RATE_MPS2, 0.0, RATE_MPS2, 0.0],
    )


def _settings(quick: bool) -> dict:
    speeds = QUICK_SPEEDS if quick else COMPARE_SPEEDS
    brake_from = max(speeds) if quick else BRAKE_FROM_MPS
    hold = 15.0 if quick else BRAKE_HOLD_S
    top = max(speeds)
    t_depart = hold + brake_from / RATE_MPS2 + DWELL_S
    return {
        "seeds": SEEDS[:1] if quick else SEEDS,
        "speeds": speeds,
        "duration_s": QUICK_DURATION_S if quick else PAPER_DURATION_S,
        "brake_from_mps": brake_from,
        "brake_hold_s": hold,
        "dwell_s": DWELL_S,
        "departure_s": t_depart,
        "ramp_top_mps": top,
        "stop_duration_s": t_depart + top / RATE_MPS2 + 2.0,
        "quick": quick,
    }


def _constant_duration(v: float, st: dict) -> float:
    """Constant-speed runs: the calibration's length at low speed (it settles over distance)."""
    return st["duration_s"] * max(1.0, 15.0 / v)


def _run(seed: int, duration_s: float, **kw) -> list[ProcessedRun]:
    """The 12 cells (static_cases order) through the operational chain with track data."""
    runs = run_cases(
        static_cases(seed=seed, **kw),
        duration_s=duration_s,
        noise=OPERATIONAL_NOISE,
        noise_seed=NOISE_SEED,
    )
    return process(
        runs, classifier=load_classifier("with_track"), duration_s=duration_s, keep_conditions=True
    )


def _r2(pr: ProcessedRun, keep: np.ndarray, correction: np.ndarray | None = None) -> float:
    est = pr.x_est[:, I_M] if correction is None else pr.x_est[:, I_M] - correction
    return round(r2_percent(est[keep], truth_of(pr.run, "M_FF")[keep]), 2)


def _slide_detail(pr: ProcessedRun, keep: np.ndarray) -> dict:
    """Where a slide takes the creep moment away, R^2 divides by a vanishing variance: the
    slide fraction and the moment's spread and error beside it."""
    truth = truth_of(pr.run, "M_FF")[keep]
    err = pr.x_est[keep, I_M] - truth
    slide = pr.run.result.slide[0, keep, 0]
    return {
        "slide_fraction": round(float(slide.mean()), 3),
        "truth_std_Nm": round(float(truth.std()), 2),
        "error_rms_Nm": round(float(np.sqrt(np.mean(err * err))), 2),
    }


def _ff_chainage(pr: ProcessedRun) -> np.ndarray:
    return X_START_M + pr.run.result.s_m[0] + REACH_M


def _table(prs: list[ProcessedRun], fn) -> dict:
    return {s: {p.case.level: fn(p) for p in prs if p.case.scale == s} for s in SCALES}


def _min_tables(tables: list[dict]) -> dict:
    return {s: {lv: min(t[s][lv] for t in tables) for lv in LEVELS} for s in SCALES}


def _cells(table: dict) -> list:
    return [v for row in table.values() for v in row.values()]


class _Tally:
    """Windows by scale and true class, counted by the class given, and the unknown ones by
    why (:meth:`railgrip.estimation.classify.Classifier.decide`)."""

    def __init__(self):
        self.n: dict[tuple[str, str], Counter] = {}
        self.why: dict[str, Counter] = {}
        self._clf = load_classifier("with_track")

    def add(self, pr: ProcessedRun, windows) -> None:
        key = (pr.case.scale, LEVEL_CLASS[pr.case.level])
        self.n.setdefault(key, Counter()).update(o.adhesion_class for o in windows)
        cond = dict(zip(map(id, pr.results), pr.conditions or (), strict=False))
        why = self.why.setdefault(key[1], Counter())
        for o in windows:
            if o.adhesion_class == "unknown" and id(o) in cond:
                c = dict(cond[id(o)])
                v = c.pop("speed_mps")
                why[self._clf.decide(o.features, v, **c)[3] or "decided"] += 1

    @staticmethod
    def _summary(c: Counter, cls: str) -> dict:
        total = sum(c.values())
        return {
            "accuracy": c[cls] / total if total else None,
            "decided": (total - c["unknown"]) / total if total else None,
            "windows": total,
            "classed": {k: c[k] for k in ADHESION_CLASSES},
        }

    def result(self) -> dict:
        out = {}
        for cls in CLASSIFIER_CLASSES:
            total = sum((c for (_, k), c in self.n.items() if k == cls), Counter())
            out[cls] = {
                **self._summary(total, cls),
                "unknown_by_reason": dict(sorted(self.why.get(cls, Counter()).items())),
                "by_scale": {
                    s: self._summary(self.n.get((s, cls), Counter()), cls) for s in SCALES
                },
            }
        return out


def _t(o) -> float:
    return o.t_ns / 1e9


def envelope_data(*, quick: bool = False) -> dict:
    """Everything ``envelope.json`` holds (module docstring)."""
    st = _settings(quick)
    window_s = ESTIMATOR_CONFIG.window_s
    v_min = ESTIMATOR_CONFIG.min_speed_mps
    bias = CurvingBias(DEFAULT_SETUP)
    per_seed: dict[str, list] = {k: [] for k in ("curve", "curve_raw", "acceleration", "braking")}
    const_seed: dict[str, list] = {f"{v:g}": [] for v in st["speeds"]}
    ramp_seed: dict[str, list] = {f"{v:g}": [] for v in st["speeds"]}
    tallies = {
        k: _Tally() for k in ("straight", "curve", "curve_entered", "braking", "acceleration")
    }
    departure: list[dict] = []
    brake_detail: list[dict] = []
    by_speed: dict[str, _Tally] = {}
    top = st["ramp_top_mps"]
    for seed in st["seeds"]:
        # constant speed on straight track
        for v in st["speeds"]:
            dur = _constant_duration(v, st)
            prs = _run(seed, dur, speed_mps=v)
            const_seed[f"{v:g}"].append(
                _table(prs, lambda p: _r2(p, p.run.result.t_s >= TRANSIENT_S))
            )
            by_speed[f"{v:g}"] = by_speed.get(f"{v:g}", _Tally())
            for p in prs:
                settled = [o for o in p.results if _t(o) >= settle_s(v)]
                tallies["straight"].add(p, settled)
                by_speed[f"{v:g}"].add(p, settled)
        # the curve
        dur = st["duration_s"]
        cv = curve(dur)
        prs = _run(seed, dur, speed_mps=CURVE_SPEED_MPS, curves=(cv,))
        body = (cv.from_m + cv.transition_m, cv.to_m - cv.transition_m)
        correction = {}
        for p in prs:
            track = case_track(p.case, dur)
            x = _ff_chainage(p)
            _, mb = bias(track.curvature_at(x), track.cant_at(x), p.run.result.v_mps[0])
            correction[p.case] = mb
            tallies["curve"].add(
                p,
                [
                    o
                    for o in p.results
                    if _t(o) >= settle_s(CURVE_SPEED_MPS)
                    and o.from_m >= body[0]
                    and o.to_m <= body[1]
                ],
            )
        # the same curve entered synchronised, after straight running (as in service)
        hold = st["brake_hold_s"]
        cve = curve_entered(dur, hold)
        body_e = (cve.from_m + cve.transition_m, cve.to_m - cve.transition_m)
        for p in _run(seed, hold + dur, speed_mps=CURVE_SPEED_MPS, curves=(cve,)):
            tallies["curve_entered"].add(
                p, [o for o in p.results if o.from_m >= body_e[0] and o.to_m <= body_e[1]]
            )
        keep = prs[0].run.result.t_s >= TRANSIENT_S
        per_seed["curve"].append(_table(prs, lambda p, k=keep, c=correction: _r2(p, k, c[p.case])))
        per_seed["curve_raw"].append(_table(prs, lambda p, k=keep: _r2(p, k)))
        # a station stop: braking to a stand, dwell, away to the top speed
        hold, t_dep = st["brake_hold_s"], st["departure_s"]
        t_stand = hold + st["brake_from_mps"] / RATE_MPS2
        profile = stop_profile(st["brake_from_mps"], hold, DWELL_S, top)
        prs = _run(seed, st["stop_duration_s"], profile=profile)
        t = prs[0].run.result.t_s
        vv = prs[0].run.result.v_mps[0]
        t_top = t_dep + top / RATE_MPS2
        braking = (t >= max(TRANSIENT_S, hold)) & (t < t_stand) & (vv >= v_min)
        accel = (t >= t_dep) & (vv >= v_min) & (vv <= min(ACCEL_SCORED_TO_MPS, top))
        per_seed["braking"].append(_table(prs, lambda p, k=braking: _r2(p, k)))
        brake_detail.append(_table(prs, lambda p, k=braking: _slide_detail(p, k)))
        per_seed["acceleration"].append(_table(prs, lambda p, k=accel: _r2(p, k)))
        for v in st["speeds"]:
            lo = min(t_dep + v / RATE_MPS2 - 0.5 * SPEED_WINDOW_S, t_top - SPEED_WINDOW_S)
            sel = (t >= lo) & (t < lo + SPEED_WINDOW_S)
            ramp_seed[f"{v:g}"].append(_table(prs, lambda p, k=sel: _r2(p, k)))
        x_depart = X_START_M + float(profile.s_m[3]) + REACH_M
        for p in prs:
            est = [o for o in p.results if o.estimating]
            tallies["braking"].add(
                p, [o for o in est if _t(o) - window_s >= hold and _t(o) < t_stand]
            )
            tallies["acceleration"].add(
                p, [o for o in est if _t(o) - window_s >= t_dep and _t(o) <= t_top]
            )
            first = next(
                (o for o in p.results if _t(o) > t_dep and o.adhesion_class != "unknown"), None
            )
            departure.append(
                {
                    "seed": seed,
                    "scale": p.case.scale,
                    "level": p.case.level,
                    "distance_m": None if first is None else round(first.to_m - x_depart, 1),
                    "class": None if first is None else first.adhesion_class,
                }
            )
    r2 = {k: _min_tables(v) for k, v in per_seed.items()}
    const = {v: _min_tables(tabs) for v, tabs in const_seed.items()}
    ramp = {v: _min_tables(tabs) for v, tabs in ramp_seed.items()}
    shortfall = {
        v: {s: {lv: round(const[v][s][lv] - ramp[v][s][lv], 2) for lv in LEVELS} for s in SCALES}
        for v in const
    }
    dist = [d["distance_m"] for d in departure]
    return {
        "quantity": "M_FF R^2 [%] (eq. 33), first 5 s excluded; minimum over seeds per cell",
        "settings": {
            **{k: list(v) if isinstance(v, tuple) else v for k, v in st.items()},
            "curve": {**curve(st["duration_s"]).as_dict(), "speed_mps": CURVE_SPEED_MPS},
            "rate_mps2": RATE_MPS2,
            "acceleration_scored_mps": [v_min, min(ACCEL_SCORED_TO_MPS, top)],
            "speed_window_s": SPEED_WINDOW_S,
            "filter": "operational (railgrip.estimation.chain), 100 Hz",
            "noise": "OPERATIONAL_NOISE, default_rng(NOISE_SEED + i) per cell i",
            "noise_seed": NOISE_SEED,
            "classifier": "shipped calibration, with_track features",
            "min_speed_mps": v_min,
        },
        "r2": r2,
        "r2_per_seed": per_seed,
        "constant_speed": const,
        "speed_change": ramp,
        "speed_change_shortfall": shortfall,
        "braking_detail": brake_detail,
        "braking_detail_is": (
            "per seed and cell, over the braking samples scored: slide_fraction (samples with the "
            "front wheelset sliding), truth_std_Nm and error_rms_Nm of M_FF"
        ),
        "classification": {k: t.result() for k, t in tallies.items()},
        "classification_straight_by_speed": {v: t.result() for v, t in by_speed.items()},
        "departure": {
            "runs": departure,
            "max_m": None if None in dist else max(dist),
            "unclassified_runs": sum(d is None for d in dist),
        },
    }


def _range(table: dict) -> tuple[float, float]:
    cells = _cells(table)
    return min(cells), max(cells)


def _sections(data: dict) -> list[dict]:
    tgt = "none (railgrip's target, issue 13)"
    rows = []
    for k, label in (
        ("curve", f"a {CURVE_RADIUS_M:g} m curve, {CURVE_CANT_M * 1e3:g} mm cant"),
        ("acceleration", f"accelerating at {RATE_MPS2:g} m/s^2"),
        ("braking", f"braking at {RATE_MPS2:g} m/s^2"),
    ):
        lo, hi = _range(data["r2"][k])
        rows.append(
            Row(
                f"M_FF R^2, worst cell, {label}",
                tgt,
                f"{fmt(lo, 3, '%')} (best {fmt(hi, 3, '%')})",
                f"at least {R2_TARGET:g} % in every level x scale cell",
                at_least(lo, R2_TARGET, unit="points", decimals=2),
            )
        )
    for v, tab in data["speed_change_shortfall"].items():
        worst = max(_cells(tab))
        rows.append(
            Row(
                f"M_FF R^2 through the speed change at {v} m/s, worst cell",
                tgt,
                f"{fmt(worst, 3)} points below constant speed",
                f"within {SPEED_CHANGE_TOL:g} point of constant speed",
                at_most(worst, SPEED_CHANGE_TOL, unit="points"),
            )
        )
    for cond in ("curve", "curve_entered", "braking", "straight"):
        for cls, r in data["classification"][cond].items():
            acc = r["accuracy"]
            rows.append(
                Row(
                    f"windows classed {cls}, {cond} ({r['windows']} windows)",
                    tgt,
                    "no windows" if acc is None else fmt(acc, 3),
                    f"at least {CLASS_TARGET:g}",
                    at_least(acc, CLASS_TARGET),
                )
            )
    dep = data["departure"]
    rows.append(
        Row(
            "first classified window after a departure, furthest over all cells",
            tgt,
            f"never classified in {dep['unclassified_runs']} runs"
            if dep["max_m"] is None
            else fmt(dep["max_m"], 4, "m"),
            f"within {DEPARTURE_TARGET_M:g} m",
            at_most(dep["max_m"], DEPARTURE_TARGET_M, unit="m"),
        )
    )
    notes = [
        "R^2: minimum over the irregularity seeds per level x scale cell; curve: the filter's "
        "estimate less CurvingBias (envelope.json's r2.curve_raw without).",
        "Classification: fraction of windows classed as their level's class (unknown counts "
        "as wrong); envelope.json has the fraction decided.",
    ]
    return [
        section(
            "Envelope of normal service: curves, acceleration, braking, departure",
            "railgrip's targets (issue 13); not in the paper",
            rows,
            image="envelope.png",
            notes=notes,
        )
    ]


def _figure(path: Path, data: dict) -> None:
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    cells = [f"{s}/{lv}" for s in SCALES for lv in LEVELS]
    ax = axes[0, 0]
    for k in ("curve", "acceleration", "braking"):
        ax.plot(cells, np.maximum(_cells(data["r2"][k]), FIGURE_R2_FLOOR), marker="o", label=k)
    ax.axhline(R2_TARGET, color="grey", ls="--", lw=0.8)
    ax.set_ylim(FIGURE_R2_FLOOR - 1.0, 100.5)
    ax.set_ylabel("M_FF R$^2$ [%]")
    ax.set_title(
        f"(a) R$^2$ per cell (below {FIGURE_R2_FLOOR:g} % drawn at {FIGURE_R2_FLOOR:g})",
        fontsize=9,
    )
    ax.tick_params(axis="x", rotation=70, labelsize=7)
    ax.legend(fontsize=7)
    ax = axes[0, 1]
    speeds = [float(v) for v in data["constant_speed"]]
    for name, key, m in (("constant speed", "constant_speed", "o"), ("ramp", "speed_change", "s")):
        lo = [min(_cells(data[key][v])) for v in data[key]]
        hi = [max(_cells(data[key][v])) for v in data[key]]
        ax.plot(speeds, lo, marker=m, label=f"{name}, worst cell")
        ax.plot(speeds, hi, marker=m, ls=":", label=f"{name}, best cell")
    ax.set_xlabel("speed [m/s]")
    ax.set_ylabel("M_FF R$^2$ [%]")
    ax.set_title("(b) constant speed against the speed change", fontsize=9)
    ax.legend(fontsize=7)
    ax = axes[1, 0]
    conds = list(data["classification"])
    width = 0.8 / len(CLASSIFIER_CLASSES)
    for i, cls in enumerate(CLASSIFIER_CLASSES):
        acc = [data["classification"][c][cls]["accuracy"] or 0.0 for c in conds]
        ax.bar(np.arange(len(conds)) + i * width, acc, width, label=cls)
    ax.axhline(CLASS_TARGET, color="grey", ls="--", lw=0.8)
    ax.set_xticks(np.arange(len(conds)) + width, conds)
    ax.set_ylabel("fraction classed right")
    ax.set_title("(c) classification per class", fontsize=9)
    ax.legend(fontsize=7)
    ax = axes[1, 1]
    runs = data["departure"]["runs"]
    ax.bar(
        range(len(runs)),
        [np.nan if r["distance_m"] is None else r["distance_m"] for r in runs],
    )
    ax.axhline(DEPARTURE_TARGET_M, color="grey", ls="--", lw=0.8)
    ax.set_xticks(
        range(len(runs)),
        [f"{r['scale']}/{r['level']}/{r['seed']}" for r in runs],
        rotation=80,
        fontsize=6,
    )
    ax.set_ylabel("distance [m]")
    ax.set_title("(d) departure to the first classified window", fontsize=9)
    fig.suptitle("Envelope of normal service (operational chain, track data)", fontsize=10)
    _save(fig, path)


def envelope(out_dir: Path, *, quick: bool = False) -> dict:
    """``envelope.json`` and ``envelope.png`` (module docstring)."""
    data = envelope_data(quick=quick)
    write_json(out_dir / "envelope.json", data)
    _figure(out_dir / "envelope.png", data)
    return {
        "r2_range": {k: _range(v) for k, v in data["r2"].items()},
        "departure_max_m": data["departure"]["max_m"],
        "sections": _sections(data),
        "files": ["envelope.json", "envelope.png"],
    }


__all__ = ["envelope", "envelope_data"]
