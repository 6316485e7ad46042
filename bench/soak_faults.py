"""The fault and hostile-input soak: ``make soak-faults`` (bench/faults/soak.json).

::

    python -m bench.soak_faults --minutes 10 --out bench/faults/soak.json
    make soak-faults SOAK_MINUTES=30

The kill -9 cycle of tests/e2e/test_faults.py and the attacks of tests/e2e/test_hostile.py,
for minutes instead of one pass, over real processes on loopback, with the machinery of
those tests (their taps, pipeline file, process and /proc helpers, the restamped recording
and the forged payloads). Not part of ``make test``.

- ``railgrip up`` runs the default pipeline but the web view (kbf; lsq with its state file;
  trackstore; the aggregator with its snapshot; a standby of each) under a data folder, and
  ``railgrip replay --loop`` plays recordings/step_full.mcap at real time throughout (dry,
  then very low from 15 s; seq and time continue from loop to loop), train ``ref-step``.
- A queryable answers a flat d(x) for route ``ref`` beside the store the whole time.
- Every ``--kill-every`` seconds a round: first a burst of hostile input (:func:`attack`:
  frames with seq 2^63 - 1 and beyond on the genuine train's key, a burst of ten trains one
  frame in ten at rate 1e9, creep frames at rates 1e6, 1e9 and 1e-300, a forged seq on the
  genuine train's adhesion key and "good" passes stamped near 2^62 ns over route ``ref``,
  ``--ids`` new train ids, an id of 10 000 characters, bytes that are no message), then, once
  every standby is ready, a SIGKILL of the next of kbf, trackstore, lsq, aggregator and the
  router (whichever process serves it now, followed through ``up``'s log).
- What each kill cost, counted from the test's own subscriber on the genuine train:
  kbf, sensor frames that reached the router and never came out of kbf as creep (each frame
  charged to the last kill before it arrived); router, sensor frames that never reached it;
  lsq, creep estimates published while it was down; aggregator, adhesion estimates from its
  last snapshot write to its return; trackstore, lsq's ``track_unavailable`` meanwhile.
- RSS (``/proc/<pid>/status`` VmRSS) of the process serving each service (and the router) at
  the start of every round: start, end and the largest; the bound (:data:`RSS_GROWTH_MB`) is
  on the largest over the first.
- Rejections by reason of every service (each process's last stats before it was killed,
  summed), the supervisor's restarts, and at the end: the very-low stretch with its alert in
  the picture, and a SIGKILL of ``up`` leaving no process behind.

It fails (exit 1, ``ok: false`` in the JSON with the failures) when a kill costs more than
``MAX_LOST_S`` of frames, a service's RSS grows beyond its bound, a restart is missing, the
stretch or its alert is lost, or a process is left behind.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from railgrip.io.bus import Bus, BusOptions
from railgrip.io.codec import encode
from railgrip.io.keys import adhesion_key, creep_key, liveliness_key, sensors_key
from railgrip.io.recording import RecordingReader
from railgrip.records import INT_MAX, TrackChunk
from tests.conftest import STARTUP_S, free_port, start_process, wait_until
from tests.e2e.test_faults import (
    ESTIMATES_PER_S,
    FRAMES_PER_S,
    MAX_LOST_S,
    STEP,
    VLOW_FROM_M,
    VLOW_TO_M,
    Tap,
    leftovers,
    picture,
    pipeline_file,
    proc_stat,
    stats_of,
    table_pids,
    ticks_now,
    up_stats,
)
from tests.e2e.test_hostile import as_train, forged, in_memory_creep
from tests.services.test_aggregator import estimates as synthetic_estimates

FLEET = "soak"
GENUINE = "ref-step"
#: the order of the kills, round after round
ORDER = ("kbf", "trackstore", "lsq", "aggregator", "router")
SERVICES = ("kbf", "lsq", "trackstore", "aggregator")
#: how far the RSS of the process serving each may grow over its first sample [MB].
#: ASSUMPTION, from the per-train state measured in memory (docs/NOTES.md, "State per train
#: and its bounds"): lsq at most 1000 trains of 127 kB (127 MB), kbf at most 10 000 of
#: 0.51 kB (5 MB), the aggregator's clock and streams of every train it hears (0.43 kB each,
#: 4.3 MB for 10 000), plus 64 MB for each for allocator slack and queues; the trackstore
#: and the router keep nothing per train (64 MB)
RSS_GROWTH_MB = {"kbf": 69.0, "lsq": 191.0, "trackstore": 64.0, "aggregator": 69.0, "router": 64.0}
#: a restart's log line of ``up``: "<name> (<instance>) restarted (...), pid N" or the router's
RESTARTED = re.compile(r"(\S+)(?: \(\S+\))? restarted \([^)]*\), pid (\d+)")
#: the genuine train's seq stays below this for any soak; the forged ones on its key are above
GENUINE_SEQ_MAX = 2**40


def genuine(items: list) -> list:
    """(t, seq) of the genuine train's frames, without the ones the soak forged on its key."""
    return [(t, s) for t, s in items if s < GENUINE_SEQ_MAX]


def last_seq(tap: Tap) -> int:
    return max((s for _, s in genuine(tap.snapshot("sensors"))), default=-1)


def rss_mb(pid: int) -> float | None:
    """VmRSS of a process [MB], None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class Attacker:
    """The hostile input of one round (test_hostile's attacks, on fresh train ids)."""

    def __init__(self, bus: Bus, ids: int):
        self.bus, self.ids = bus, ids
        with RecordingReader(STEP) as r:
            self.frames = [m for _, _, m in r.messages(include_truth=False)]
        self.creep = in_memory_creep(as_train(self.frames[:3], "RATE"))
        self.sent: dict[str, int] = {}

    def put(self, what: str, key: str, payload: bytes) -> None:
        try:
            self.bus.put(key, payload, block=True)
        except Exception:  # a put while the router is down: not this soak's to count
            return
        self.sent[what] = self.sent.get(what, 0) + 1

    def attack(self, r: int) -> None:
        f = dataclasses.replace(self.frames[50], fleet=FLEET, train=GENUINE)
        key = sensors_key(FLEET, GENUINE)
        self.put("seq_2^63_genuine", key, encode(dataclasses.replace(f, seq=INT_MAX)))
        self.put("seq_2^64_genuine", key, forged(f, seq=2**64 - 1))
        trains = [f"B{r}-{k}" for k in range(10)]
        burst = {t: as_train(self.frames[:30], t) for t in trains}
        for s in range(30):
            for i, t in enumerate(trains):
                g = dataclasses.replace(burst[t][s], fleet=FLEET)
                if (i + s) % 10 == 0:
                    self.put("rate_1e9", sensors_key(FLEET, t), forged(g, rate_hz=1e9))
                else:
                    self.put("burst_good", sensors_key(FLEET, t), encode(g))
        for e, rate in zip(self.creep, (1e6, 1e9, 1e-300), strict=True):
            c = dataclasses.replace(e, fleet=FLEET, train=f"C{r}")
            self.put("creep_rate", creep_key(FLEET, f"C{r}"), forged(c, rate_hz=rate))
        est = synthetic_estimates(GENUINE, "ref", 1, 100.0, 20.0, 0.0, 3.0)[-1]
        est = dataclasses.replace(est, fleet=FLEET)
        self.put(
            "adhesion_seq_jump",
            adhesion_key(FLEET, GENUINE),
            encode(dataclasses.replace(est, seq=INT_MAX)),
        )
        for i in range(20):
            fake = dataclasses.replace(
                est, train=f"F{r}", seq=i, t_ns=2**62 + i, adhesion_class="good", mu_estimate=0.4
            )
            self.put("future_pass", adhesion_key(FLEET, f"F{r}"), encode(fake))
        one = dataclasses.replace(self.frames[0], fleet=FLEET)
        for i in range(self.ids):
            t = f"M{r}-{i}"
            self.put("new_id", sensors_key(FLEET, t), encode(dataclasses.replace(one, train=t)))
        self.put("long_id", f"railgrip/{FLEET}/train/{'L' * 10_000}/sensors", encode(one))
        junk = np.random.default_rng(r).bytes(512)
        self.put("not_a_message", sensors_key(FLEET, f"J{r}"), junk)


def flat_forger(bus: Bus):
    """A queryable beside the store answering a flat d(x) for route ref (refused as flat)."""
    flat = TrackChunk.sealed(route="ref", x0_m=0.0, dx_m=0.25, d_m=np.zeros(8001), source="forger")
    payload = encode(flat)

    def answer(request, responder):
        with responder:
            responder.reply(request.key_expr, payload)

    return bus.queryable(f"railgrip/{FLEET}/track/ref", answer)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the soak")
    ap.add_argument("--kill-every", type=float, default=20.0, help="seconds between kills")
    ap.add_argument("--ids", type=int, default=500, help="new train ids sent each round")
    ap.add_argument("--out", type=Path, default=Path("bench/faults/soak.json"))
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="railgrip-soak-"))
    print(f"soak-faults: {args.minutes:g} min, logs in {work}", file=sys.stderr, flush=True)
    result = soak(work, args.minutes * 60.0, args.kill_every, args.ids)
    result["command"] = (
        f"python -m bench.soak_faults --minutes {args.minutes:g} "
        f"--kill-every {args.kill_every:g} --ids {args.ids}"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: result[k] for k in ("ok", "failures", "rounds")}), file=sys.stderr)
    return 0 if result["ok"] else 1


def soak(work: Path, duration_s: float, kill_every_s: float, ids: int) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    data = work / "data"
    pipe = pipeline_file(work / "soak.toml", endpoint, FLEET)
    load0 = os.getloadavg()
    up = start_process(
        ["-m", "railgrip.cli", "up", str(pipe), "--data", str(data), "--grace", "3"], work, "up"
    )
    killed_up = False
    try:
        up.wait_output("STATE", timeout_s=STARTUP_S)
        pids = table_pids(up.stdout)
        with Bus.open(BusOptions(connect=(endpoint,), instance="soak")) as bus:
            wait_until(lambda: standbys_ready(bus), STARTUP_S, "every standby", watch=[up])
            for name in SERVICES:
                key = liveliness_key(FLEET, name, name)
                wait_until(lambda k=key: bus.alive(k, 1.0), STARTUP_S, key, watch=[up])
            tap = Tap(bus, FLEET, GENUINE)
            forger = flat_forger(bus)
            try:
                run = cycle(work, bus, tap, up, endpoint, pids, data, duration_s, kill_every_s, ids)
            finally:
                forger.undeclare()
                tap.close()
            result = account(bus, tap, run)
            bus.close()
        running = leftovers(endpoint, set(), ticks_now())
        groups = {st[1] for p in running if (st := proc_stat(p)) is not None}
        up.popen.send_signal(signal.SIGKILL)
        up.popen.wait(10)
        killed_up = True
        t = ticks_now()
        try:
            wait_until(lambda: not leftovers(endpoint, groups, t), 10, "no process left")
            left = 0
        except AssertionError:
            left = len(leftovers(endpoint, groups, t))
        result["processes_at_end"] = len(running)
        result["left_after_sigkill_of_up"] = left
        if left:
            result["failures"].append(f"{left} processes left after the SIGKILL of up")
    finally:
        if not killed_up:
            up.stop(signal.SIGINT, timeout_s=30)
    result["load_average_start_end"] = [round(load0[0], 1), round(os.getloadavg()[0], 1)]
    result["when"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    result["ok"] = not result["failures"]
    return result


def standbys_ready(bus: Bus) -> bool:
    s = up_stats(bus, FLEET)
    standbys = [v for k, v in s.extra.items() if k.startswith("standby/")] if s else []
    return len(standbys) == 5 and all(v == 1 for v in standbys)


def serving(up, pids: dict[str, int]) -> dict[str, int]:
    """name -> pid of the process serving it now: the table, then each restart in the log."""
    out = dict(pids)
    for m in RESTARTED.finditer(up.stderr):
        out[m.group(1)] = int(m.group(2))
    return out


def cycle(work, bus, tap, up, endpoint, pids, data, duration_s, kill_every_s, ids) -> dict:
    rp = start_process(
        ["-m", "railgrip.cli", "replay", str(STEP), "--loop", "--connect", endpoint]
        + ["--fleet", FLEET, "--instance", "replay"],
        work,
        "replay",
    )
    wait_until(lambda: len(tap.snapshot("creep")) > 0, STARTUP_S, "the first creep", watch=[rp])
    attacker = Attacker(bus, ids)
    snapshot = data / "aggregator.picture.json"
    t_start = time.monotonic()
    rss: dict[str, list[tuple[float, int, float]]] = {n: [] for n in ORDER}  # (t, pid, MB)
    stats: dict[tuple[str, int], object] = {}  # (service, pid) -> its last ServiceStats
    kills = []
    r = 0

    def sample_rss(now_pids: dict[str, int]) -> None:
        """Each serving process's RSS [MB], at its time since t_start [s], into ``rss``."""
        for name in ORDER:
            mb = rss_mb(now_pids[name])
            if mb is not None:
                t = round(time.monotonic() - t_start, 1)
                rss[name].append((t, now_pids[name], round(mb, 1)))

    while time.monotonic() - t_start < duration_s:
        now_pids = serving(up, pids)
        sample_rss(now_pids)
        t_round = time.monotonic()
        attacker.attack(r)
        name = ORDER[r % len(ORDER)]
        wait_until(lambda: standbys_ready(bus), STARTUP_S, "every standby", watch=[up, rp])
        time.sleep(max(0.0, t_round + kill_every_s - time.monotonic()))  # the round's pace
        for svc in SERVICES:  # each process's counters, before it may be killed
            try:
                stats[(svc, now_pids[svc])] = stats_of(bus, FLEET, svc)
            except IndexError:
                pass  # no answer within 2 s (a router restarting): the last one stands
        t_kill = time.monotonic()
        os.kill(now_pids[name], signal.SIGKILL)
        saved = snapshot.stat().st_mtime if snapshot.exists() else -float("inf")
        kill = {
            "round": r,
            "what": name,
            "at_s": round(t_kill - t_start, 2),
            "t_kill": t_kill,
            "t_snap": saved - time.time() + time.monotonic(),
            "seq_at_kill": last_seq(tap),
        }
        if name == "router":
            t_back = wait_until(
                lambda t=t_kill: next((u for u, _ in tap.snapshot("sensors") if u > t), None),
                60,
                "frames after the router's restart",
                watch=[up, rp],
            )
        else:
            key = liveliness_key(FLEET, name, name)
            t_back = wait_until(
                lambda key=key, t=t_kill: tap.token_put_after(key, t), 60, f"{name} back"
            )
        kill["t_back"] = t_back
        kill["back_after_s"] = round(t_back - t_kill, 3)
        kills.append(kill)
        print(
            f"soak-faults: round {r}: kill -9 {name}, back after {kill['back_after_s']:.2f} s",
            file=sys.stderr,
            flush=True,
        )
        r += 1
    # the last round's counters, and the last RSS
    wait_until(lambda: standbys_ready(bus), STARTUP_S, "every standby", watch=[up, rp])
    final_pids = serving(up, pids)
    sample_rss(final_pids)
    for svc in (*SERVICES, "replay"):
        try:
            stats[(svc, final_pids.get(svc, rp.popen.pid))] = stats_of(bus, FLEET, svc)
        except IndexError:
            pass
    replay_stats = stats.pop(("replay", rp.popen.pid), None)
    rp.stop(signal.SIGINT, timeout_s=30)
    return {
        "t_start": t_start,
        "t_end": time.monotonic(),
        "kills": kills,
        "rss": rss,
        "stats": stats,
        "sent": attacker.sent,
        "up": up,
        "replay_stdout": rp.stdout,
        "replay_publish_failed": replay_stats.extra.get("publish_failed", 0.0)
        if replay_stats is not None
        else None,
    }


def account(bus, tap, run) -> dict:
    """What each kill cost, the counters, RSS and the picture at the end."""
    failures: list[str] = []
    sensors, creep = genuine(tap.snapshot("sensors")), tap.snapshot("creep")
    adhesion = [(t, a) for t, a in tap.snapshot("adhesion") if a.seq < GENUINE_SEQ_MAX]
    kills = run["kills"]
    arrival = {s: t for t, s in sensors}
    seen = sorted(arrival)
    made = {s for _, s in creep}
    # kbf: frames at the router that never came out as creep, but the last second's
    unmade = [s for s in seen if s not in made and s < seen[-1] - FRAMES_PER_S]
    missing = sorted(set(range(seen[0], seen[-1] + 1)) - set(seen))

    def charged(t: float) -> int | None:  # the index of the last kill before t
        idx = [i for i, k in enumerate(kills) if k["t_kill"] <= t]
        return idx[-1] if idx else None

    def by_seq(s: int) -> int | None:
        idx = [i for i, k in enumerate(kills) if k["seq_at_kill"] <= s]
        return idx[-1] if idx else None

    lost_unmade = [0] * len(kills)
    before_any = 0
    for s in unmade:
        i = charged(arrival[s])
        if i is None:
            before_any += 1
        else:
            lost_unmade[i] += 1
    lost_missing = [0] * len(kills)
    for s in missing:
        i = by_seq(s)
        if i is not None:
            lost_missing[i] += 1
    stats = run["stats"]
    log = []
    for i, k in enumerate(kills):
        name = k["what"]
        lost = {"sensor_frames_unmade": lost_unmade[i], "sensor_frames_not_at_router": 0}
        if name == "router":
            lost["sensor_frames_not_at_router"] = lost_missing[i]
            lost_s = max(lost_missing[i], lost_unmade[i]) / FRAMES_PER_S
        elif name == "kbf":
            lost_s = lost_unmade[i] / FRAMES_PER_S
        elif name == "lsq":
            lost["creep_while_down"] = sum(1 for t, _ in creep if k["t_kill"] <= t <= k["t_back"])
            lost_s = lost["creep_while_down"] / FRAMES_PER_S
        elif name == "aggregator":
            t0 = min(k["t_snap"], k["t_kill"])
            lost["adhesion_unsaved"] = sum(1 for t, _ in adhesion if t0 <= t <= k["t_back"])
            lost_s = lost["adhesion_unsaved"] / ESTIMATES_PER_S
        else:  # trackstore: no frame passes through it
            lost_s = 0.0
        log.append(
            {
                "round": k["round"],
                "what": name,
                "at_s": k["at_s"],
                "back_after_s": k["back_after_s"],
                **lost,
                "lost_s": lost_s,
            }
        )
        if lost_s > MAX_LOST_S:
            failures.append(f"round {k['round']}: kill -9 {name} lost {lost_s:g} s of frames")
    per_kill = {}
    for name in ORDER:
        got = [e for e in log if e["what"] == name]
        lost = [e["lost_s"] for e in got]
        back = [e["back_after_s"] for e in got]
        per_kill[name] = {
            "kills": len(got),
            "lost_s_max": max(lost, default=0.0),
            "lost_s_mean": round(float(np.mean(lost)), 3) if lost else 0.0,
            "back_after_s_max": max(back, default=0.0),
            "back_after_s_median": round(float(np.median(back)), 3) if back else 0.0,
        }
    # the supervisor's restarts against the kills
    s = up_stats(bus, FLEET)
    restarts = {k.split("/", 1)[1]: int(v) for k, v in s.extra.items() if k.startswith("restarts/")}
    for name in ORDER:
        if restarts.get(name, 0) != per_kill[name]["kills"]:
            failures.append(
                f"{name}: {per_kill[name]['kills']} kills, {restarts.get(name, 0)} restarts"
            )
    # rejections by reason, summed over each service's processes (their last stats)
    rejected: dict[str, dict[str, int]] = {n: {} for n in SERVICES}
    counters: dict[str, dict[str, float]] = {n: {} for n in SERVICES}
    for (name, _pid), st in stats.items():
        for reason, n in st.rejected.items():
            rejected[name][reason] = rejected[name].get(reason, 0) + n
        for c in ("evicted", "internal_error", "publish_failed", "track_unavailable"):
            if c in st.extra:
                counters[name][c] = counters[name].get(c, 0.0) + st.extra[c]
    for name in SERVICES:
        if counters[name].get("internal_error", 0.0):
            failures.append(f"{name}: internal_error {counters[name]['internal_error']:g}")
    # memory
    rss = {}
    for name, samples in run["rss"].items():
        first, last = samples[0][2], samples[-1][2]
        top = max(v for _, _, v in samples)
        lives: dict[int, list[float]] = {}  # each process serving it: its samples
        for _, pid, v in samples:
            lives.setdefault(pid, []).append(v)
        rss[name] = {
            "start_mb": first,
            "end_mb": last,
            "max_mb": top,
            "growth_bound_mb": RSS_GROWTH_MB[name],
            "samples": len(samples),
            "per_process_first_last_mb": [[v[0], v[-1]] for v in lives.values()],
        }
        if top - first > RSS_GROWTH_MB[name]:
            failures.append(
                f"{name}: RSS {first:g} -> {top:g} MB, more than {RSS_GROWTH_MB[name]:g} MB growth"
            )
    # the very-low stretch and its alert, after all that
    segs = [g for g in picture(bus, FLEET) if g.route == "ref"]
    core = [g for g in segs if g.from_m >= VLOW_FROM_M and g.to_m <= VLOW_TO_M]
    vlow = bool(core) and all(g.adhesion_class == "vlow" for g in core)
    events = tap.snapshot("alerts")
    raised = [a for _, a in events if a.kind == "raised"]
    latest = [a for _, a in events if raised and a.alert_id == raised[0].alert_id]
    alert_ok = bool(latest) and latest[-1].kind in ("raised", "updated")
    alert_ok = alert_ok and latest[-1].severity == "vlow"
    if not vlow:
        failures.append("the very-low stretch is not very low in the picture at the end")
    if not alert_ok:
        failures.append(f"the stretch's alert did not last: {latest[-1:] or events[-3:]}")
    minutes = (run["t_end"] - run["t_start"]) / 60.0
    return {
        "what": "kill -9 cycle and hostile input, real processes on loopback",
        "minutes": round(minutes, 2),
        "rounds": len(kills),
        "max_lost_s": MAX_LOST_S,
        "per_kill": per_kill,
        "restarts": restarts,
        "rejected": rejected,
        "counters": counters,
        "hostile_sent": run["sent"],
        "rss": rss,
        "genuine": {
            "sensor_frames_at_router": len(seen),
            "sensor_frames_never_at_router": len(missing),
            "sensor_frames_unmade_before_any_kill": before_any,
            "creep": len(creep),
            "adhesion": len(adhesion),
            "replay_publish_failed": run["replay_publish_failed"],
        },
        "picture": {
            "vlow_stretch": vlow,
            "alerts_raised": len(raised),
            "stretch_alert_latest": (
                {"kind": latest[-1].kind, "severity": latest[-1].severity} if latest else None
            ),
            "alerts_cleared": sum(1 for _, a in events if a.kind == "cleared"),
        },
        "kill_log": log,
        "failures": failures,
    }


if __name__ == "__main__":
    sys.exit(main())
