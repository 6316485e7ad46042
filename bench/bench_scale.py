"""Trains in real time against 1, 2 and 3 hashed kbf and lsq workers, and over one or two
routers; beside the offline chain per core (the capacity model of docs/SCALING.md).

What it measures
----------------
The fleet of the pipeline benchmark (:class:`bench.bench_pipeline.Fleet`) gives ``BASE``
trains' sensor frames (10 samples at 100 Hz) over ``DURATION_S``; their creep estimates come
from the creep stage offline (:mod:`railgrip.stages.creep`). A load of N trains is N copies of
them under train ids of their own (``<id>x<copy>``; :class:`railgrip.io.codec.Encoded`
re-stamps the id, ``origin_ns`` 0), copy ``c`` shifted by ``(c * PHASE_S) mod 0.1 s`` so that
frames arrive at every phase as independent trains' would. One trial:

1. a router (``railgrip router``; with ``routers = 2`` a second one meshed with it, the
   workers on the second and this process's publisher on the first, so every message crosses
   the mesh link) and W workers of the stage (``railgrip kbf`` or ``railgrip lsq --tracks``,
   ``--shard i/W`` when W > 1: each takes every train's messages and keeps its hash's share);
2. this process publishes the N trains' messages at real time, each at its offset from the
   start, in 5 ms steps;
3. real time means: the publication kept pace (it ended within ``PUBLISH_SLACK_S`` of the
   data's ``DURATION_S``), every message processed (the workers' ``received`` counters, no
   rejection), the queues empty within ``DRAIN_S`` of the last message, and the largest time
   a message spent between arrival and its step done (ServiceStats ``queue_ms``, polled every
   0.5 s) under ``QUEUE_MS_MAX`` from ``STEADY_FROM_S`` on.

The search per configuration doubles N from its start while trials pass and then bisects
between the last pass and the first failure (a first load that fails is halved until one
passes): ``trains_realtime`` is measured wall-clock capacity, coarse (up to a factor 2 from
the next load tried) and decided by the machine's other work as much as by the code (the
load average of every trial is beside it). At 10 000 messages a second and more this
process's publisher (one Python thread) is the limit, not the stage.

The CPU-time capacity (``trains_per_core_cpu``): from ``STEADY_FROM_S`` to the end of the
publication (lsq's windows full), the workers' CPU time (``/proc/<pid>/stat``) summed over
the workers, per train-second served; its inverse is the trains one core keeps in real time
if nothing else ran on it. The routers' CPU per message (``router_us_per_message``, each
router) is reported beside it. The peer (same run, this process, one core): the same stage's
step on the same messages without a bus (``offline_trains_per_core``: train-seconds per CPU
second of ``creep.step``, ``adhesion.step`` and both), and ``over_offline`` is the first over
the second.

``python -m bench.bench_scale`` prints the JSON (``--quick``: workers 1 and 2 only);
``--ab A B`` runs only :func:`ab`: one worker of each stage on the code of two source trees,
alternated, for a change's CPU per message against its base.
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
BASE = 25  # simulated trains; loads are copies of them
DURATION_S = 12.0  # [s] of data per trial
STEADY_FROM_S = 6.0  # [s] into a trial: every lsq window (5 s) full
PHASE_S = 0.0137  # [s] phase step between copies (mod one 10-sample frame, 0.1 s)
RATE_HZ = 100.0  # [Hz] the fleet's sensor rate
STEP_S = 0.005  # [s] publication step
DRAIN_S = 1.0  # [s]
#: [s] the publication may end this late (this process's loop on a loaded machine): later,
#: the load was not offered at real time and the trial does not count
PUBLISH_SLACK_S = 0.5
QUEUE_MS_MAX = 500.0  # [ms]
POLL_S = 0.5  # [s]
START_TIMEOUT_S = 300.0
#: (stage, workers, routers, samples per frame, first load [trains]) in the order run
CONFIGS = [
    ("kbf", 1, 1, 10, 400),
    ("kbf", 2, 1, 10, 400),
    ("kbf", 3, 1, 10, 400),
    ("lsq", 1, 1, 10, 100),
    ("lsq", 2, 1, 10, 100),
    ("lsq", 3, 1, 10, 100),
    ("lsq", 2, 2, 10, 100),
    ("kbf", 1, 1, 50, 400),
    ("lsq", 1, 1, 50, 100),
]
MAX_TRAINS = 3200
MAX_TRIALS = 4  # per configuration


def _threads(pids: list[int]) -> dict[str, float]:
    """CPU time [s] of the processes' threads, summed by thread name (``/proc/<pid>/task``:
    zenoh's runtime threads are named, Python's share the interpreter's name)."""
    out: dict[str, float] = {}
    tck = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        for task in Path(f"/proc/{pid}/task").glob("*"):
            try:
                name = (task / "comm").read_text().strip()
                fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            name = "main" if task.name == str(pid) else name.rstrip("0123456789-")
            out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tck
    return out


def merge_frames(frames: list, k: int) -> list:
    """One train's consecutive sensor frames ``k`` at a time, as frames of ``k`` times the
    samples (``seq`` renumbered from the first's, ``origin_ns`` the first's)."""
    import numpy as np

    from railgrip.records import SensorFrame

    out = []
    for i in range(0, len(frames), k):
        g = frames[i : i + k]
        f = g[0]
        out.append(
            SensorFrame(
                **{
                    **f.header(),
                    "chainage_m": np.concatenate([x.chainage_m for x in g]),
                    "speed_mps": np.concatenate([x.speed_mps for x in g]),
                },
                seq=f.seq // k,
                y=np.concatenate([x.y for x in g]),
                vehicle=f.vehicle,
                sensors=f.sensors,
            )
        )
    return out


def _messages(fleet: Fleet, frame: int = 10) -> dict[str, list]:
    """Per stage, the base trains' input messages of ``frame`` samples each: (offset [s],
    train, payload), in time order (offset: the frame's last sample from the first)."""
    from railgrip.io.codec import encode
    from railgrip.io.recording import RecordingReader
    from railgrip.stages import creep

    fleet.ensure(BASE)
    streams = []
    for p in fleet.files[:BASE]:
        r = RecordingReader(p)
        try:
            topics = [t for t in r.topics() if t.endswith("/sensors")]
            got = [m for _t, _l, m in r.messages(topics=topics)]
        finally:
            r.close()
        if frame != 10:
            got = merge_frames(got, frame // 10)
        streams.append([(m.t0_ns + round((m.n - 1) * 1e9 / m.rate_hz), m) for m in got])
    merged = list(heapq.merge(*streams, key=lambda item: item[0]))
    t0 = min(m.t0_ns for _l, m in merged)
    out: dict[str, list] = {"kbf": [], "lsq": [], "frames": [], "estimates": []}
    stage = creep.CreepStage()
    for log_ns, fr in merged:
        off = (log_ns - t0) / 1e9
        if off >= DURATION_S:
            continue
        stage, est = creep.step(stage, fr)
        out["kbf"].append((off, fr.train, encode(fr)))
        out["lsq"].append((off, est.train, encode(est)))
        out["frames"].append(fr)
        out["estimates"].append(est)
    return out


def offline_peer(msgs: dict, tracks: Path) -> dict:
    """Train-seconds per CPU second of each stage's step on the base messages (one core)."""
    from railgrip.estimation.chain import load_classifier, warm_up
    from railgrip.physics.track import TrackSet
    from railgrip.stages import adhesion, creep

    clf, ts = load_classifier("with_track"), TrackSet.load(tracks)
    warm_up()
    train_s = sum(f.y.shape[0] for f in msgs["frames"]) / RATE_HZ

    def kbf_once():
        s = creep.CreepStage()
        for f in msgs["frames"]:
            creep.step(s, f)

    def lsq_once():
        s = adhesion.AdhesionStage.of(clf, ts)
        for e in msgs["estimates"]:
            adhesion.step(s, e)

    def best(fn):
        out = []
        for _ in range(2):
            c = time.process_time()
            fn()
            out.append(time.process_time() - c)
        return min(out)

    k, a = best(kbf_once), best(lsq_once)
    return {
        "kbf": train_s / k,
        "lsq": train_s / a,
        "chain": train_s / (k + a),
        "train_s": train_s,
    }


def _load(
    stage: str, msgs: list[tuple[float, str, bytes]], n: int, frame: int = 10
) -> list[tuple[float, str, bytes]]:
    """The messages of ``n`` trains (copies of the base trains, frames of ``frame`` samples),
    in publication order."""
    from railgrip.io.codec import Encoded
    from railgrip.io.keys import creep_key, sensors_key

    base = sorted({t for _o, t, _p in msgs})
    per = [(base[i % len(base)], i // len(base)) for i in range(n)]
    copies: dict[str, list[int]] = {}
    for t, c in per:
        copies.setdefault(t, []).append(c)
    key = sensors_key if stage == "kbf" else creep_key
    out = []
    for off, train, payload in msgs:
        enc = None
        for c in copies.get(train, ()):
            enc = enc or Encoded(payload)
            tid = f"{train}x{c}"
            p = enc.replace(train=tid, origin_ns=0)
            out.append((off + (c * PHASE_S) % (frame / RATE_HZ), key(FLEET, tid), p))
    out.sort(key=lambda m: m[0])
    return out


def _stats(bus, name: str, instances: list[str]) -> list:
    from railgrip.io import keys as K
    from railgrip.io.codec import decode
    from railgrip.records import ServiceStats

    got = []
    for inst in instances:
        replies = bus.get(K.stats_key(FLEET, name, inst), 2.0)
        got.append(decode(replies[0][1], ServiceStats) if replies else None)
    return got


def trial(
    fleet: Fleet,
    stage: str,
    workers: int,
    routers: int,
    load: list,
    n: int,
    log,
    frame: int = 10,
    checkout: Path | None = None,
    profile: Path | None = None,
) -> dict:
    """One trial of ``n`` trains (module docstring); the workers run the code of
    ``checkout`` (a source tree on their PYTHONPATH) when given, and the one worker under
    :mod:`bench.profile_service`'s wrapper, its profile written to ``profile``, when given."""
    from railgrip.io import keys as K
    from railgrip.io.bus import Bus, BusOptions
    from railgrip.orchestrate.fleetrun import free_port, railgrip_command

    eps = [f"tcp/127.0.0.1:{free_port()}" for _ in range(routers)]
    instances = [stage] if workers == 1 else [f"{stage}-{i}" for i in range(workers)]
    logs = Path(tempfile.mkdtemp(prefix=f"scale-{stage}-", dir=fleet.root))
    procs: list[subprocess.Popen] = []

    def start(
        tag: str, *args: str, env: dict | None = None, wrap: list[str] | None = None
    ) -> subprocess.Popen:
        with open(logs / f"{tag}.err", "w") as err:
            p = subprocess.Popen(
                railgrip_command(*args) if wrap is None else [*wrap, *args],
                stdout=subprocess.DEVNULL,
                stderr=err,
                cwd=fleet.root,
                env=env,
            )
        procs.append(p)
        return p

    polls: list[tuple[float, list]] = []
    try:
        start("router-0", "router", "--listen", eps[0])
        for i, ep in enumerate(eps[1:], 1):
            start(f"router-{i}", "router", "--listen", ep, "--connect", eps[0])
        env = None if checkout is None else {**os.environ, "PYTHONPATH": str(checkout)}
        wrap = None
        if profile is not None:
            src = str(checkout or Path(__file__).resolve().parents[1])
            env = {**os.environ, "PYTHONPATH": src}
            wrap = [sys.executable, "-m", "bench.profile_service", "--worker", str(profile), "--"]
        for i, inst in enumerate(instances):
            shard = ["--shard", f"{i}/{workers}"] if workers > 1 else []
            extra = ["--tracks", str(fleet.tracks)] if stage == "lsq" else []
            start(
                inst,
                stage,
                *("--connect", eps[-1], "--fleet", FLEET, "--instance", inst),
                *("--stats-interval", str(POLL_S), *extra, *shard),
                env=env,
                wrap=wrap,
            )
        opts = BusOptions(connect=(eps[0],), fleet=FLEET, wait_router_s=START_TIMEOUT_S)
        with Bus.open(opts) as bus:
            deadline = time.monotonic() + START_TIMEOUT_S
            for inst in instances:
                while not bus.alive(K.liveliness_key(FLEET, stage, inst), 1.0):
                    if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                        raise RuntimeError(f"{stage} {inst} did not start (logs in {logs})")
            time.sleep(1.0)  # the workers' shard views settle (every member acknowledged)
            wpids = [p.pid for p in procs[routers:]]
            rpids = [p.pid for p in procs[:routers]]
            load0 = os.getloadavg()[0]
            me0 = time.process_time()
            t0 = time.monotonic()
            i, next_poll, steady = 0, t0 + POLL_S, None
            while i < len(load):
                now = time.monotonic() - t0
                while i < len(load) and load[i][0] <= now:
                    bus.put(load[i][1], load[i][2], block=True)
                    i += 1
                if steady is None and now >= STEADY_FROM_S:
                    steady = (now, [_cpu_s([p]) for p in wpids], [_cpu_s([p]) for p in rpids], i)
                    th0 = _threads(wpids)
                if time.monotonic() >= next_poll:
                    polls.append((now, _stats(bus, stage, instances)))
                    next_poll += POLL_S
                time.sleep(max(0.0, min(STEP_S, load[i][0] - now if i < len(load) else 0)))
            t_pub = time.monotonic() - t0
            end = (t_pub, [_cpu_s([p]) for p in wpids], [_cpu_s([p]) for p in rpids], i)
            th1 = _threads(wpids)
            me1 = time.process_time()
            drained, s = None, []
            while time.monotonic() - t0 < t_pub + DRAIN_S + 10.0:
                s = _stats(bus, stage, instances)
                if all(x is not None for x in s):
                    got = sum(x.received for x in s)
                    depth = sum(x.extra.get("queue_depth", 0) for x in s)
                    if got >= len(load) and depth == 0:
                        drained = time.monotonic() - t0 - t_pub
                        break
                time.sleep(0.05)
            polls.append((time.monotonic() - t0, s))
            load1 = os.getloadavg()[0]
    finally:
        stop_all(procs)
        shutil.rmtree(logs, ignore_errors=True)
    queue_ms = max(
        (
            x.extra.get("queue_ms", 0.0)
            for t, ss in polls
            if t >= STEADY_FROM_S
            for x in ss
            if x is not None
        ),
        default=None,
    )
    rejected = {k: v for x in s if x is not None for k, v in x.rejected.items() if v}
    reasons = []
    if drained is None:
        reasons.append(f"not drained within {DRAIN_S + 10:.0f} s")
    elif drained > DRAIN_S:
        reasons.append(f"drained in {drained:.1f} s > {DRAIN_S:g} s")
    if t_pub > DURATION_S + PUBLISH_SLACK_S:
        reasons.append(f"the publisher fell behind ({t_pub:.1f} s for {DURATION_S:g} s of data)")
    if rejected:
        reasons.append(f"rejected {rejected}")
    if queue_ms is None or queue_ms > QUEUE_MS_MAX:
        reasons.append(f"queue time {queue_ms} ms > {QUEUE_MS_MAX:g} ms")
    wcpu = rcpu = None
    if steady is not None and None not in steady[1] + end[1] + steady[2] + end[2]:
        span = end[0] - steady[0]
        msgs = end[3] - steady[3]
        wcpu = [b - a for a, b in zip(steady[1], end[1], strict=True)]
        rcpu = [b - a for a, b in zip(steady[2], end[2], strict=True)]
    out = {
        "trains": n,
        "frame_samples": frame,
        "realtime": not reasons,
        "reasons": reasons,
        "messages": len(load),
        "publish_s": t_pub,
        "drained_s": drained,
        "queue_ms_max_steady": queue_ms,
        "load_avg_1min": [load0, load1],
        "publisher_us_per_message": 1e6 * (me1 - me0) / max(len(load), 1),
    }
    if wcpu is not None:
        # train-seconds served over the steady stretch: messages x one frame each
        train_s = msgs * frame / RATE_HZ
        out["workers_cpu_ms_per_train_s"] = 1e3 * sum(wcpu) / train_s
        out["workers_cpu_each_cores"] = [c / span for c in wcpu]
        out["trains_per_core_cpu"] = train_s / sum(wcpu)
        out["router_us_per_message"] = [1e6 * c / msgs for c in rcpu]
        # the workers' CPU per message published, by thread (summed over the workers)
        out["workers_us_per_message_by_thread"] = {
            k: round(1e6 * (v - th0.get(k, 0.0)) / msgs, 1)
            for k, v in sorted(th1.items())
            if v - th0.get(k, 0.0) > 0
        }
    log(
        f"  {stage} x{workers} over {routers} router(s), {n} trains: "
        f"{'REAL TIME' if out['realtime'] else 'not real time (' + '; '.join(reasons) + ')'}"
        f"; {out.get('trains_per_core_cpu', float('nan')):.0f} trains/core from CPU, "
        f"load {load0:.1f}-{load1:.1f}"
    )
    return out


def search(fleet, stage, workers, routers, frame, first, msgs, log) -> dict:
    trials, lo, hi, n = [], 0, None, first
    while len(trials) < MAX_TRIALS and n <= MAX_TRAINS:
        t = trial(fleet, stage, workers, routers, _load(stage, msgs, n, frame), n, log, frame)
        trials.append(t)
        if t["realtime"]:
            lo = n
            if hi is not None:
                break
        else:
            hi = n
            if lo == 0 and n > 25:  # even the first load failed: go down
                n //= 2
                continue
        if hi is None:
            n *= 2
        elif lo and hi - lo > 0.2 * lo:
            n = (lo + hi) // 2
        else:
            break
    ok = [t for t in trials if t["realtime"] and "trains_per_core_cpu" in t]
    ref = max(ok, key=lambda t: t["trains"]) if ok else max(trials, key=lambda t: t["trains"])
    return {
        "stage": stage,
        "workers": workers,
        "routers": routers,
        "frame_samples": frame,
        "trains_realtime": lo,
        "trains_failed": hi,
        "trains_per_core_cpu": ref.get("trains_per_core_cpu"),
        "workers_cpu_ms_per_train_s": ref.get("workers_cpu_ms_per_train_s"),
        "router_us_per_message": ref.get("router_us_per_message"),
        "cpu_at_trains": ref["trains"],
        "load_avg_1min": [t["load_avg_1min"] for t in trials],
        "trials": trials,
    }


#: the A/B comparison of two source trees: (stage, trains) at 10-sample frames, one worker
AB_LOADS = (("lsq", 100), ("kbf", 200))


def ab(
    checkouts: list[Path],
    rounds: int = 3,
    log=None,
    loads: tuple[tuple[str, int], ...] = AB_LOADS,
) -> dict:
    """CPU per train-second of one worker of each stage running the code of each of two
    source trees (``checkouts``: A, B; each importable as ``railgrip`` from its root, with
    ``railgrip/services`` resolving to its ``services``), at the fixed loads of
    ``loads`` (default :data:`AB_LOADS`), alternated A, B, B, A, ... in ``rounds`` rounds; B
    over A of the medians, and every round's figures with its load average."""
    import statistics

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    root = Path(tempfile.mkdtemp(prefix="railgrip-bench-scale-ab-"))
    got: dict[str, dict[str, list[dict]]] = {s: {"A": [], "B": []} for s, _ in loads}
    try:
        fleet = Fleet(root, log)
        msgs = _messages(fleet)
        for r in range(rounds):
            order = ("A", "B") if r % 2 == 0 else ("B", "A")
            for stage, n in loads:
                load = _load(stage, msgs[stage], n)
                for which in order:
                    co = checkouts[0 if which == "A" else 1]
                    log(f"  round {r + 1}, {stage}, {which} ({co})")
                    got[stage][which].append(trial(fleet, stage, 1, 1, load, n, log, 10, co))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    out = {}
    for stage, n in loads:
        med = {
            w: statistics.median(t["workers_cpu_ms_per_train_s"] for t in ts)
            for w, ts in got[stage].items()
        }
        out[stage] = {
            "trains": n,
            "rounds": rounds,
            "cpu_ms_per_train_s_median": med,
            "b_over_a": med["B"] / med["A"],
            "per_round": {
                w: [
                    {
                        k: t.get(k)
                        for k in (
                            "workers_cpu_ms_per_train_s",
                            "workers_us_per_message_by_thread",
                            "realtime",
                            "load_avg_1min",
                        )
                    }
                    for t in ts
                ]
                for w, ts in got[stage].items()
            },
        }
    return {"checkouts": [str(c) for c in checkouts], **out}


def run(quick: bool = False, log=None) -> dict:
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    root = Path(tempfile.mkdtemp(prefix="railgrip-bench-scale-"))
    try:
        fleet = Fleet(root, log)
        frames = sorted({c[3] for c in CONFIGS})
        msgs = {f: _messages(fleet, f) for f in frames}
        peer = {f: offline_peer(msgs[f], fleet.tracks) for f in frames}
        for f, p in peer.items():
            log(
                f"  offline peer, {f}-sample frames: kbf {p['kbf']:.0f}, lsq {p['lsq']:.0f}, "
                f"chain {p['chain']:.0f} train-s per CPU second"
            )
        got = []
        for stage, w, r, frame, first in CONFIGS:
            if quick and w == 3:
                continue
            res = search(fleet, stage, w, r, frame, first, msgs[frame][stage], log)
            pc = res["trains_per_core_cpu"]
            res["offline_trains_per_core"] = peer[frame][stage]
            res["over_offline"] = None if pc is None else pc / peer[frame][stage]
            got.append(res)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    by = {(g["stage"], g["workers"], g["routers"], g["frame_samples"]): g for g in got}

    def ratio(stage, w):
        a, b = by.get((stage, w, 1, 10)), by.get((stage, 1, 1, 10))
        if not a or not b or not b["trains_realtime"]:
            return None
        return a["trains_realtime"] / b["trains_realtime"]

    return {
        "scale": {
            "offline_train_s_per_cpu_s": {f"frame_{f}": p for f, p in peer.items()},
            "configs": got,
            "realtime_over_one_worker": {
                f"{s}_{w}": ratio(s, w) for s in ("kbf", "lsq") for w in (2, 3)
            },
            "cpus": os.cpu_count(),
            "duration_s": DURATION_S,
            "load_avg_1min_at_end": os.getloadavg()[0],
        }
    }


def _ab_loads(text: str) -> tuple[tuple[str, int], ...]:
    out = []
    for part in text.split(","):
        stage, _, n = part.partition(":")
        if stage not in ("kbf", "lsq") or not n.isdigit() or int(n) < 1:
            raise argparse.ArgumentTypeError(f"expected STAGE:TRAINS (kbf or lsq), got {part!r}")
        out.append((stage, int(n)))
    return tuple(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="workers 1 and 2 only")
    ap.add_argument(
        "--ab",
        nargs=2,
        type=Path,
        metavar=("A", "B"),
        help="only the A/B comparison of two source trees (see ab())",
    )
    ap.add_argument("--rounds", type=int, default=3, help="rounds of the A/B comparison")
    ap.add_argument(
        "--ab-loads",
        type=_ab_loads,
        default=AB_LOADS,
        metavar="STAGE:TRAINS,...",
        help="the stages and loads of the A/B comparison (default "
        + ",".join(f"{s}:{n}" for s, n in AB_LOADS)
        + ")",
    )
    args = ap.parse_args(argv)
    if args.ab:
        print(json.dumps(ab(args.ab, args.rounds, loads=args.ab_loads), indent=1))
    else:
        print(json.dumps(run(args.quick), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
