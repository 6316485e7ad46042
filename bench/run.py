"""Run every benchmark and write ``bench/results.json`` (``make bench``).

Each ``bench/bench_*.py`` exposes ``run() -> dict`` returning ``{name: {figure: value, ...}}``
with each figure beside its peer's from the same run and their ratio. Benchmarks are pinned
to one BLAS thread so that "per core" means one core on this shared 2-core machine.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

BENCHES = [
    "bench.bench_sim",
    "bench.bench_kbf",
    "bench.bench_lsq",
    "bench.bench_shards",
    "bench.bench_pipeline",
    "bench.bench_scale",
    "bench.bench_picture",
    "bench.bench_web",
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/results.json"))
    ap.add_argument("--only", nargs="*", help="module names to run (default: all)")
    args = ap.parse_args(argv)
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    for mod in BENCHES:
        if args.only and mod.split(".")[-1] not in args.only and mod not in args.only:
            continue
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name == mod:
                print(f"{mod}: not present, skipped", file=sys.stderr)
                continue
            raise
        t0 = time.perf_counter()
        print(f"{mod} ...", file=sys.stderr, flush=True)
        results.update(m.run())
        print(f"  {mod} done in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    results["_machine"] = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "blas_threads": os.environ["OPENBLAS_NUM_THREADS"],
        "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    args.out.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
    print(json.dumps(results, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
