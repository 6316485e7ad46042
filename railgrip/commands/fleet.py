"""Fleet scenarios: simulate every train, run the pipeline, score the network picture.

::

    railgrip fleet simulate scenarios/demo.toml --out out/demo   # MCAP per train + truth
    railgrip fleet run scenarios/demo.toml --out out/demo        # simulate (or reuse) + pipeline
    railgrip fleet run scenarios/demo.toml --out out/off --offline   # the same chain, one process
    railgrip fleet score out/demo                                # score.json against the truth
    railgrip fleet generate --seed 7 --out gen7.toml             # a random valid scenario
    railgrip fleet bench --seeds 1-20 --jobs 2 --out out/bench   # offline over many seeds
    railgrip fleet soak --train-km 2000 --seed 1 --out out/soak  # false alarms, no patches
    railgrip fleet bench --profile service --seeds 1-20 --jobs 2 --out out/bench   # in service

What ``DIR`` holds after each: :mod:`railgrip.orchestrate.fleetdir`. A run's results appear
only once it is complete (``DIR/run.json``), and ``score`` refuses a folder without one.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from railgrip.orchestrate.fleetdir import simulate_to_dir

EXAMPLES = """\
examples:
  railgrip fleet simulate scenarios/demo.toml --out out/demo   MCAP per train + truth
  railgrip fleet run scenarios/demo.toml --out out/demo        simulate (or reuse) + pipeline
  railgrip fleet score out/demo                                score.json against the truth
  railgrip fleet generate --seed 7 --out gen7.toml             a random valid scenario
  railgrip fleet bench --seeds 1-20 --jobs 2 --out out/bench   offline over many seeds
  railgrip fleet soak --train-km 2000 --seed 1 --out out/soak  false alarms, no patches
  railgrip fleet bench --profile service --seeds 1-20 --out out/bench
                                         curves, stations, line speeds (bench_service.json)"""


def configure(parser) -> None:
    parser.epilog = EXAMPLES
    sub = parser.add_subparsers(
        dest="fleet_command", required=True, title="actions", metavar="ACTION"
    )
    p = sub.add_parser(
        "simulate",
        help="simulate every train of a scenario to MCAP",
        description="Simulate every train of SCENARIO and write into DIR one MCAP recording "
        "per train, the routes' track irregularity and the truth (patches, timetables).",
        epilog="example:\n  railgrip fleet simulate scenarios/demo.toml --out out/demo",
    )
    p.add_argument("scenario", type=Path, metavar="SCENARIO", help="scenario file (TOML)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write")
    p.add_argument("--chunk", type=float, default=20.0, metavar="S", help="simulation chunk [s]")
    p.set_defaults(_action=cmd_simulate)
    p = sub.add_parser(
        "run",
        help="simulate (or reuse DIR), run the pipeline, write the picture",
        description="Simulate SCENARIO into DIR (or reuse the simulation there if it is of "
        "the same scenario), start the streaming pipeline, replay every train through it and "
        "write the network picture (network.json, alerts.json, network.png) and its score "
        "(score.json) into DIR.",
        epilog="example:\n  railgrip fleet run scenarios/demo.toml --out out/demo --rate 16",
    )
    p.add_argument("scenario", type=Path, metavar="SCENARIO", help="scenario file (TOML)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write")
    p.add_argument(
        "--rate", type=float, default=8.0, metavar="X", help="replay rate against real time"
    )
    p.add_argument(
        "--timeout", type=float, default=1800.0, metavar="S", help="give up after this [s]"
    )
    p.add_argument(
        "--listen",
        metavar="ENDPOINT",
        default=None,
        help="the pipeline's router endpoint, a loopback tcp/HOST:PORT "
        "(default: a free port on 127.0.0.1)",
    )
    p.add_argument(
        "--offline",
        action="store_true",
        help="run the same chain in this process instead (railgrip.fleet.offline: the "
        "same steps and picture, no router, no recordings)",
    )
    p.set_defaults(_action=cmd_run)
    p = sub.add_parser(
        "score",
        help="score DIR's picture against the scenario truth",
        description="Score the network picture of a finished `railgrip fleet run` in DIR "
        "against the scenario's truth: print the score and write score.json and network.png "
        "again.",
        epilog="example:\n  railgrip fleet score out/demo",
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="folder of a finished fleet run")
    p.set_defaults(_action=cmd_score)
    configure_generated(sub)


def run(args) -> int:
    return args._action(args)


def cmd_simulate(args) -> int:
    info = simulate_to_dir(args.scenario, args.out, args.chunk)
    n = sum(info["frames"].values())
    print(f"{len(info['frames'])} trains, {n} sensor frames, {info['train_km']:.1f} train-km")
    print(f"recordings in {(args.out / 'trains').resolve()}; truth in {args.out / 'truth.json'}")
    return 0


def print_summary(out: Path, result: dict) -> None:
    """The picture as a table, the score in sentences (figures rounded; score.json keeps
    every digit) and where the files are."""
    from railgrip.orchestrate.fleetrun import summary

    print(summary(out, result))


def cmd_run(args) -> int:
    from railgrip.orchestrate.fleetrun import run_fleet

    result = run_fleet(
        args.scenario,
        args.out,
        rate=args.rate,
        timeout_s=args.timeout,
        listen=args.listen,
        offline=args.offline,
        log=lambda s: print(s, file=sys.stderr, flush=True),
    )
    print_summary(args.out, result)
    return 0


def cmd_score(args) -> int:
    from railgrip.orchestrate.fleetrun import score_dir

    print_summary(args.dir, score_dir(args.dir))
    return 0


# --------------------------------------------------------------------------------------
# Generated scenarios: generate, bench, soak
# --------------------------------------------------------------------------------------


def _span(text: str) -> tuple[float, float]:
    """``MIN-MAX`` as two numbers (argparse type)."""
    import argparse

    try:
        a, b = (float(x) for x in text.split("-", 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN-MAX (two numbers), got {text!r}") from None
    return a, b


#: generator options: (flag, GenerateConfig field, type, metavar, help)
GENERATE_OPTIONS = (
    ("--trains", "trains", int, "K", "trains in all"),
    ("--routes", "routes", int, "R", "routes"),
    ("--duration", "duration_s", float, "S", "scenario duration [s]"),
    ("--patches", "patches", int, "N", "low-adhesion patches, close pairs' included"),
    ("--close-pairs", "close_pairs", int, "P", "pairs of patches --pair-gap apart"),
    ("--pair-gap", "pair_gap_m", float, "M", "gap between the patches of a close pair [m]"),
    ("--patch-length", "patch_m", _span, "MIN-MAX", "patch lengths [m]"),
    ("--route-length", "route_m", _span, "MIN-MAX", "route lengths [m]"),
    ("--speeds", "speed_mps", _span, "MIN-MAX", "constant train speeds, lab profile [m/s]"),
)
#: the service profile's options: (flag, ServiceConfig field, type, metavar, help)
SERVICE_OPTIONS = (
    ("--line-speeds", "line_speed_mps", _span, "MIN-MAX", "line speeds [m/s]"),
    ("--radii", "radius_m", _span, "MIN-MAX", "curve radii [m]"),
    ("--cant", "cant_mm", _span, "MIN-MAX", "cant of the curves [mm]"),
    ("--rates", "rate_mps2", _span, "MIN-MAX", "acceleration and braking rates [m/s^2]"),
    ("--dwell", "dwell_s", _span, "MIN-MAX", "station dwell times [s]"),
)


def _shown(v) -> str:
    return f"{v[0]:g}-{v[1]:g}" if isinstance(v, tuple) else f"{v:g}"


def add_generate_options(p) -> None:
    """The options of :class:`railgrip.fleet.generate.GenerateConfig` (generate, bench,
    soak); defaults are the config's."""
    from railgrip.fleet.generate import PROFILES

    lab, svc = PROFILES["lab"], PROFILES["service"]
    g = p.add_argument_group("scenario generator")
    g.add_argument(
        "--profile",
        dest="gen_profile",
        choices=sorted(PROFILES),
        default="lab",
        help="lab: constant-speed trains on straight track (the default); service: curves "
        "with transitions and cant, stations where trains stop, line speeds, patches in "
        "curves and at stations too (railgrip/fleet/generate.py); the defaults below are "
        "the lab profile's, the service profile's where they differ are in brackets",
    )
    for flag, name, kind, metavar, text in GENERATE_OPTIONS:
        a, b = getattr(lab, name), getattr(svc, name)
        shown = _shown(a) + ("" if a == b else f" [service: {_shown(b)}]")
        g.add_argument(
            flag, dest=f"gen_{name}", type=kind, metavar=metavar, help=f"{text} (default: {shown})"
        )
    g.add_argument(
        "--scales",
        dest="gen_scales",
        metavar="LIST",
        help="irregularity scales to draw from, comma separated (default: half,full,double)",
    )
    for flag, name, kind, metavar, text in SERVICE_OPTIONS:
        shown = _shown(getattr(svc.service, name))
        g.add_argument(
            flag,
            dest=f"gen_service_{name}",
            type=kind,
            metavar=metavar,
            help=f"{text}, service profile (default: {shown})",
        )


def generate_config(args, *, no_patches: bool = False):
    """The GenerateConfig of the command line (the profile's defaults where not given)."""
    from dataclasses import replace

    from railgrip.errors import ConfigError
    from railgrip.fleet.generate import PROFILES

    profile = getattr(args, "gen_profile", "lab")
    base = PROFILES[profile]
    over = {}
    for flag, name, *_ in GENERATE_OPTIONS:
        v = getattr(args, f"gen_{name}")
        if v is not None:
            if name == "speed_mps" and base.service is not None:
                raise ConfigError(
                    f"{flag} sets the lab profile's constant train speeds; the service "
                    "profile's trains follow the line speeds: give --line-speeds MIN-MAX"
                )
            over[name] = v
    if args.gen_scales is not None:
        over["scales"] = tuple(s.strip() for s in args.gen_scales.split(",") if s.strip())
    svc = {}
    for flag, name, *_ in SERVICE_OPTIONS:
        v = getattr(args, f"gen_service_{name}", None)
        if v is not None:
            if base.service is None:
                raise ConfigError(f"{flag} applies to the service profile: add --profile service")
            svc[name] = v
    if svc:
        over["service"] = replace(base.service, **svc)
    cfg = replace(base, **over)
    return replace(cfg, patches=0, close_pairs=0) if no_patches else cfg


def generate_flags(cfg) -> str:
    """The generator options that give ``cfg`` (only those that differ from its profile's
    defaults, after ``--profile service`` for that profile)."""
    from railgrip.fleet.generate import PROFILES

    d = PROFILES[cfg.profile]
    flags = [] if cfg.service is None else ["--profile service"]
    for flag, name, *_ in GENERATE_OPTIONS:
        v = getattr(cfg, name)
        if v != getattr(d, name):
            flags.append(f"{flag} {_shown(v)}")
    if cfg.scales != d.scales:
        flags.append(f"--scales {','.join(cfg.scales)}")
    if cfg.service is not None:
        for flag, name, *_ in SERVICE_OPTIONS:
            v = getattr(cfg.service, name)
            if v != getattr(d.service, name):
                flags.append(f"{flag} {_shown(v)}")
        other = [
            k
            for k, v in cfg.service.to_dict().items()
            if v != getattr(d.service, k) and k not in {n for _, n, *_ in SERVICE_OPTIONS}
        ]
        if other:
            flags.append(f"(service options {other} differ: no flag gives them)")
    return " ".join(flags)


def _stem(kind: str, cfg) -> str:
    """The file name stem of a bench or soak: ``bench`` / ``soak`` for the lab profile,
    ``bench_service`` / ``soak_service`` for the service profile (one folder holds both)."""
    return kind if cfg.service is None else f"{kind}_{cfg.profile}"


def configure_generated(sub) -> None:
    """The generate, bench and soak actions."""
    from railgrip.fleet.bench import HELD_OUT_SEEDS

    held = f"{HELD_OUT_SEEDS[0]}-{HELD_OUT_SEEDS[-1]}"
    p = sub.add_parser(
        "generate",
        help="write a random but valid scenario",
        description="Write a random but valid scenario of seed N to FILE: routes of mixed "
        "irregularity scales, low and very low patches of 50-400 m (close pairs among them), "
        "some appearing or clearing during the run, trains at mixed speeds in both directions "
        "with odometry errors; with --profile service, curves, stations, line speeds and "
        "timetabled trains that stop and start. The same seed and options give the same file.",
        epilog="examples:\n  railgrip fleet generate --seed 7 --out gen7.toml\n"
        "  railgrip fleet generate --seed 3 --trains 40 --patches 10 --out dense.toml\n"
        "  railgrip fleet generate --seed 7 --profile service --out service7.toml",
    )
    p.add_argument("--seed", type=int, required=True, metavar="N", help="the scenario's seed")
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="file to write")
    p.add_argument("--no-patches", action="store_true", help="no patches (a soak scenario)")
    add_generate_options(p)
    p.set_defaults(_action=cmd_generate)

    p = sub.add_parser(
        "bench",
        help="run the offline chain over many generated scenarios",
        description="Generate the scenario of every seed, run it through the offline chain "
        "(the picture of the real pipeline, in this process or in --jobs worker processes), "
        "score it and write DIR/bench.json (every seed's score and the distribution of every "
        f"score over the seeds) and DIR/bench.md (with --profile service, "
        f"DIR/bench_service.json and .md). Seeds {held} are held out from tuning: "
        "report on them. Exit status 1 if a seed failed (it is counted and reported).",
        epilog="examples:\n  railgrip fleet bench --seeds 1-20 --jobs 2 --out out/bench\n"
        f"  railgrip fleet bench --seeds {held} --jobs 2 --out bench/fleet",
    )
    p.add_argument("--seeds", default="1-20", metavar="SPEC", help="seeds: N, N-M, comma separated")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write")
    p.add_argument("--jobs", type=int, default=1, metavar="J", help="worker processes")
    add_generate_options(p)
    p.set_defaults(_action=cmd_bench)

    p = sub.add_parser(
        "soak",
        help="false alarms per 1000 train-km on patch-free scenarios",
        description="Generate patch-free scenarios (seeds 1000 N, 1000 N + 1, ...) until "
        "their train-km reach --train-km, run each through the offline chain and write "
        "DIR/soak.json (with --profile service, DIR/soak_service.json): the false alarms per "
        "1000 train-km, their count, the train-km per irregularity scale, speed, track "
        "(curve or straight) and motion, and where each false alarm was. Exit status 1 if a "
        "scenario failed.",
        epilog="example:\n  railgrip fleet soak --train-km 2000 --seed 1 --jobs 2 --out out/soak",
    )
    p.add_argument(
        "--train-km", type=float, default=2000.0, metavar="KM", help="train-km to run at least"
    )
    p.add_argument("--seed", type=int, default=1, metavar="N", help="the soak's seed")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write")
    p.add_argument("--jobs", type=int, default=1, metavar="J", help="worker processes")
    add_generate_options(p)
    p.set_defaults(_action=cmd_soak)


def _timing(jobs: int, elapsed_s: float, load0: tuple[float, float, float]) -> dict:
    """How long a bench or soak took and how busy the machine was (1-minute load average
    at the start and the end: other work on the machine slows every seed)."""
    return {
        "jobs": jobs,
        "elapsed_s": elapsed_s,
        "load_average_1min": [load0[0], os.getloadavg()[0]],
    }


def _log(s: str) -> None:
    print(s, file=sys.stderr, flush=True)


def _out_dir(out: Path) -> Path:
    from railgrip.errors import ConfigError

    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file; give a folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def cmd_generate(args) -> int:
    from railgrip.fleet.bench import write_text
    from railgrip.fleet.generate import generate
    from railgrip.fleet.scenario import loads

    cfg = generate_config(args, no_patches=args.no_patches)
    flags = generate_flags(cfg)
    command = f"railgrip fleet generate --seed {args.seed}" + (f" {flags}" if flags else "")
    text = generate(args.seed, cfg, command=command)
    if args.out.parent != Path(""):
        args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text(args.out, text)
    sc = loads(text, args.out)
    print(
        f"{args.out}: {len(sc.routes)} routes, {len(sc.patches)} patches, {len(sc.trains)} "
        f"trains, {sc.duration_s:g} s, {sc.train_km:.1f} train-km"
    )
    return 0


def cmd_bench(args) -> int:
    import json

    from railgrip.fleet.bench import format_bench, parse_seeds, run_seeds, summarise, write_text

    cfg = generate_config(args)
    seeds = parse_seeds(args.seeds)
    out = _out_dir(args.out)
    flags = generate_flags(cfg)
    command = f"railgrip fleet bench --seeds {args.seeds} --jobs {args.jobs} --out {args.out}"
    command += f" {flags}" if flags else ""
    _log(f"bench: {len(seeds)} seeds, {args.jobs} job(s)")
    t0, load0 = time.monotonic(), os.getloadavg()
    results = run_seeds(seeds, cfg, jobs=args.jobs, progress=_log)
    doc = summarise(results, cfg, command)
    doc.update(_timing(args.jobs, time.monotonic() - t0, load0))
    doc["reproduce_seed"] = (
        f"railgrip fleet generate --seed N{' ' + flags if flags else ''} --out gen.toml && "
        "railgrip fleet run gen.toml --out DIR --offline"
    )
    stem = _stem("bench", cfg)
    write_text(out / f"{stem}.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
    md = format_bench(doc)
    write_text(out / f"{stem}.md", md)
    print(md, end="")
    print(f"written: {out / f'{stem}.json'}, {out / f'{stem}.md'}")
    return 1 if doc["n_failed"] else 0


def cmd_soak(args) -> int:
    import json

    from railgrip.fleet.bench import (
        format_soak,
        run_seeds,
        soak_config,
        soak_seeds,
        summarise_soak,
        write_text,
    )

    given = generate_config(args)
    cfg = soak_config(given)
    out = _out_dir(args.out)
    parts = soak_seeds(args.seed, args.train_km, cfg)
    flags = generate_flags(given)
    command = (
        f"railgrip fleet soak --train-km {args.train_km:g} --seed {args.seed} "
        f"--jobs {args.jobs} --out {args.out}"
    )
    command += f" {flags}" if flags else ""
    km = sum(k for _, k in parts)
    _log(f"soak: {len(parts)} patch-free scenarios, {km:.0f} train-km, {args.jobs} job(s)")
    t0, load0 = time.monotonic(), os.getloadavg()
    results = run_seeds([s for s, _ in parts], cfg, jobs=args.jobs, progress=_log)
    doc = summarise_soak(results, cfg, args.train_km, command)
    doc.update(_timing(args.jobs, time.monotonic() - t0, load0))
    stem = _stem("soak", cfg)
    write_text(out / f"{stem}.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
    text = format_soak(doc)
    print(text, end="")
    print(f"written: {out / f'{stem}.json'}")
    return 1 if doc["n_failed"] else 0
