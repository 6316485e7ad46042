"""End-to-end pipeline throughput and latency over zenoh, beside the same chain offline.

What is measured
----------------
A synthetic fleet (:func:`scenario_toml`: routes of ``TRAINS_PER_ROUTE`` trains each, 150 m
apart at the route's speed, every train running the whole ``DURATION_S`` with departures
spread over the first second so that frames arrive at every phase, as independent trains'
would) is simulated once (in blocks, as the search needs more trains; each block in one
simulation chunk so that the phases hold throughout) into a temporary directory.
A trial with N trains:

1. ``railgrip up`` starts the graph of ``railgrip fleet run`` (router on a free loopback
   port, trackstore on the fleet's tracks, kbf, lsq asking the track store, aggregator), one
   process each but lsq: ``LSQ_WORKERS`` (2) workers, each given half of the trains
   (``--trains`` shards, :func:`lsq_shards`);
2. a subscriber in this process takes every ``.../creep`` and ``.../adhesion`` sample and
   notes its arrival wall clock (``time.time_ns``; decoded only after the run);
3. ``railgrip replay`` publishes the N trains' recordings at real time (``--rate 1``); it
   stamps ``origin_ns`` (wall clock) on each sensor frame as it hands it to zenoh, and kbf
   and lsq carry it through;
4. after the replay, wait for the pipeline to drain; read every service's ServiceStats and
   CPU time (``/proc/<pid>/stat``) and stop the pipeline.

Latency of a creep (adhesion) estimate = its arrival here - ``origin_ns``: the added latency
from a sensor frame's publication to its estimate (``latency_creep_ms_*``,
``latency_adhesion_ms_*``, over the frames published after the first ``WARMUP_S``). The lsq
stage's own share is adhesion minus creep latency of the same frame
(``latency_lsq_stage_ms_*``); the kbf stage's is the creep latency itself. Each train's
first ``FIRST_SKIPPED`` adhesion estimates (its first second) are left out of the adhesion
and lsq-stage figures, a start-up transient: every train's 5 s window fills within the same
second, and the first friction fit in a fresh lsq process makes the first call of the
numba-compiled Polach loop (:mod:`railgrip.physics.contact`), which costs ~160 ms (cache
load, measured) and holds up every estimate queued behind it (a ~200 ms burst at 6 s);
``latency_adhesion_ms_p99_with_first`` and ``..._max_with_first`` keep them. The
``latency_*`` figures of the result are those of the trial at ``TARGET_TRAINS`` (200, the
issue's load) when it was kept in real time, else of the largest trial that was
(``latency_at_trains`` says which); ``latency_at_max`` has those of the most loaded trial
kept in real time, where queues are at their longest by construction.

N is kept in real time with no loss when, in that trial:

- every sensor frame gave exactly one creep estimate (by ``sensor_seq``, per train), and
  from a train's first adhesion estimate on, the creep estimate that completes
  ``REPORT_SAMPLES`` samples since the last one gave one adhesion estimate (lsq answers
  every ``chain.REPORT_EVERY_S``, 0.5 s: every 5th 10-sample frame);
- no service rejected anything (``dropped_queue_full`` included) or saw a sequence gap;
- the pipeline kept up: the median adhesion latency over the last ``TAIL_S`` of the replay
  is under ``TAIL_MEDIAN_MS`` (a backlog growing at even 0.5 % of real time would be
  ~150 ms there after 30 s) and it drained within ``DRAIN_S`` of the last frame.

The search doubles N from ``N_START`` while trials pass, then bisects between the last pass
and the first failure (down to ~10 %), within ``BUDGET_S``. A trial whose kbf or lsq lag
(ServiceStats ``lag_ms``) passes ``ABORT_LAG_MS`` is stopped early: it cannot pass.

Peer (same run): the same chain in one process without a bus
(:mod:`railgrip.fleet.offline`-style: :func:`kbf_step`, :meth:`AdhesionEstimator.push`
with d(x) from the track file, and the :class:`NetworkPicture` per frame) on the decoded
sensor frames of ``OFFLINE_TRAINS`` trains in time order: ``offline_train_s_per_s`` =
train-seconds per wall second on one core, which is also the number of trains one core
keeps in real time that way (``trains_realtime_offline_equivalent``).
``pipeline_over_offline`` = ``trains_realtime`` / that: what the bus and the process split
cost (the pipeline has this machine's 2 cores, the peer one;
``pipeline_over_offline_2_cores`` divides by twice the peer, a perfect 2-way split of it).
``offline_train_s_per_cpu_s`` is the peer per CPU second (what it would do on an idle core).

Costs: each trial reports every process's CPU time per sensor frame over the whole replay
(``cpu_ms_per_frame``: router, trackstore, kbf, lsq, aggregator, replay and this
subscriber) and, for the pipeline's processes, in the steady state
(``cpu_ms_per_frame_steady``, per message processed, from ``STEADY_FROM_S`` into the replay
when every train's lsq window is full: :func:`_steady_costs`); ``services`` has each one's
ServiceStats series (``lag_ms``, queue depth and time, CPU cores used). ``bottleneck`` is
the process with the largest steady cost in the first trial that failed.
``trains_capacity_from_cpu`` is what those costs say an otherwise idle machine could carry
(``lsq_one_worker``: one lsq worker thread on one core; ``all_processes_2_cores``: router,
services and replay on 2 cores): an estimate beside the measured ``trains_realtime``, which
depends on what else the machine runs (its load average is in each trial's
``load_avg_1min``).

Secured beside unsecured (``pipeline_secure``, same run): at a fixed load of
``SECURE_TRAINS`` trains, ``SECURE_ROUNDS`` rounds of one trial as above and one with the
pipeline secured (``railgrip secure init``; ``railgrip up --secure``: TLS with client
certificates, user/password and the router's access control; replay publishing each train
through a session of its own as that train; this process's subscriber as the recorder and its
status queries as ``status``). Each variant's figures are the median over its rounds
(latencies, CPU per sensor frame of each process and their total), with the secured over the
unsecured, and each round's figures (``per_round``); no search for the secured variant's
trains in real time (each search is minutes).

``python -m bench.bench_pipeline`` prints the JSON; ``--trains N`` runs a single trial;
``--secure-only`` only the secured-beside-unsecured comparison (``--secure-trains N`` at N
trains: a machine that other work keeps busy cannot carry ``SECURE_TRAINS`` in real time).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from railgrip.estimation.chain import REPORT_EVERY_S  # noqa: E402

FLEET = "bench"
TARGET_TRAINS = 200  # the target load: the latencies are reported at it
DURATION_S = 30.0  # [s] scenario length: every train runs (almost) all of it
RATE_HZ = 100.0  # [Hz] sensor rate; frames of 10 samples
TRAINS_PER_ROUTE = 20
SPACING_M = 150.0  # [m] between trains on a route (MIN_HEADWAY_M is 100)
MAX_TRAINS = 400
#: lsq worker processes (``railgrip up`` workers with train shards), one per core: the lsq
#: step is the most expensive per frame, so one process would saturate a core first and
#: queue behind every burst
LSQ_WORKERS = 2
N_START = 100
WARMUP_S = 2.0  # [s] frames published before this (from the first one) are not in latency
TAIL_S = 5.0  # [s] the end of the replay where the backlog is judged
TAIL_MEDIAN_MS = 100.0  # [ms]
DRAIN_S = 5.0  # [s]
ABORT_LAG_MS = 3000.0  # [ms]
BUDGET_S = 420.0  # [s] of trials in the search
OFFLINE_TRAINS = 10
#: samples between two adhesion estimates of a train (chain.REPORT_EVERY_S)
REPORT_SAMPLES = round(REPORT_EVERY_S * RATE_HZ)
#: each train's first adhesion estimates (its first second of them) left out of the adhesion
#: latencies (start-up: the trains' windows fill together, and lsq's first friction fit
#: loads a numba kernel)
FIRST_SKIPPED = round(1.0 / REPORT_EVERY_S)
STEADY_FROM_S = 8.0  # [s] into the replay: every train's 5 s lsq window has filled
#: [s] into the replay: every train's synchronisation acquired (~7-13 s of running, measured)
SYNCED_FROM_S = 15.0
#: the secured-beside-unsecured comparison: its load [trains] and rounds (one trial of each)
SECURE_TRAINS = 100
SECURE_ROUNDS = 2


def _route_speed(r: int) -> float:
    return float(20 + (r * 7) % 15)  # 20..34 m/s


def _route_length(r: int) -> float:
    return 100.0 + (TRAINS_PER_ROUTE - 1) * SPACING_M + _route_speed(r) * DURATION_S + 100.0


def scenario_toml(lo: int, hi: int, n_routes: int, seed: int = 3) -> str:
    """Scenario text with trains ``t<lo>``..``t<hi - 1>`` on routes ``r00``..: train i runs on
    route ``i // TRAINS_PER_ROUTE`` (+1 on even routes, -1 on odd), ``SPACING_M`` behind the
    one before at the route's speed, departing at ``(0.37 i) mod 1`` s. Every route of
    ``n_routes`` is listed (so every block writes the same ``tracks.npz``), each with one
    very low patch half-way."""
    out = [
        f'name = "bench-{lo}-{hi}"',
        f'fleet = "{FLEET}"',
        f"duration_s = {DURATION_S:g}",
        f"seed = {seed}",
        f"rate_hz = {RATE_HZ:g}",
    ]
    for r in range(n_routes):
        length = _route_length(r)
        out += ["[[route]]", f'id = "r{r:02d}"', f"length_m = {length:.0f}", f"seed = {100 + r}"]
        out += [
            "[[patch]]",
            f'route = "r{r:02d}"',
            f"from_m = {length / 2 - 100:.0f}",
            f"to_m = {length / 2 + 100:.0f}",
            'level = "vlow"',
        ]
    for i in range(lo, hi):
        r, j = divmod(i, TRAINS_PER_ROUTE)
        d = 1 if r % 2 == 0 else -1
        start = 50 + j * SPACING_M if d == 1 else round(_route_length(r)) - 50 - j * SPACING_M
        out += [
            "[[train]]",
            f'id = "t{i:03d}"',
            f'route = "r{r:02d}"',
            f"direction = {d}",
            f"depart_s = {(0.37 * i) % 1.0:.2f}",
            f"speed_mps = {_route_speed(r):g}",
            f"start_m = {start:.0f}",
        ]
    return "\n".join(out) + "\n"


class Fleet:
    """The simulated recordings, made in blocks as the search asks for more trains."""

    BLOCKS = (0, 25, 50, 100, 200, 400)

    def __init__(self, root: Path, log=print):
        self.root, self.log = root, log
        self.n_routes = math.ceil(MAX_TRAINS / TRAINS_PER_ROUTE)
        self.have = 0
        self.frames: dict[str, int] = {}
        self.files: list[Path] = []
        self.tracks: Path | None = None
        self.sim_s = 0.0

    def ensure(self, n: int) -> None:
        from railgrip.orchestrate.fleetdir import simulate_to_dir

        while self.have < n:
            hi = next(b for b in self.BLOCKS if b > self.have)
            d = self.root / f"block-{self.have:03d}-{hi:03d}"
            d.mkdir(parents=True)
            (d / "scenario.toml").write_text(scenario_toml(self.have, hi, self.n_routes))
            t0 = time.perf_counter()
            # one chunk: frames are cut per chunk, so chunks would re-align every train's
            # frames to the chunk start (all trains publishing at the same instants)
            info = simulate_to_dir(d / "scenario.toml", d / "sim", chunk_s=DURATION_S + 1.0)
            self.sim_s += time.perf_counter() - t0
            self.log(
                f"  simulated trains {self.have}..{hi - 1} in {time.perf_counter() - t0:.1f} s"
            )
            self.frames.update(info["frames"])
            self.files += [d / "sim" / "trains" / f"t{i:03d}.mcap" for i in range(self.have, hi)]
            self.tracks = self.tracks or d / "sim" / "tracks.npz"
            self.have = hi


# --------------------------------------------------------------------------------------
# processes
# --------------------------------------------------------------------------------------


def stop_all(procs: list) -> None:
    """SIGINT every live process of ``procs`` (last started first), then wait for each,
    killing one that has not ended within 60 s."""
    for p in procs[::-1]:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs[::-1]:
        try:
            p.wait(60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _cpu_s(pids: list[int]) -> float | None:
    """User + system CPU time of live processes [s], summed (None if one is gone)."""
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return None
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def _children(pid: int) -> dict[str, list[int]]:
    """Service name -> pids of the direct children of ``railgrip up`` (``router`` included;
    several for a service with workers)."""
    out: dict[str, list[int]] = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids = (task / "children").read_text().split()
        except OSError:
            continue
        for k in kids:
            try:
                argv = Path(f"/proc/{k}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if len(argv) > 3 and argv[1:3] == [b"-m", b"railgrip.cli"]:
                out.setdefault(argv[3].decode(), []).append(int(k))
    return out


SERVICES = ("trackstore", "kbf", "lsq", "aggregator")


def lsq_shards(n: int) -> list[list[str]]:
    """The trials' ``n`` trains in ``LSQ_WORKERS`` contiguous shards, one per lsq worker."""
    ids = [f"t{i:03d}" for i in range(n)]
    k = -(-n // LSQ_WORKERS)
    return [ids[i : i + k] for i in range(0, n, k)]


@dataclass
class Trial:
    n: int
    realtime: bool = False
    reasons: list[str] = field(default_factory=list)
    figures: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "trains": self.n,
            "realtime": self.realtime,
            "reasons": self.reasons,
            **self.figures,
        }


def _pct(a, q) -> float | None:
    return float(np.percentile(a, q)) if len(a) else None


def _status(bus) -> dict[str, dict]:
    """Service name -> its counters (the workers of a service summed; lag and queue time the
    largest of them)."""
    from railgrip.services.status import collect_status

    out: dict[str, dict] = {}
    for r in collect_status(bus, FLEET, 1.0):
        row = r.as_dict()
        if r.name not in out:
            out[r.name] = {**row, "instances": 1}
            continue
        m = out[r.name]
        m["instances"] += 1
        if "received" not in row or "received" not in m:  # a worker without stats yet
            m.pop("received", None)
            continue
        for k in ("received", "published", "gaps"):
            m[k] += row[k]
        m["rejected"] = {
            k: m["rejected"].get(k, 0) + row["rejected"].get(k, 0)
            for k in {*m["rejected"], *row["rejected"]}
        }
        lags = [v for v in (m.get("lag_ms"), row.get("lag_ms")) if v is not None]
        m["lag_ms"] = max(lags) if lags else None
        ex, ey = m["extra"], row["extra"]
        ex["queue_depth"] = (ex.get("queue_depth") or 0) + (ey.get("queue_depth") or 0)
        ex["queue_ms"] = max(ex.get("queue_ms") or 0, ey.get("queue_ms") or 0)
    return out


def secure_dir(fleet: Fleet, n: int) -> Path:
    """A secure directory (``railgrip secure init``) for the first ``n`` trains and the
    trials' services (the lsq workers by instance)."""
    from railgrip.io.secure import DEFAULT_SERVICES, init

    lsq = [f"lsq-{i}" for i in range(len(lsq_shards(n)))] if len(lsq_shards(n)) > 1 else []
    path = fleet.root / f"secure-{n}"
    if not path.exists():
        init(path, FLEET, [f"t{i:03d}" for i in range(n)], [*DEFAULT_SERVICES, *lsq])
    return path


def trial(fleet: Fleet, n: int, log=print, secure: Path | None = None) -> Trial:
    """One run of ``n`` trains through the pipeline at real time (see the module docstring);
    with ``secure`` (a secure directory), the pipeline secured by it."""
    import contextlib

    from railgrip.io.bus import Bus, BusOptions
    from railgrip.io.keys import adhesion_key, creep_key
    from railgrip.orchestrate.fleetrun import (
        free_port,
        railgrip_command,
        stop_pipeline,
        write_pipeline,
    )

    fleet.ensure(n)
    # the simulation has just written the recordings (~1.2 MB a train): flush them now, or the
    # writeback runs during the trial (iowait seen at 50 %, load average 8, services stalled)
    os.sync()
    work = Path(tempfile.mkdtemp(prefix=f"trial-{n}-", dir=fleet.root))
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{free_port()}"
    write_pipeline(work, FLEET, endpoint, fleet.tracks, lsq_shards=lsq_shards(n))
    secured = ["--secure", str(secure)] if secure else []
    res = Trial(n)
    got: list[tuple[int, int, bytes]] = []  # (arrival ns, 0 creep / 1 adhesion, payload)
    polls: list[dict] = []
    up = rep = None
    with open(work / "pipeline.log", "w") as plog:
        up = subprocess.Popen(
            railgrip_command("up", str(work / "pipeline.toml"), "--no-standby", *secured),
            stdout=plog,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            time.sleep(0.5)
            opts = BusOptions(connect=(endpoint,), fleet=FLEET, wait_router_s=180.0)
            with contextlib.ExitStack() as buses:
                if secure:  # status queries as `status`, the subscriber as the recorder
                    sec = {"secure": str(secure)}
                    bus = buses.enter_context(Bus.open(replace(opts, **sec, identity="status")))
                    sub_bus = buses.enter_context(
                        Bus.open(replace(opts, **sec, identity="recorder"))
                    )
                else:
                    bus = sub_bus = buses.enter_context(Bus.open(opts))
                t_end = time.monotonic() + 180.0  # [s] a start on a loaded machine
                while True:
                    if up.poll() is not None:
                        raise RuntimeError(f"railgrip up ended ({up.returncode}); see {work}")
                    rows = _status(bus)
                    if all(s in rows and "received" in rows[s] for s in SERVICES) and (
                        rows["lsq"]["instances"] == len(lsq_shards(n))
                    ):
                        break
                    if time.monotonic() > t_end:
                        raise RuntimeError(f"the pipeline did not come up; see {work}")
                    time.sleep(0.3)
                pids = _children(up.pid)
                subs = [
                    sub_bus.subscribe(
                        creep_key(FLEET, "*"), lambda _k, p: got.append((time.time_ns(), 0, p))
                    ),
                    sub_bus.subscribe(
                        adhesion_key(FLEET, "*"), lambda _k, p: got.append((time.time_ns(), 1, p))
                    ),
                ]
                # no collector pauses in this process while samples arrive: the arrival
                # times are the measurement (the list of tuples would make gen-2 passes long)
                gc.disable()
                cpu0 = {s: _cpu_s(p) for s, p in pids.items()}
                me0 = time.process_time()
                ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                files = [str(p) for p in fleet.files[:n]]
                t_rep = time.monotonic()
                load0 = os.getloadavg()[0]
                prev_cpu, prev_t = dict(cpu0), t_rep
                rep = subprocess.Popen(
                    railgrip_command(
                        "replay",
                        *files,
                        *("--rate", "1", "--connect", endpoint, "--fleet", FLEET, *secured),
                    ),
                    stdout=subprocess.PIPE,
                    stderr=subprocess.DEVNULL,
                    text=True,
                )
                aborted = None
                while rep.poll() is None:
                    time.sleep(2.0)
                    rows = _status(bus)
                    now = time.monotonic()
                    cpu = {s: _cpu_s(p) for s, p in pids.items()}
                    cores = {
                        s: (cpu[s] - prev_cpu[s]) / (now - prev_t)
                        for s in cpu
                        if cpu[s] is not None and prev_cpu.get(s) is not None
                    }
                    prev_cpu, prev_t = cpu, now
                    polls.append({"t_s": now - t_rep, "rows": rows, "cores": cores, "cpu": cpu})
                    for s in ("kbf", "lsq"):
                        lag = rows.get(s, {}).get("lag_ms")
                        if lag is not None and lag > ABORT_LAG_MS and aborted is None:
                            aborted = f"{s} lag {lag:.0f} ms > {ABORT_LAG_MS:.0f} ms: stopped early"
                            rep.send_signal(signal.SIGINT)
                out, _ = rep.communicate()
                t_rep_end = time.monotonic()
                ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                if aborted:
                    res.reasons.append(aborted)
                elif rep.returncode != 0:
                    raise RuntimeError(f"replay failed ({rep.returncode}): {out}")
                # drain: kbf, lsq and aggregator counters still and queues empty twice
                last, still, rows = None, 0, {}
                t_drain = time.monotonic() + (5.0 if aborted else DRAIN_S + 20.0)
                while time.monotonic() < t_drain:
                    rows = _status(bus)
                    snap = {
                        s: (
                            rows.get(s, {}).get("received"),
                            rows.get(s, {}).get("published"),
                            rows.get(s, {}).get("extra", {}).get("queue_depth"),
                        )
                        for s in ("kbf", "lsq", "aggregator")
                    }
                    quiet = all(v[2] in (0, 0.0, None) for v in snap.values())
                    still = still + 1 if (snap == last and quiet) else 0
                    if still >= 2:
                        break
                    last = snap
                    time.sleep(0.5)
                drained_s = time.monotonic() - t_rep_end
                cpu1 = {s: _cpu_s(p) for s, p in pids.items()}
                me1 = time.process_time()
                for h in subs:
                    h.undeclare()
        finally:
            gc.enable()
            if rep is not None and rep.poll() is None:  # an error on the way: stop replay
                rep.kill()
                rep.wait()
            stop_pipeline(up)
    res.figures = _judge(fleet, n, got, rows, polls, res.reasons, aborted is not None)
    fig = res.figures
    fig["replay_summary"] = out.strip().splitlines()[-1] if out.strip() else None
    fig["drain_s"] = drained_s
    if not aborted and drained_s > DRAIN_S + 1.5:  # 1.5 s: the two quiet polls
        res.reasons.append(f"took {drained_s:.1f} s to drain after the replay")
    frames = max(fig.get("frames_published") or 0, 1)
    cpu = {
        s: cpu1[s] - cpu0[s] for s in pids if cpu0.get(s) is not None and cpu1.get(s) is not None
    }
    cpu["replay"] = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
    cpu["bench_subscriber"] = me1 - me0
    wall = t_rep_end - t_rep
    fig["cpu_ms_per_frame"] = {s: 1e3 * v / frames for s, v in sorted(cpu.items())}
    fig["cpu_cores"] = {s: v / wall for s, v in sorted(cpu.items())}
    fig["replay_wall_s"] = wall
    fig["load_avg_1min"] = [load0, os.getloadavg()[0]]
    fig["cpu_ms_per_frame_steady"] = _steady_costs(polls, pids, n)
    for s, d in fig["services"].items():
        d["cores_series"] = [
            None if p["cores"].get(s) is None else round(p["cores"][s], 2) for p in polls
        ]
    res.realtime = not res.reasons
    if res.realtime:  # a failed trial's pipeline.log stays until run() removes the fleet
        shutil.rmtree(work, ignore_errors=True)
    log(
        f"  {n} trains{' (secured)' if secure else ''}: "
        f"{'REAL TIME' if res.realtime else 'not real time'}"
        f"{'' if res.realtime else ' (' + '; '.join(res.reasons) + ')'}; creep p50/p99 "
        f"{_fmt(fig.get('latency_creep_ms_p50'))}/{_fmt(fig.get('latency_creep_ms_p99'))} ms, "
        f"adhesion p50/p99 {_fmt(fig.get('latency_adhesion_ms_p50'))}/"
        f"{_fmt(fig.get('latency_adhesion_ms_p99'))} ms; cores "
        + ", ".join(f"{k} {v:.2f}" for k, v in fig["cpu_cores"].items())
    )
    return res


def _steady_costs(polls: list[dict], pids: dict[str, int], n: int) -> dict[str, float]:
    """CPU [ms] per message processed, between the polls from ``STEADY_FROM_S`` to the end
    of the replay: a service's processed messages are its ``received - queue_depth`` (so a
    saturated one is charged for what it got through, not what arrived); the router and the
    track store are charged per sensor frame published (``n`` trains at 10 frames/s)."""
    steady = [p for p in polls if STEADY_FROM_S <= p["t_s"] <= DURATION_S]
    out = {}
    for s in pids:
        cpu = done = 0.0
        for a, b in zip(steady, steady[1:], strict=False):
            if a["cpu"].get(s) is None or b["cpu"].get(s) is None:
                continue
            ra, rb = a["rows"].get(s, {}), b["rows"].get(s, {})
            if "received" in ra and "received" in rb and s in ("kbf", "lsq", "aggregator"):
                qa = ra["extra"].get("queue_depth") or 0
                qb = rb["extra"].get("queue_depth") or 0
                done += (rb["received"] - qb) - (ra["received"] - qa)
            else:
                done += (b["t_s"] - a["t_s"]) * n * RATE_HZ / 10
            cpu += b["cpu"][s] - a["cpu"][s]
        if done > 0:
            out[s] = 1e3 * cpu / done
    return out


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.1f}"


def _judge(fleet: Fleet, n: int, got, rows, polls, reasons: list[str], aborted: bool) -> dict:
    """Decode what arrived; completeness, latencies and the service counters."""
    from railgrip.io.codec import decode

    trains = [f"t{i:03d}" for i in range(n)]
    creep_seen: dict[str, dict[int, int]] = {t: {} for t in trains}  # sensor_seq -> origin
    creep_n: dict[int, int] = {}  # origin -> samples in the frame
    creep_dup = 0
    lat_c: dict[tuple[str, int], float] = {}  # (train, origin_ns) -> ms
    adh: dict[str, list[tuple[int, int, float]]] = {t: [] for t in trains}  # (seq, origin, ms)
    for t_ns, kind, payload in got:
        m = decode(payload)
        ms = (t_ns - m.origin_ns) / 1e6
        if kind == 0:
            if m.sensor_seq in creep_seen[m.train]:
                creep_dup += 1
            creep_seen[m.train][m.sensor_seq] = m.origin_ns
            creep_n[m.origin_ns] = m.n
            lat_c[(m.train, m.origin_ns)] = ms
        else:
            adh[m.train].append((m.seq, m.origin_ns, ms))
    expected = sum(fleet.frames[t] for t in trains)
    got_creep = sum(len(v) for v in creep_seen.values())
    missing_creep = 0 if aborted else expected - got_creep
    missing_adh = 0
    stage = []
    stage_at: list[int] = []  # origin of each stage latency
    steady: list[tuple[int, float]] = []  # (origin, ms) past each train's first estimates
    for t in trains:
        a = sorted(adh[t])
        steady += [(o, ms) for _s, o, ms in a[FIRST_SKIPPED:]]
        if not a:
            missing_adh += 0 if aborted else 1
            continue
        # from the first one, an adhesion estimate with the creep estimate that completes
        # REPORT_SAMPLES samples since the last (what AdhesionEstimator does)
        origins_t = sorted(o for o in creep_seen[t].values() if o >= a[0][1])
        want, since = set(), REPORT_SAMPLES
        for o in origins_t:
            since += creep_n[o]
            if since >= REPORT_SAMPLES:
                want.add(o)
                since = 0
        have = {o for _s, o, _ms in a}
        missing_adh += 0 if aborted else len(want - have)
        stage += [ms - lat_c[(t, o)] for _s, o, ms in a[FIRST_SKIPPED:] if (t, o) in lat_c]
        stage_at += [o for _s, o, _ms in a[FIRST_SKIPPED:] if (t, o) in lat_c]
    if missing_creep:
        reasons.append(f"{missing_creep} of {expected} sensor frames gave no creep estimate")
    if creep_dup:
        reasons.append(f"{creep_dup} duplicate creep estimates")
    if missing_adh:
        reasons.append(f"{missing_adh} creep estimates gave no adhesion estimate")
    for s in ("kbf", "lsq", "aggregator"):
        r = rows.get(s, {})
        if r.get("rejected"):
            reasons.append(f"{s} rejected {r['rejected']}")
        if r.get("gaps"):
            reasons.append(f"{s} saw {r['gaps']} sequence gaps")
    # latencies after the warm-up; backlog at the end of the replay
    origins = [o for v in creep_seen.values() for o in v.values()]
    t_first = min(origins) if origins else 0
    t_last = max(origins) if origins else 0
    warm = t_first + round(WARMUP_S * 1e9)
    tail = t_last - round(TAIL_S * 1e9)
    c_ms = [ms for (_t, o), ms in lat_c.items() if o >= warm]
    a_all = [(o, ms) for v in adh.values() for _s, o, ms in v]
    a_first = [ms for o, ms in a_all if o >= warm]
    a_ms = [ms for o, ms in steady if o >= warm]
    a_tail = [ms for o, ms in a_all if o >= tail]
    synced = t_first + round(SYNCED_FROM_S * 1e9)
    c_synced = [ms for (_t, o), ms in lat_c.items() if o >= synced]
    s_synced = [ms for o, ms in zip(stage_at, stage, strict=True) if o >= synced]
    tail_median = _pct(a_tail, 50)
    if not aborted and (tail_median is None or tail_median > TAIL_MEDIAN_MS):
        reasons.append(
            f"adhesion latency median over the last {TAIL_S:g} s "
            f"{_fmt(tail_median)} ms > {TAIL_MEDIAN_MS:g} ms (backlog)"
        )
    queue = {}
    for s in ("kbf", "lsq", "aggregator"):
        qd = [p["rows"].get(s, {}).get("extra", {}).get("queue_depth") for p in polls]
        qm = [p["rows"].get(s, {}).get("extra", {}).get("queue_ms") for p in polls]
        lag = [p["rows"].get(s, {}).get("lag_ms") for p in polls]
        queue[s] = {
            "queue_depth_max": max((q for q in qd if q is not None), default=None),
            "queue_ms_max": max((q for q in qm if q is not None), default=None),
            "lag_ms_max": max((q for q in lag if q is not None), default=None),
            "lag_ms_series": [None if v is None else round(v, 1) for v in lag],
            "received": rows.get(s, {}).get("received"),
            "published": rows.get(s, {}).get("published"),
        }
    return {
        "frames_published": expected if not aborted else got_creep,
        "creep_received": got_creep,
        "adhesion_received": len(a_all),
        "latency_creep_ms_p50": _pct(c_ms, 50),
        "latency_creep_ms_p99": _pct(c_ms, 99),
        "latency_creep_ms_max": _pct(c_ms, 100),
        "latency_adhesion_ms_p50": _pct(a_ms, 50),
        "latency_adhesion_ms_p99": _pct(a_ms, 99),
        "latency_adhesion_ms_max": _pct(a_ms, 100),
        "latency_adhesion_ms_p99_with_first": _pct(a_first, 99),
        "latency_adhesion_ms_max_with_first": _pct(a_first, 100),
        "latency_lsq_stage_ms_p50": _pct(stage, 50),
        "latency_lsq_stage_ms_p99": _pct(stage, 99),
        # the same from SYNCED_FROM_S on: every train synchronised, every track chunk fetched
        "latency_creep_ms_p99_synced": _pct(c_synced, 99),
        "latency_lsq_stage_ms_p99_synced": _pct(s_synced, 99),
        "latency_adhesion_ms_tail_p50": tail_median,
        # when the worst adhesion latencies happened: [s into the replay, ms]
        "latency_adhesion_worst": [
            [round((o - t_first) / 1e9, 2), round(ms, 1)]
            for o, ms in sorted(a_all, key=lambda v: -v[1])[:8]
        ],
        "latency_lsq_stage_ms_over_20_fraction": (
            sum(v > 20.0 for v in stage) / len(stage) if stage else None
        ),
        "services": queue,
    }


# --------------------------------------------------------------------------------------
# the peer: the same chain in one process, no bus
# --------------------------------------------------------------------------------------


def offline(fleet: Fleet, n_trains: int = OFFLINE_TRAINS) -> dict:
    """Train-seconds per wall second of kbf + lsq + picture in one process (one core)."""
    import heapq

    from railgrip.estimation.chain import load_classifier
    from railgrip.fleet.network import NetworkPicture
    from railgrip.io.recording import RecordingReader
    from railgrip.physics.track import TrackSet
    from railgrip.stages import adhesion, creep

    fleet.ensure(n_trains)
    tracks = TrackSet.load(fleet.tracks)
    streams = []
    for p in fleet.files[:n_trains]:
        r = RecordingReader(p)
        try:
            topics = [t for t in r.topics() if t.endswith("/sensors")]
            streams.append([(log_ns, m) for _t, log_ns, m in r.messages(topics=topics)])
        finally:
            r.close()
    frames = [m for _l, m in heapq.merge(*streams, key=lambda item: item[0])]
    clf = load_classifier("with_track")
    routes = {rid: float(tracks[rid].meta["length_m"]) for rid in tracks.routes}

    def once() -> tuple[float, float]:
        pic = NetworkPicture(routes, 50.0)
        kbf = creep.CreepStage()
        lsq = adhesion.AdhesionStage.of(clf, tracks)
        c0 = time.process_time()
        t0 = time.perf_counter()
        for fr in frames:
            _, est = creep.step(kbf, fr)
            _, r = adhesion.step(lsq, est)
            if r is not None:
                pic.observe(r)
        return time.perf_counter() - t0, time.process_time() - c0

    wall, cpu = min(once() for _ in range(2))
    train_s = sum(fr.y.shape[0] for fr in frames) / RATE_HZ
    return {
        "offline_train_s_per_s": train_s / wall,
        "offline_trains": n_trains,
        "offline_train_s_per_cpu_s": train_s / cpu,
        "offline_us_per_frame": 1e6 * wall / len(frames),
    }


# --------------------------------------------------------------------------------------
# search
# --------------------------------------------------------------------------------------


def search(fleet: Fleet, budget_s: float = BUDGET_S, log=print) -> tuple[int, list[Trial]]:
    """Largest N kept in real time: doubling from N_START, then bisection."""
    t_end = time.monotonic() + budget_s
    trials: list[Trial] = []
    lo, hi = 0, None
    n = N_START
    while n <= MAX_TRAINS:
        t = trial(fleet, n, log)
        trials.append(t)
        if not t.realtime:
            hi = n
            break
        lo = n
        n *= 2
        if time.monotonic() + DURATION_S + 20 > t_end:
            break
    if lo == 0 and hi is not None:  # even N_START failed: go down
        n = hi // 2
        while n >= 1 and time.monotonic() + DURATION_S + 20 < t_end:
            t = trial(fleet, n, log)
            trials.append(t)
            if t.realtime:
                lo = n
                break
            hi, n = n, n // 2
    while (
        hi is not None
        and lo > 0
        and hi - lo > max(2, round(0.1 * lo))
        and time.monotonic() + DURATION_S + 20 < t_end
    ):
        n = (lo + hi) // 2
        t = trial(fleet, n, log)
        trials.append(t)
        lo, hi = (n, hi) if t.realtime else (lo, n)
    return lo, trials


#: a trial's figures the secured comparison reports
_SECURE_FIGURES = (
    "latency_creep_ms_p50",
    "latency_creep_ms_p99",
    "latency_adhesion_ms_p50",
    "latency_adhesion_ms_p99",
    "latency_lsq_stage_ms_p99",
)


def _secure_figures(t: Trial) -> dict:
    f = t.figures
    # the same processes in both variants: the router, the pipeline's services, replay
    cpu = {k: f["cpu_ms_per_frame"].get(k) for k in ("router", *SERVICES, "replay")}
    return {
        **{k: f.get(k) for k in _SECURE_FIGURES},
        "cpu_ms_per_frame": cpu,
        "cpu_ms_per_frame_total": sum(v for v in cpu.values() if v is not None),
    }


def _median_of(figs: list[dict]) -> dict:
    """Figure by figure (and process by process) median of the rounds' figures."""
    out: dict = {}
    for k, v in figs[0].items():
        if isinstance(v, dict):
            out[k] = _median_of([f[k] for f in figs])
        else:
            vals = [f[k] for f in figs if f[k] is not None]
            out[k] = float(np.median(vals)) if vals else None
    return out


def secure_cost(
    fleet: Fleet, n: int = SECURE_TRAINS, rounds: int = SECURE_ROUNDS, log=print
) -> dict:
    """What TLS, authentication and access control cost: ``rounds`` pairs of trials at ``n``
    trains, unsecured then secured (module docstring)."""
    fleet.ensure(n)
    sec = secure_dir(fleet, n)
    trials: dict[str, list[Trial]] = {"unsecured": [], "secured": []}
    for _ in range(rounds):
        trials["unsecured"].append(trial(fleet, n, log))
        trials["secured"].append(trial(fleet, n, log, secure=sec))
    med = {k: _median_of([_secure_figures(t) for t in ts]) for k, ts in trials.items()}

    def ratio(a, b):
        if isinstance(a, dict):
            return {k: ratio(a[k], b.get(k)) for k in a if b.get(k) is not None}
        return None if a is None or not b else a / b

    return {
        "trains": n,
        "rounds": rounds,
        "realtime": {k: [t.realtime for t in ts] for k, ts in trials.items()},
        "reasons": {k: [t.reasons for t in ts] for k, ts in trials.items()},
        **med,
        "secured_over_unsecured": ratio(med["secured"], med["unsecured"]),
        # each round's figures: on a busy machine the p99s scatter from trial to trial
        "per_round": {k: [_secure_figures(t) for t in ts] for k, ts in trials.items()},
        "load_avg_1min": {k: [t.figures["load_avg_1min"] for t in ts] for k, ts in trials.items()},
    }


def run(
    budget_s: float = BUDGET_S,
    single: int | None = None,
    log=None,
    *,
    secure_only: bool = False,
    secure_trains: int = SECURE_TRAINS,
) -> dict:
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    root = Path(tempfile.mkdtemp(prefix="railgrip-bench-pipeline-"))
    if secure_only:
        try:
            return {"pipeline_secure": secure_cost(Fleet(root, log), secure_trains, log=log)}
        finally:
            shutil.rmtree(root, ignore_errors=True)
    try:
        fleet = Fleet(root, log)
        off = offline(fleet)
        log(
            f"  offline peer: {off['offline_train_s_per_s']:.1f} train-s/s on one core "
            f"({off['offline_us_per_frame']:.0f} us per frame)"
        )
        if single is not None:
            t = trial(fleet, single, log)
            best, trials = (single if t.realtime else 0), [t]
        else:
            best, trials = search(fleet, budget_s, log)
        secured = secure_cost(fleet, secure_trains, log=log)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    # latencies at the target load (TARGET_TRAINS) when it was kept in real time, else at the
    # largest load that was; the most loaded passing trial's are under "latency_at_max"
    passed = [t for t in trials if t.realtime]
    at_target = [t for t in passed if t.n <= TARGET_TRAINS]
    ref = (
        max(at_target, key=lambda t: t.n) if at_target else min(passed or trials, key=lambda t: t.n)
    )
    figs = ref.figures
    top = max(passed, key=lambda t: t.n) if passed else ref
    lat_keys = (
        "latency_creep_ms_p50",
        "latency_creep_ms_p99",
        "latency_adhesion_ms_p50",
        "latency_adhesion_ms_p99",
        "latency_lsq_stage_ms_p50",
        "latency_lsq_stage_ms_p99",
    )
    at_max = {"trains": top.n, **{k: top.figures.get(k) for k in lat_keys}}
    # the bottleneck: the pipeline process with the largest CPU per frame, in the first failure
    fail = min((t for t in trials if not t.realtime), key=lambda t: t.n, default=None)
    look = (fail or ref).figures
    per = {**look["cpu_ms_per_frame"], **look["cpu_ms_per_frame_steady"]}
    per.pop("bench_subscriber", None)
    worst = max(per, key=per.get)
    offline_n = off["offline_train_s_per_s"]
    # what the CPU times say the machine could carry if it were idle (largest trial's costs)
    big_trial = max(trials, key=lambda t: t.n).figures
    big = {**big_trial["cpu_ms_per_frame"], **big_trial["cpu_ms_per_frame_steady"]}
    frames_per_train_s = RATE_HZ / 10
    total_ms = sum(v for k, v in big.items() if k != "bench_subscriber")
    capacity = {
        "lsq_one_worker": 1e3 / (big["lsq"] * frames_per_train_s),
        "all_processes_2_cores": 2e3 / (total_ms * frames_per_train_s),
        "from_trial_trains": max(t.n for t in trials),
    }
    stage_p99 = [figs.get("latency_creep_ms_p99"), figs.get("latency_lsq_stage_ms_p99")]
    out = {
        "trains_realtime": best,
        "latency_creep_ms_p50": figs.get("latency_creep_ms_p50"),
        "latency_creep_ms_p99": figs.get("latency_creep_ms_p99"),
        "latency_adhesion_ms_p50": figs.get("latency_adhesion_ms_p50"),
        "latency_adhesion_ms_p99": figs.get("latency_adhesion_ms_p99"),
        "latency_lsq_stage_ms_p50": figs.get("latency_lsq_stage_ms_p50"),
        "latency_lsq_stage_ms_p99": figs.get("latency_lsq_stage_ms_p99"),
        "latency_at_trains": ref.n,
        "latency_at_max": at_max,
        "offline_train_s_per_s": offline_n,
        "offline_us_per_frame": off["offline_us_per_frame"],
        "trains_realtime_offline_equivalent": offline_n,
        "pipeline_over_offline": best / offline_n,
        "pipeline_over_offline_2_cores": best / (2 * offline_n),
        "offline_train_s_per_cpu_s": off["offline_train_s_per_cpu_s"],
        "bottleneck": {
            "service": worst,
            "cpu_ms_per_frame": per[worst],
            "at_trains": (fail or ref).n,
        },
        "trains_capacity_from_cpu": capacity,
        "targets": {
            "trains_realtime_200": best >= 200,
            "stage_p99_under_20ms": all(v is not None and v < 20.0 for v in stage_p99),
        },
        "lsq_workers": LSQ_WORKERS,
        "simulate_s": fleet.sim_s,
        "duration_s": DURATION_S,
        "cpus": os.cpu_count(),
        "load_avg_1min_at_end": os.getloadavg()[0],
        "trials": [t.as_dict() for t in trials],
    }
    return {"pipeline": out, "pipeline_secure": secured}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trains", type=int, default=None, help="one trial with this many trains")
    ap.add_argument("--budget", type=float, default=BUDGET_S, help="[s] of search trials")
    ap.add_argument(
        "--secure-only", action="store_true", help="only the secured-beside-unsecured comparison"
    )
    ap.add_argument(
        "--secure-trains",
        type=int,
        default=SECURE_TRAINS,
        help="trains of the secured-beside-unsecured comparison",
    )
    args = ap.parse_args(argv)
    res = run(
        args.budget, args.trains, secure_only=args.secure_only, secure_trains=args.secure_trains
    )
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
