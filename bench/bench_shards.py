"""lsq throughput, one worker against two hashed workers (``--shard i/2``), over a real router.

What it measures
----------------
The fleet of the pipeline benchmark (:class:`bench.bench_pipeline.Fleet`: ``TRAINS`` trains
simulated for 30 s at 100 Hz) is filtered offline into its creep estimates
(:mod:`railgrip.stages.creep`, one CreepEstimate per 10-sample frame, in time order). For each
variant a router and the lsq workers start (``railgrip lsq --tracks``: d(x) from the track file,
so no track store), and this process puts every estimate as fast as zenoh takes them (blocking
congestion control); the variant's throughput is the estimates divided by the wall time from
the first put until the workers have taken every one and their queues are empty (their stats,
asked every ``POLL_S``). One worker serves every train; two hashed workers each subscribe to
every train's key and keep the trains the hash gives them (railgrip.services.shard), so each
message reaches both and one drops it in zenoh's callback.

``ROUNDS`` rounds alternate the variants (one, two, one, two, ...); each variant's figure is
its best round (the machine is shared: other work only slows a round down), and
``two_over_one`` is the ratio of the bests (target >= 1.8 on 2 cores). Each round also has
the workers' CPU time per estimate (``cpu_ms_per_estimate``, summed over the workers, and
each worker's) and the machine's load average; ``cpu_capacity_two_over_one`` is what those
CPU times say two otherwise idle cores would give over one: one worker's CPU per estimate
over the busier hashed worker's, medians over the rounds (the router and the publisher left
out), an estimate beside the measured ratio, which other work on the machine holds down.

``python -m bench.bench_shards`` prints the JSON (``--trains N``, ``--rounds R``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import heapq  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from bench.bench_pipeline import Fleet, _cpu_s, stop_all  # noqa: E402

FLEET = "bench"
TRAINS = 100
ROUNDS = 3
#: [s] between two polls of the workers' stats (the end of a round is known to this)
POLL_S = 0.05
#: [s] bound on a round (only a hang reaches it)
ROUND_TIMEOUT_S = 600.0
START_TIMEOUT_S = 300.0


def creep_messages(fleet: Fleet, n: int) -> list[tuple[str, bytes]]:
    """Every creep estimate of the first ``n`` trains, encoded with its key, in time order."""
    from railgrip.io.codec import encode
    from railgrip.io.keys import creep_key
    from railgrip.io.recording import RecordingReader
    from railgrip.stages import creep

    fleet.ensure(n)
    streams = []
    for p in fleet.files[:n]:
        r = RecordingReader(p)
        try:
            topics = [t for t in r.topics() if t.endswith("/sensors")]
            streams.append([(log_ns, m) for _t, log_ns, m in r.messages(topics=topics)])
        finally:
            r.close()
    stage = creep.CreepStage()
    out = []
    for _log_ns, frame in heapq.merge(*streams, key=lambda item: item[0]):
        stage, est = creep.step(stage, frame)
        out.append((creep_key(FLEET, frame.train), encode(est)))
    return out


def _stats(bus, instances: list[str]) -> list:
    from railgrip.io import keys as K
    from railgrip.io.codec import decode
    from railgrip.records import ServiceStats

    got = []
    for inst in instances:
        replies = bus.get(K.stats_key(FLEET, "lsq", inst), 2.0)
        got.append(decode(replies[0][1], ServiceStats) if replies else None)
    return got


def round_(fleet: Fleet, messages: list[tuple[str, bytes]], workers: int, log=print) -> dict:
    """One variant's round: a router, ``workers`` lsq workers, every estimate put once."""
    from railgrip.io import keys as K
    from railgrip.io.bus import Bus, BusOptions
    from railgrip.orchestrate.fleetrun import free_port, railgrip_command

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    instances = ["lsq"] if workers == 1 else [f"lsq-{i}" for i in range(workers)]
    logs = Path(tempfile.mkdtemp(prefix="lsq-shards-", dir=fleet.root))
    procs: list[subprocess.Popen] = []

    def start(tag: str, *args: str) -> subprocess.Popen:
        with open(logs / f"{tag}.err", "w") as err:
            p = subprocess.Popen(
                railgrip_command(*args), stdout=subprocess.DEVNULL, stderr=err, cwd=fleet.root
            )
        procs.append(p)
        return p

    try:
        start("router", "router", "--listen", endpoint)
        for i, inst in enumerate(instances):
            shard = ["--shard", f"{i}/{workers}"] if workers > 1 else []
            start(
                inst,
                "lsq",
                *("--connect", endpoint, "--fleet", FLEET, "--instance", inst),
                *("--tracks", str(fleet.tracks), "--stats-interval", "1", *shard),
            )
        opts = BusOptions(connect=(endpoint,), fleet=FLEET, wait_router_s=START_TIMEOUT_S)
        with Bus.open(opts) as bus:
            deadline = time.monotonic() + START_TIMEOUT_S
            for inst in instances:
                key = K.liveliness_key(FLEET, "lsq", inst)
                while not bus.alive(key, 1.0):
                    if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                        raise RuntimeError(f"lsq {inst} did not start (logs in {logs})")
            pids = [p.pid for p in procs[1:]]
            load0 = os.getloadavg()[0]
            cpu0 = [_cpu_s([pid]) for pid in pids]
            t0 = time.perf_counter()
            for key, payload in messages:
                bus.put(key, payload, block=True)
            t_put = time.perf_counter() - t0
            deadline = time.monotonic() + ROUND_TIMEOUT_S
            while True:
                s = _stats(bus, instances)
                if all(x is not None for x in s):
                    taken = sum(x.received for x in s)
                    depth = sum(x.extra.get("queue_depth", 0) for x in s)
                    if taken >= len(messages) and depth == 0:
                        break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"lsq workers took {taken} of {len(messages)} estimates")
                time.sleep(POLL_S)
            wall = time.perf_counter() - t0
            cpu1 = [_cpu_s([pid]) for pid in pids]
            rejected = {k: v for x in s for k, v in x.rejected.items() if v}
            not_mine = [x.extra.get("not_mine", 0.0) for x in s]
            bus.close()
    finally:
        stop_all(procs)
        shutil.rmtree(logs, ignore_errors=True)
    cpu = [
        (b - a) if a is not None and b is not None else None
        for a, b in zip(cpu0, cpu1, strict=True)
    ]
    out = {
        "workers": workers,
        "estimates": len(messages),
        "wall_s": wall,
        "put_s": t_put,
        "estimates_per_s": len(messages) / wall,
        "received": [x.received for x in s],
        "not_mine": not_mine,
        "rejected": rejected,
        "cpu_ms_per_estimate": (
            1e3 * sum(cpu) / len(messages) if all(c is not None for c in cpu) else None
        ),
        "cpu_ms_per_estimate_each": [None if c is None else 1e3 * c / len(messages) for c in cpu],
        "load_avg_1min": [load0, os.getloadavg()[0]],
    }
    log(
        f"  lsq x{workers}: {out['estimates_per_s']:.0f} estimates/s ({wall:.1f} s, put in "
        f"{t_put:.1f} s), CPU {out['cpu_ms_per_estimate'] or float('nan'):.3f} ms/estimate, "
        f"load {load0:.1f}"
    )
    return out


def run(trains: int = TRAINS, rounds: int = ROUNDS, log=None) -> dict:
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    root = Path(tempfile.mkdtemp(prefix="railgrip-bench-shards-"))
    try:
        fleet = Fleet(root, log)
        t0 = time.perf_counter()
        messages = creep_messages(fleet, trains)
        dt = time.perf_counter() - t0
        log(f"  {len(messages)} creep estimates of {trains} trains in {dt:.0f} s")
        got: dict[int, list[dict]] = {1: [], 2: []}
        for _ in range(rounds):
            for w in (1, 2):
                got[w].append(round_(fleet, messages, w, log))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return summary(trains, rounds, got)


def _median(values: list[float]) -> float:
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def summary(trains: int, rounds: int, got: dict[int, list[dict]]) -> dict:
    """The benchmark's figures from each variant's rounds (``got[1]``, ``got[2]``)."""
    best = {w: max(rs, key=lambda r: r["estimates_per_s"]) for w, rs in got.items()}
    ratio = best[2]["estimates_per_s"] / best[1]["estimates_per_s"]
    # what the CPU times say two idle cores would give: each worker on a core of its own,
    # the busier one setting the pace (router and publisher not counted); medians over the
    # rounds, as a busy machine also changes the CPU time per estimate (caches, clock)
    cpu_ratio = None
    one = [r["cpu_ms_per_estimate"] for r in got[1] if r["cpu_ms_per_estimate"]]
    busier = [max(r["cpu_ms_per_estimate_each"]) for r in got[2]]
    if one and busier and None not in busier:
        cpu_ratio = _median(one) / _median(busier)
    return {
        "lsq_shards": {
            "trains": trains,
            "estimates": best[1]["estimates"],
            "rounds": rounds,
            "one_worker_estimates_per_s": best[1]["estimates_per_s"],
            "two_hashed_workers_estimates_per_s": best[2]["estimates_per_s"],
            "two_over_one": ratio,
            "target_two_over_one_1_8": ratio >= 1.8,
            "cpu_capacity_two_over_one": cpu_ratio,
            "one_worker_cpu_ms_per_estimate_median": _median(one) if one else None,
            "two_hashed_workers_busier_cpu_ms_per_estimate_median": (
                _median(busier) if busier and None not in busier else None
            ),
            "cpus": os.cpu_count(),
            "per_round": {"one": got[1], "two_hashed": got[2]},
        }
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trains", type=int, default=TRAINS)
    ap.add_argument("--rounds", type=int, default=ROUNDS)
    args = ap.parse_args(argv)
    print(json.dumps(run(args.trains, args.rounds), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
