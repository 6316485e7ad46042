"""Where one kbf or lsq worker's CPU goes per message, over a real router at real time.

``python -m bench.profile_service kbf 200`` (or ``lsq 100``) runs one trial of
:func:`bench.bench_scale.trial` (the given trains, 10-sample frames, one worker) with the
worker started under this module's wrapper, then prints the worker's CPU per message by
thread and by part of the loop:

- the worker thread under :mod:`cProfile` with the thread's CPU clock
  (``time.thread_time``), grouped by the functions of the loop: zenoh's callback is not on
  this thread; decode (msgpack, the wire checks, the record's ``__post_init__``), the
  sequence check, the step (split into the estimator's kernel and the records it builds),
  encode, the put, the queue's get, bookkeeping;
- zenoh's callback (``Service._on_sample``) timed with the thread's CPU clock around each
  call, on zenoh's thread, beside the thread's total from ``/proc`` (the callback's share
  against zenoh's own work on that thread).

cProfile's own cost inflates every call it sees (about 1 us a call here), so the groups are
read as a distribution; the totals by thread from ``/proc`` come from the same trial. The
worker wrapper is ``python -m bench.profile_service --worker OUT -- ARGS...``: ``railgrip
ARGS`` with the profile written to ``OUT`` at stop.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import pstats  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

#: (group, substrings of ``file:function`` that put a function in it), first match wins;
#: the groups are of the worker thread's inclusive times and overlap where one calls another
#: (encode inside step for lsq, decode inside the decoder), see :func:`groups`
GROUPS = (
    ("decode (codec.decode: msgpack, wire checks, __post_init__)", ("codec.py:decode",)),
    ("  msgpack unpack", ("'unpackb'",)),
    ("  record __post_init__", ("records.py:__post_init__",)),
    ("key check (parse_train_key)", ("keys.py:parse_train_key",)),
    ("sequence check (SeqTracker.check)", ("common.py:check",)),
    ("step (the service's step)", ("kbf.py:step", "lsq.py:step")),
    ("  kbf kernel (kbf_step)", ("kbf.py:kbf_step",)),
    ("  CreepEstimate.of", ("records.py:of",)),
    ("  adhesion.step", ("adhesion.py:step",)),
    ("  track fetch / span", ("lsq.py:<lambda>", "adhesion.py:track_span")),
    ("encode (outputs)", ("common.py:_encode_outputs",)),
    ("put (Bus.put)", ("bus.py:put",)),
    ("queue get (_Intake.get)", ("common.py:get",)),
    ("housekeep", ("common.py:housekeep",)),
    ("queries, ticks", ("common.py:_serve_queries", "common.py:tick")),
)


# --------------------------------------------------------------------------------------
# the worker side
# --------------------------------------------------------------------------------------


def worker(out: Path, argv: list[str]) -> int:
    """``railgrip ARGV`` with the worker thread under cProfile and the zenoh callback timed;
    both written to ``out`` (pstats) and ``out.json`` at stop."""
    import cProfile

    from railgrip.services import common

    from railgrip.cli import main

    work, on_sample = common.Service._work, common.Service._on_sample
    cb = {"calls": 0, "cpu_s": 0.0}
    lock = threading.Lock()

    def _work(self) -> None:
        prof = cProfile.Profile(time.thread_time)
        prof.enable()
        try:
            work(self)
        finally:
            prof.disable()
            prof.dump_stats(str(out))
            with lock:
                Path(f"{out}.json").write_text(json.dumps(cb))

    def _on_sample(self, key, payload) -> None:
        t = time.thread_time()
        try:
            on_sample(self, key, payload)
        finally:
            dt = time.thread_time() - t
            with lock:
                cb["calls"] += 1
                cb["cpu_s"] += dt

    common.Service._work = _work
    common.Service._on_sample = _on_sample
    return main(argv)


# --------------------------------------------------------------------------------------
# the driver
# --------------------------------------------------------------------------------------


def groups(prof: Path) -> dict[str, float]:
    """CPU time [s] of each of :data:`GROUPS` in a worker's profile (inclusive, summed over
    the matching functions; a group whose functions call each other is not double counted
    because each function is matched once, by its first group) and the thread's total."""
    st = pstats.Stats(str(prof))
    out = {g: 0.0 for g, _ in GROUPS}
    for (file, _line, fn), (_cc, _nc, _tt, ct, _callers) in st.stats.items():
        where = f"{Path(file).name}:{fn}"
        for g, subs in GROUPS:
            if any(s in where for s in subs):
                out[g] += ct
                break
    out["total (worker thread)"] = st.total_tt
    return out


def profile(stage: str, trains: int, log=None, keep: Path | None = None) -> dict:
    """One profiled trial; the figures per message published (module docstring); the
    worker's pstats file copied to ``keep`` when given."""
    from bench import bench_scale as S
    from bench.bench_pipeline import Fleet

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    root = Path(tempfile.mkdtemp(prefix="railgrip-bench-profile-"))
    try:
        fleet = Fleet(root, log)
        msgs = S._messages(fleet)
        load = S._load(stage, msgs[stage], trains)
        out = root / f"{stage}.prof"
        t = S.trial(fleet, stage, 1, 1, load, trains, log, 10, profile=out)
        n = len(load)
        g = groups(out)
        cb = json.loads(Path(f"{out}.json").read_text())
        if keep is not None:
            shutil.copy(out, keep)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return {
        "stage": stage,
        "trains": trains,
        "messages": n,
        "realtime": t["realtime"],
        "load_avg_1min": t["load_avg_1min"],
        "steady_us_per_message_by_thread": t.get("workers_us_per_message_by_thread"),
        "worker_thread_us_per_message": {k: round(1e6 * v / n, 1) for k, v in g.items()},
        "callback_us_per_message": round(1e6 * cb["cpu_s"] / max(cb["calls"], 1), 1),
    }


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--worker"]:
        sep = argv.index("--")
        return worker(Path(argv[1]), argv[sep + 1 :])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage", choices=("kbf", "lsq"))
    ap.add_argument("trains", type=int)
    ap.add_argument("--keep", type=Path, help="copy the worker's pstats file here")
    args = ap.parse_args(argv)
    print(json.dumps(profile(args.stage, args.trains, keep=args.keep), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
