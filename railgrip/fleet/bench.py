"""``railgrip fleet bench`` and ``railgrip fleet soak``: the offline chain over many generated
scenarios, and the distribution of every score.

One *seed* is one scenario of :func:`railgrip.fleet.generate.generate`, run through
:func:`railgrip.fleet.offline.offline_run` (the same picture as the pipeline) and scored by
:func:`railgrip.fleet.score.score` against its truth with the picture's history and alert
events, as ``railgrip fleet run --offline`` scores it (``tests/unit/test_fleet_bench.py``
checks the two agree). Seeds run in worker processes when ``jobs`` > 1 (numba and the
simulation hold the interpreter, so threads would not help). A seed that fails (the scenario
does not generate, the chain raises) is an entry with ``ok`` false and its error, counted in
``n_failed``; a worker process that dies fails the seeds it had not finished.

The summary (:func:`summarise`) holds

- ``per_seed``: each seed's score totals (``railgrip.fleet.score``), its patches (with the
  speed of every train that crossed each while it was active), its false alarms (with the
  irregularity scale where they were, the worst class shown and the trains behind them) and
  its train-km per irregularity scale and speed band;
- ``distribution``: for every score total, its distribution over the seeds that ran and
  have a value (``n``, ``min``, ``p10``, ``median``, ``p90``, ``max``, ``mean``; percentiles
  by ``numpy.percentile``'s linear interpolation);
- ``pooled``: the figures over every patch, region and train-km of all seeds together
  (recall = found / observable, precision = true regions / regions, false alarms per 1000
  train-km = false alarms / train-km) and the distributions of localisation error, latency
  and time to clear over every patch; ``targets_met`` compares them with :data:`TARGETS`;
  ``by_condition`` the recall, localisation and latency of the patches of each condition
  of :data:`railgrip.fleet.generate.CONDITIONS` (a patch is "curve" where any of it lies
  in a curve or its transitions, "speed_change" where a train brakes or accelerates on it
  while it is active, "straight" where neither; a patch may be both curve and
  speed_change), and the false alarms with the train-km of each condition.

The soak (:func:`soak_seeds`, :func:`summarise_soak`) is the same per-seed run on patch-free
scenarios: every reported region is a false alarm.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from railgrip.errors import ConfigError
from railgrip.fleet.generate import (
    CONDITIONS,
    GenerateConfig,
    conditions_at,
    generate_scenario,
    train_km_by,
)
from railgrip.fleet.scenario import Scenario
from railgrip.fleet.score import score
from railgrip.physics.track import curve_profile
from railgrip.records import LOW_CLASSES, Alert

if TYPE_CHECKING:
    from railgrip.fleet.offline import OfflineRun

__all__ = [
    "HELD_OUT_SEEDS",
    "TARGETS",
    "TUNING_SEEDS",
    "format_bench",
    "format_soak",
    "parse_seeds",
    "run_seed",
    "run_seeds",
    "soak_seeds",
    "summarise",
    "summarise_soak",
]

HELD_OUT_SEEDS: tuple[int, ...] = tuple(range(101, 111))
"""Seeds held out from tuning: never look at their scores while choosing windows, gates,
thresholds or resolutions; report on them once the choice is made. ``bench/fleet/`` holds
their bench (``bench.json``, ``bench.md``) and the command that made it."""

TUNING_SEEDS: tuple[int, ...] = tuple(range(1, 21))
"""The seeds ``railgrip fleet bench`` runs by default, the ones to tune on."""

#: the targets of issue 14 ("What it must show") on the pooled figures
TARGETS = {
    "recall": 0.97,  # at least
    "precision": 0.97,  # at least
    "localisation_error_m_p90": 20.0,  # [m] at most
    "localisation_error_m_max": 40.0,  # [m] at most
    "latency_s_max": 10.0,  # [s] at most
    "false_alarms_per_1000_train_km": 0.5,  # at most (on the soak)
}

#: the score totals (``score()["totals"]``) whose distribution over seeds is summarised
SCORES = (
    "recall",
    "precision",
    "localisation_error_m_max",
    "localisation_error_m_mean",
    "latency_s_max",
    "latency_s_mean",
    "false_alarms",
    "false_alarms_per_1000_train_km",
    "time_to_clear_s_max",
    "passes_to_clear_max",
    "n_patches",
    "n_observable",
    "n_found",
    "n_regions",
    "n_true_regions",
    "train_km",
)

#: the per-patch fields of the score kept in a seed's entry
PATCH_FIELDS = (
    "route",
    "from_m",
    "to_m",
    "level",
    "t_from_s",
    "t_to_s",
    "observable",
    "found",
    "first_pass_s",
    "latency_s",
    "from_error_m",
    "to_error_m",
    "localisation_error_m",
    "cleared",
    "time_to_clear_s",
    "passes_to_clear",
)


def parse_seeds(spec: str) -> list[int]:
    """Seeds from ``"1-20"``, ``"3"``, ``"1,4,9-12"`` (ranges inclusive), in order, once each."""
    seeds: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
            else:
                a = b = int(part)
        except ValueError:
            raise ConfigError(
                f"--seeds {spec!r}: {part!r} is not a seed or range (N or N-M, comma separated)"
            ) from None
        if a < 0 or b < a:
            raise ConfigError(f"--seeds {spec!r}: {part!r} is not a range N-M with 0 <= N <= M")
        seeds += [s for s in range(a, b + 1) if s not in seeds]
    return seeds


# --------------------------------------------------------------------------------------
# One seed
# --------------------------------------------------------------------------------------


def picture_records(run: OfflineRun) -> tuple[list[dict], list[dict], list[dict]]:
    """(final segments, segment history, alert events) of an offline run, as dicts with the
    keys ``railgrip fleet run --offline`` writes (network.json, history.jsonl)."""
    segments = [s.to_jsonable() for s in run.picture.segments()]
    history, alerts = [], []
    for o in run.outputs:
        (alerts if isinstance(o, Alert) else history).append(o.to_jsonable())
    return segments, history, alerts


def _scale_at(sc: Scenario, route: str, x_m: float) -> str:
    r = sc.route(route)
    for a, b, s in r.sections:
        if a <= x_m < b:
            return str(s)
    return str(r.scale)


def _in_curve(sc: Scenario, route: str, a: float, b: float) -> float | None:
    """The least radius [m] of the curves (transitions included) on ``a``..``b`` of a
    route, None where it is straight."""
    r = sc.route(route)
    if not r.curves:
        return None
    x = np.linspace(a, b, max(2, math.ceil((b - a) / 1.0) + 1))
    kappa = float(np.abs(curve_profile(x, r.curves)[0]).max())
    return 1.0 / kappa if kappa > 0 else None


def _speed_change(sc: Scenario, tr, t0: float, t1: float) -> bool:
    """Whether train ``tr`` brakes or accelerates at some time within ``t0``..``t1``."""
    t = np.linspace(t0, t1, max(2, math.ceil((t1 - t0) / 0.1) + 1))
    return bool(conditions_at(sc, tr, t)[1].any())


def _passes(sc: Scenario, p: dict) -> list[dict]:
    """The trains whose body centre was on a patch while it was active, in time order:
    train, its mean speed over the patch [m/s], the time it entered the patch or the
    patch appeared under it [s], and whether it braked or accelerated there."""
    out = []
    t_from = p["t_from_s"] if p["t_from_s"] is not None else 0.0
    t_to = p["t_to_s"] if p["t_to_s"] is not None else math.inf
    for tr in sc.trains:
        if tr.route != p["route"]:
            continue
        lo, hi = sorted((tr.start_m, tr.end_m))
        a, b = max(lo, p["from_m"]), min(hi, p["to_m"])
        if a >= b:
            continue
        ta, tb = sorted((tr.time_at(a), tr.time_at(b)))
        o0, o1 = max(ta, t_from), min(tb, t_to)
        if o1 > o0:
            out.append(
                {
                    "train": tr.id,
                    "speed_mps": (b - a) / (tb - ta),
                    "t_s": o0,
                    "speed_change": _speed_change(sc, tr, o0, o1),
                }
            )
    return sorted(out, key=lambda d: d["t_s"])


def _mean_speed(tr) -> float:
    """A train's mean speed over its run [m/s] (its speed, at constant speed)."""
    return abs(tr.end_m - tr.start_m) / tr.duration_s


def patch_conditions(sc: Scenario, p: dict, passes: list[dict]) -> list[str]:
    """The conditions of :data:`CONDITIONS` a patch is counted under (module docstring)."""
    out = []
    if _in_curve(sc, p["route"], p["from_m"], p["to_m"]) is not None:
        out.append("curve")
    if any(q["speed_change"] for q in passes):
        out.append("speed_change")
    return out or ["straight"]


def _region_conditions(sc: Scenario, g: dict, trains: list[str]) -> list[str]:
    """The conditions of a false alarm: in a curve, or where a train behind it braked or
    accelerated over it."""
    out = []
    if _in_curve(sc, g["route"], g["from_m"], g["to_m"]) is not None:
        out.append("curve")
    for tr in sc.trains:
        if tr.id not in trains:
            continue
        ta, tb = sorted((tr.time_at(g["from_m"]), tr.time_at(g["to_m"])))
        if math.isfinite(ta) and math.isfinite(tb) and _speed_change(sc, tr, ta, tb):
            out.append("speed_change")
            break
    return out or ["straight"]


def _false_alarms(sc: Scenario, regions: list[dict], history: list[dict]) -> list[dict]:
    """The reported regions that match no patch, with where and what they showed."""
    speeds = {t.id: _mean_speed(t) for t in sc.trains}
    out = []
    for g in regions:
        if g["patches"]:
            continue
        t0 = g["t_first_s"] if g["t_first_s"] is not None else -math.inf
        t1 = g["t_last_s"] if g["t_last_s"] is not None else math.inf
        shown = [
            h
            for h in history
            if h["route"] == g["route"]
            and h["class"] in LOW_CLASSES
            and h["from_m"] < g["to_m"]
            and g["from_m"] < h["to_m"]
            and t0 <= h["last_update_s"] <= t1
        ]
        trains = sorted({t for h in shown for t in h["trains"]})
        out.append(
            {
                "route": g["route"],
                "from_m": g["from_m"],
                "to_m": g["to_m"],
                "t_first_s": g["t_first_s"],
                "t_last_s": g["t_last_s"],
                "scale": _scale_at(sc, g["route"], 0.5 * (g["from_m"] + g["to_m"])),
                "worst_class": "vlow" if any(h["class"] == "vlow" for h in shown) else "low",
                "max_confidence": max((h["confidence"] for h in shown), default=None),
                "trains": trains,
                "train_speeds_mps": [speeds[t] for t in trains if t in speeds],
                "conditions": _region_conditions(sc, g, trains),
            }
        )
    return out


def run_seed(seed: int, cfg: GenerateConfig) -> dict:
    """Generate, run and score one seed: its entry (module docstring); never raises for a
    failing seed (``ok`` false and ``error``)."""
    t0, c0 = time.monotonic(), time.process_time()
    try:
        sc = generate_scenario(seed, cfg)
        # the chain is loaded here, not with the module: the help pages and the summaries
        # need none of it
        from railgrip.fleet.offline import offline_run

        run = offline_run(sc)
        segments, history, alerts = picture_records(run)
        result = score(sc, segments, alerts, history)
    except Exception as exc:  # a bench reports any failure of a seed and goes on
        return {
            "seed": seed,
            "ok": False,
            "error": f"{type(exc).__name__}: {exc}",
            "wall_s": time.monotonic() - t0,
            "cpu_s": time.process_time() - c0,
        }
    patches = []
    for e in result["patches"]:
        p = {k: e[k] for k in PATCH_FIELDS}
        p["length_m"] = e["to_m"] - e["from_m"]
        p["passes"] = _passes(sc, e)
        t1 = e["first_pass_s"]
        first = [q for q in p["passes"] if t1 is not None and abs(q["t_s"] - t1) < 1e-6]
        p["first_pass_speed_mps"] = first[0]["speed_mps"] if first else None
        p["min_radius_m"] = _in_curve(sc, e["route"], e["from_m"], e["to_m"])
        p["conditions"] = patch_conditions(sc, e, p["passes"])
        patches.append(p)
    return {
        "seed": seed,
        "ok": True,
        "wall_s": time.monotonic() - t0,
        "cpu_s": time.process_time() - c0,
        "trains": len(sc.trains),
        "routes": len(sc.routes),
        "observations": run.observations,
        "totals": result["totals"],
        "patches": patches,
        "false_alarms": _false_alarms(sc, result["regions"], history),
        "alerts": result["alerts"],
        "train_km_by": train_km_by(sc),
    }


def _failed(seed: int, error: str) -> dict:
    return {"seed": seed, "ok": False, "error": error, "wall_s": None, "cpu_s": None}


def run_seeds(
    seeds: Sequence[int],
    cfg: GenerateConfig,
    *,
    jobs: int = 1,
    progress: Callable[[str], None] | None = None,
    evaluate: Callable[[int, GenerateConfig], dict] = run_seed,
) -> list[dict]:
    """``evaluate(seed, cfg)`` of every seed (in this process for ``jobs`` = 1, else in a
    pool of ``jobs`` spawned worker processes), in the order of ``seeds``; ``progress`` gets
    one line per finished seed."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"--jobs must be an integer >= 1, got {jobs!r}")
    if not seeds:
        raise ConfigError("no seeds to run; give --seeds N-M")
    say = progress or (lambda s: None)
    results: dict[int, dict] = {}
    t0 = time.monotonic()

    def done(res: dict) -> None:
        results[res["seed"]] = res
        say(f"[{len(results)}/{len(seeds)} {time.monotonic() - t0:.0f} s] {_line(res)}")

    if jobs == 1:
        for s in seeds:
            try:
                res = evaluate(s, cfg)
            except Exception as exc:  # as from a worker: counted, and the others run
                res = _failed(s, f"{type(exc).__name__}: {exc}")
            done(res)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(jobs, len(seeds)), mp_context=ctx) as pool:
            futures = {pool.submit(evaluate, s, cfg): s for s in seeds}
            for fut in as_completed(futures):
                try:
                    res = fut.result()
                except Exception as exc:  # the worker died (BrokenProcessPool) or raised
                    res = _failed(futures[fut], f"{type(exc).__name__}: {exc}")
                done(res)
    return [results[s] for s in seeds]


def _fmt(x, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def _line(res: dict) -> str:
    if not res["ok"]:
        return f"seed {res['seed']}: FAILED: {res['error']}"
    t = res["totals"]
    return (
        f"seed {res['seed']}: {res['trains']} trains, {t['train_km']:.1f} train-km, "
        f"recall {_fmt(t['recall'])} ({t['n_found']}/{t['n_observable']}), precision "
        f"{_fmt(t['precision'])}, false alarms {t['false_alarms']}, localisation max "
        f"{_fmt(t['localisation_error_m_max'], '.0f')} m, latency max "
        f"{_fmt(t['latency_s_max'], '.1f')} s ({res['wall_s']:.0f} s)"
    )


# --------------------------------------------------------------------------------------
# Summaries
# --------------------------------------------------------------------------------------


def distribution(values: Iterable[float | None]) -> dict:
    """n, min, p10, median, p90, max and mean of the values that are not None (all None
    but ``n`` = 0 when there are none)."""
    xs = np.array([float(v) for v in values if v is not None], dtype=np.float64)
    if xs.size == 0:
        return {"n": 0, **dict.fromkeys(("min", "p10", "median", "p90", "max", "mean"))}
    p10, med, p90 = np.percentile(xs, [10.0, 50.0, 90.0])
    return {
        "n": int(xs.size),
        "min": float(xs.min()),
        "p10": float(p10),
        "median": float(med),
        "p90": float(p90),
        "max": float(xs.max()),
        "mean": float(xs.mean()),
    }


def _held_out(seeds: Sequence[int]) -> str:
    held = [s in HELD_OUT_SEEDS for s in seeds]
    return "all" if all(held) else "none" if not any(held) else "some"


def _pooled(ok: list[dict]) -> dict:
    patches = [p for r in ok for p in r["patches"]]
    observable = [p for p in patches if p["observable"]]
    found = [p for p in observable if p["found"]]
    n_regions = sum(r["totals"]["n_regions"] for r in ok)
    n_true = sum(r["totals"]["n_true_regions"] for r in ok)
    n_false = sum(r["totals"]["false_alarms"] for r in ok)
    km = sum(r["totals"]["train_km"] for r in ok)
    loc = distribution(p["localisation_error_m"] for p in found)
    lat = distribution(p["latency_s"] for p in found)
    pooled = {
        "n_seeds": len(ok),
        "n_patches": len(patches),
        "n_observable": len(observable),
        "n_found": len(found),
        "recall": len(found) / len(observable) if observable else None,
        "n_regions": n_regions,
        "n_true_regions": n_true,
        "precision": n_true / n_regions if n_regions else None,
        "false_alarms": n_false,
        "train_km": km,
        "false_alarms_per_1000_train_km": n_false / (km / 1000.0) if km > 0 else None,
        "localisation_error_m": loc,
        "latency_s": lat,
        "time_to_clear_s": distribution(p["time_to_clear_s"] for p in patches),
    }
    figures = {
        "recall": pooled["recall"],
        "precision": pooled["precision"],
        "localisation_error_m_p90": loc["p90"],
        "localisation_error_m_max": loc["max"],
        "latency_s_max": lat["max"],
        "false_alarms_per_1000_train_km": pooled["false_alarms_per_1000_train_km"],
    }
    at_least = ("recall", "precision")
    pooled["targets_met"] = {
        k: None
        if figures[k] is None
        else (figures[k] >= TARGETS[k] if k in at_least else figures[k] <= TARGETS[k])
        for k in TARGETS
    }
    pooled["by_condition"] = _by_condition(ok)
    pooled["missed"] = [
        {
            "seed": r["seed"],
            **{k: p[k] for k in ("route", "from_m", "length_m", "level")},
            "speeds_mps": [q["speed_mps"] for q in p["passes"]],
            "conditions": p.get("conditions", []),
        }
        for r in ok
        for p in r["patches"]
        if p["observable"] and not p["found"]
    ]
    return pooled


def _by_condition(ok: list[dict]) -> dict:
    """Per condition: the patches' recall, localisation error and latency, the false alarms
    and the train-km (module docstring)."""
    out = {}
    for c in CONDITIONS:
        patches = [p for r in ok for p in r["patches"] if c in p.get("conditions", ())]
        observable = [p for p in patches if p["observable"]]
        found = [p for p in observable if p["found"]]
        alarms = sum(c in f.get("conditions", ()) for r in ok for f in r["false_alarms"])
        km = sum(r["train_km_by"].get("condition", {}).get(c, 0.0) for r in ok)
        out[c] = {
            "n_patches": len(patches),
            "n_observable": len(observable),
            "n_found": len(found),
            "recall": len(found) / len(observable) if observable else None,
            "localisation_error_m": distribution(p["localisation_error_m"] for p in found),
            "latency_s": distribution(p["latency_s"] for p in found),
            "false_alarms": alarms,
            "train_km": km,
            "false_alarms_per_1000_train_km": alarms / (km / 1000.0) if km > 0 else None,
        }
    return out


def summarise(results: list[dict], cfg: GenerateConfig, command: str = "") -> dict:
    """bench.json (module docstring) of the per-seed results of :func:`run_seeds`."""
    ok = [r for r in results if r["ok"]]
    seeds = [r["seed"] for r in results]
    return {
        "command": command,
        "seeds": seeds,
        "held_out": _held_out(seeds),
        "generate": cfg.to_dict(),
        "cores": os.cpu_count(),
        "wall_s_total": sum(r["wall_s"] or 0.0 for r in results),
        "cpu_s_total": sum(r["cpu_s"] or 0.0 for r in results),
        "n_seeds": len(results),
        "n_ok": len(ok),
        "n_failed": len(results) - len(ok),
        "failed": [{"seed": r["seed"], "error": r["error"]} for r in results if not r["ok"]],
        "targets": dict(TARGETS),
        "pooled": _pooled(ok),
        "distribution": {k: distribution(r["totals"][k] for r in ok) for k in SCORES},
        "per_seed": results,
    }


def format_bench(doc: dict) -> str:
    """bench.md: the pooled figures against the targets, the distributions over seeds, one
    row per seed, the failed seeds and the patches missed."""
    p = doc["pooled"]
    loc, lat = p["localisation_error_m"], p["latency_s"]
    met = p["targets_met"]

    def ok(k):
        return "-" if met[k] is None else "yes" if met[k] else "**no**"

    tg = doc["targets"]
    lines = [
        "# fleet bench",
        "",
        f"`{doc['command']}`" if doc["command"] else "",
        "",
        f"Seeds {_seed_text(doc['seeds'])} (held out from tuning: {doc['held_out']}); "
        f"{doc['n_ok']} ran, {doc['n_failed']} failed; {p['train_km']:.0f} train-km, "
        f"{p['n_patches']} patches ({p['n_observable']} passed over while active).",
        _timing_text(doc),
        "",
        "| pooled over all seeds | value | target | met |",
        "|---|---|---|---|",
        f"| recall | {_fmt(p['recall'], '.3f')} ({p['n_found']}/{p['n_observable']}) | "
        f">= {tg['recall']} | {ok('recall')} |",
        f"| precision | {_fmt(p['precision'], '.3f')} ({p['n_true_regions']}/"
        f"{p['n_regions']}) | >= {tg['precision']} | {ok('precision')} |",
        f"| localisation error p90 [m] | {_fmt(loc['p90'], '.1f')} | <= "
        f"{tg['localisation_error_m_p90']:g} | {ok('localisation_error_m_p90')} |",
        f"| localisation error max [m] | {_fmt(loc['max'], '.1f')} | <= "
        f"{tg['localisation_error_m_max']:g} | {ok('localisation_error_m_max')} |",
        f"| detection latency max [s] | {_fmt(lat['max'], '.1f')} | <= "
        f"{tg['latency_s_max']:g} | {ok('latency_s_max')} |",
        f"| false alarms per 1000 train-km | {_fmt(p['false_alarms_per_1000_train_km'])} "
        f"({p['false_alarms']} in {p['train_km']:.0f} train-km) | <= "
        f"{tg['false_alarms_per_1000_train_km']:g} | {ok('false_alarms_per_1000_train_km')} |",
        "",
        "| by condition | recall | localisation p90 / max [m] | latency max [s] | false alarms "
        "(train-km) |",
        "|---|---|---|---|---|",
        *(
            f"| {c} | {_fmt(d['recall'], '.3f')} ({d['n_found']}/{d['n_observable']}) | "
            f"{_fmt(d['localisation_error_m']['p90'], '.1f')} / "
            f"{_fmt(d['localisation_error_m']['max'], '.1f')} | "
            f"{_fmt(d['latency_s']['max'], '.1f')} | {d['false_alarms']} "
            f"({d['train_km']:.0f}) |"
            for c, d in p.get("by_condition", {}).items()
        ),
        "",
        "| per seed | n | min | p10 | median | p90 | max | mean |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, d in doc["distribution"].items():
        cells = " | ".join(
            _fmt(d[s], ".3g") for s in ("min", "p10", "median", "p90", "max", "mean")
        )
        lines.append(f"| {k} | {d['n']} | {cells} |")
    lines += [
        "",
        "| seed | trains | train-km | found | recall | precision | false alarms | loc max [m] "
        "| latency max [s] | wall [s] | CPU [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["per_seed"]:
        if not r["ok"]:
            lines.append(f"| {r['seed']} | FAILED: {r['error']} |||||||||")
            continue
        t = r["totals"]
        lines.append(
            f"| {r['seed']} | {r['trains']} | {t['train_km']:.1f} | {t['n_found']}/"
            f"{t['n_observable']} | {_fmt(t['recall'])} | {_fmt(t['precision'])} | "
            f"{t['false_alarms']} | {_fmt(t['localisation_error_m_max'], '.0f')} | "
            f"{_fmt(t['latency_s_max'], '.1f')} | {r['wall_s']:.0f} | {r['cpu_s']:.0f} |"
        )
    if p["missed"]:
        lines += ["", "Patches missed (seed route from_m length level: speeds of the passes):"]
        for m in p["missed"]:
            speeds = ", ".join(f"{v:g}" for v in m["speeds_mps"])
            lines.append(
                f"- {m['seed']} {m['route']} {m['from_m']:.0f} m {m['length_m']:.0f} m "
                f"{m['level']} ({', '.join(m.get('conditions', [])) or '-'}): {speeds} m/s"
            )
    return "\n".join(lines) + "\n"


def _timing_text(doc: dict) -> str:
    if "elapsed_s" not in doc:
        return ""
    load = ", ".join(f"{x:.1f}" for x in doc["load_average_1min"])
    return (
        f"\n{doc['elapsed_s'] / 60:.1f} min with {doc['jobs']} job(s) on {doc['cores']} cores "
        f"(1-minute load average {load} at the start and the end), "
        f"{doc['cpu_s_total'] / 60:.1f} CPU-min in the seeds' processes."
    )


def _seed_text(seeds: Sequence[int]) -> str:
    if seeds and list(seeds) == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ",".join(str(s) for s in seeds)


# --------------------------------------------------------------------------------------
# The soak
# --------------------------------------------------------------------------------------


def soak_config(cfg: GenerateConfig) -> GenerateConfig:
    """``cfg`` without patches."""
    return replace(cfg, patches=0, close_pairs=0)


def soak_seeds(seed: int, train_km: float, cfg: GenerateConfig) -> list[tuple[int, float]]:
    """(seed, train-km) of the patch-free scenarios of soak ``seed``: seeds ``1000 * seed``,
    ``1000 * seed + 1``, ... until their train-km add up to ``train_km`` [km]."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"--seed must be an integer >= 0, got {seed!r}")
    if not (isinstance(train_km, int | float) and 0 < train_km <= 100_000):
        raise ConfigError(f"--train-km must be within 0..100000, got {train_km!r}")
    out, total = [], 0.0
    cfg = soak_config(cfg)
    while total < train_km:
        if len(out) >= 1000:
            raise ConfigError("a soak of more than 1000 scenarios; lower --train-km")
        s = 1000 * seed + len(out)
        km = generate_scenario(s, cfg).train_km
        out.append((s, km))
        total += km
    return out


def summarise_soak(results: list[dict], cfg: GenerateConfig, target_km: float, command=""):
    """soak.json: the false alarms of patch-free scenarios per 1000 train-km, with the
    count, the train-km (per irregularity scale and speed band) and every false alarm."""
    ok = [r for r in results if r["ok"]]
    km = sum(r["totals"]["train_km"] for r in ok)
    n = sum(r["totals"]["false_alarms"] for r in ok)
    by: dict[str, dict[str, float]] = {"scale": {}, "speed_mps": {}, "condition": {}}
    alarms_by_scale: dict[str, int] = {}
    alarms_by_condition = dict.fromkeys(CONDITIONS, 0)
    for r in ok:
        for kind in by:
            for k, v in r["train_km_by"].get(kind, {}).items():
                by[kind][k] = by[kind].get(k, 0.0) + v
        for fa in r["false_alarms"]:
            alarms_by_scale[fa["scale"]] = alarms_by_scale.get(fa["scale"], 0) + 1
            for c in fa.get("conditions", ()):
                alarms_by_condition[c] += 1
    km_c = by["condition"]
    return {
        "command": command,
        "generate": soak_config(cfg).to_dict(),
        "target_train_km": target_km,
        "seeds": [r["seed"] for r in results],
        "n_ok": len(ok),
        "n_failed": len(results) - len(ok),
        "failed": [{"seed": r["seed"], "error": r["error"]} for r in results if not r["ok"]],
        "train_km": km,
        "short_of_target_km": max(0.0, target_km - km),
        "false_alarms": n,
        "false_alarms_per_1000_train_km": n / (km / 1000.0) if km > 0 else None,
        "target_false_alarms_per_1000_train_km": TARGETS["false_alarms_per_1000_train_km"],
        "train_km_by": {k: dict(sorted(v.items())) for k, v in by.items()},
        "false_alarms_by_scale": dict(sorted(alarms_by_scale.items())),
        "false_alarms_by_condition": alarms_by_condition,
        "false_alarms_per_1000_train_km_by_condition": {
            c: n_c / (km_c[c] / 1000.0) if km_c.get(c, 0.0) > 0 else None
            for c, n_c in alarms_by_condition.items()
        },
        "cores": os.cpu_count(),
        "wall_s_total": sum(r["wall_s"] or 0.0 for r in results),
        "cpu_s_total": sum(r["cpu_s"] or 0.0 for r in results),
        "alarms": [{"seed": r["seed"], **fa} for r in ok for fa in r["false_alarms"]],
        "per_seed": [
            {k: r[k] for k in ("seed", "ok", "wall_s", "cpu_s")}
            | (
                {
                    "train_km": r["totals"]["train_km"],
                    "false_alarms": r["totals"]["false_alarms"],
                    "trains": r["trains"],
                }
                if r["ok"]
                else {"error": r["error"]}
            )
            for r in results
        ],
    }


def format_soak(doc: dict) -> str:
    """A few lines: the rate, the count, the train-km and where the false alarms were."""
    rate = doc["false_alarms_per_1000_train_km"]
    lines = [
        f"soak: {doc['false_alarms']} false alarms in {doc['train_km']:.0f} train-km "
        f"({_fmt(rate)} per 1000 train-km; target <= "
        f"{doc['target_false_alarms_per_1000_train_km']:g}) over {doc['n_ok']} patch-free "
        f"scenarios ({doc['n_failed']} failed)",
        _timing_text(doc).strip(),
        "train-km by scale: "
        + ", ".join(f"{k} {v:.0f}" for k, v in doc["train_km_by"]["scale"].items()),
        "train-km by speed [m/s]: "
        + ", ".join(f"{k} {v:.0f}" for k, v in doc["train_km_by"]["speed_mps"].items()),
        "by condition (false alarms in train-km): "
        + ", ".join(
            f"{c} {doc['false_alarms_by_condition'][c]} in {v:.0f}"
            for c, v in doc["train_km_by"].get("condition", {}).items()
        ),
    ]
    if doc["short_of_target_km"] > 0:
        lines.append(f"SHORT of the target by {doc['short_of_target_km']:.0f} train-km")
    for f in doc["failed"]:
        lines.append(f"seed {f['seed']} FAILED: {f['error']}")
    for a in doc["alarms"]:
        lines.append(
            f"false alarm: seed {a['seed']} {a['route']} {a['from_m']:.0f}-{a['to_m']:.0f} m "
            f"({a['scale']} scale) {a['worst_class']}, trains "
            + ", ".join(
                f"{t} ({v:g} m/s)" for t, v in zip(a["trains"], a["train_speeds_mps"], strict=True)
            )
        )
    return "\n".join(lines) + "\n"


def write_text(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file beside it (never half a file)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
