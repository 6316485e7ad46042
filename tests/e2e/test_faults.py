"""Fault injection over real processes: ``railgrip up`` keeps a pipeline running through kills.

- One run of the default pipeline's services (kbf; lsq with its state file; trackstore; the
  aggregator with its snapshot; both files in the data folder ``--data``; the web view left
  out) under ``railgrip up``, while ``railgrip replay`` plays recordings/step_full.mcap at
  real time (dry, then very low from 15 s). kbf, trackstore, lsq, the aggregator and the
  router are killed with SIGKILL in turn, each once the replay has reached its time in
  :data:`KILLS`; the supervisor brings each back (its standby takes over), and the test counts
  what each kill cost, from what its own subscriber saw of every stream:

  - kbf: sensor frames that reached the router but never came out of kbf as a creep estimate
    (by ``sensor_seq``);
  - lsq: creep estimates published from the kill until the new lsq's liveliness token (it
    declares it once subscribed);
  - aggregator: adhesion estimates published from its last snapshot write before the kill
    until the new aggregator's token (observations the picture lost);
  - router: sensor frames that never reached the router (missing ``seq``), which replay
    counts as not delivered and says, exiting 1;
  - trackstore: no frame passes through it; the lsq started after its restart gets its d(x)
    from the new one (no ``track_unavailable``).

  Each kill costs at most :data:`MAX_LOST_S` of frames. At the end the very-low stretch is
  in the picture with its alert, the supervisor's counters say one restart of each, and a
  SIGKILL of ``railgrip up`` leaves no process behind (by pid, by process group and by a scan
  of /proc for the run's endpoint).
- A service that fails as it starts is restarted with back-off (0, 0.5, 1, 2 s) and given up
  on after 5 quick failures, with its stderr in the report; ``up`` then stops, exit 1.

Run as ``python -m tests.e2e.test_faults``, this module is the failing service of that test.
"""

from __future__ import annotations

import json
import os
import re
import signal
import sys
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from railgrip.services import status

from railgrip.errors import MessageError
from railgrip.io.bus import Bus, BusOptions
from railgrip.io.codec import Encoded, decode
from railgrip.io.keys import liveliness_key, stats_key
from railgrip.orchestrate.launch import DEFAULT_PIPELINE
from railgrip.records import NetworkSegment, ServiceStats
from tests.conftest import REPO, STARTUP_S, free_port, start_process, wait_until

pytestmark = pytest.mark.e2e

STEP = REPO / "recordings" / "step_full.mcap"
#: sensor frames per second of the recording (100 Hz, 10 samples a frame)
FRAMES_PER_S = 10
#: adhesion estimates per second (lsq answers every 0.5 s)
ESTIMATES_PER_S = 2
#: (what, replay time [s] at which it is killed), in order
#: (the aggregator's after the alert over the very-low stretch is raised, at 20.6 s)
KILLS = (("kbf", 3.0), ("trackstore", 6.0), ("lsq", 9.0), ("aggregator", 23.0), ("router", 26.0))
#: the most a kill may cost [s of frames]
MAX_LOST_S = 1.0
#: the very-low stretch of step_full: vlow from 15 s at 20 m/s from chainage 50 m (its
#: README), so from about 350 m to the end of the run (~650 m) [m]
VLOW_FROM_M, VLOW_TO_M = 400.0, 550.0


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def pipeline_file(path: Path, endpoint: str, fleet: str) -> Path:
    """The default pipeline's services and arguments but the web view, on ``endpoint``."""
    doc = tomllib.loads(DEFAULT_PIPELINE.read_text(encoding="utf-8"))
    lines = [f"fleet = {json.dumps(fleet)}", "[router]", f"listen = {json.dumps(endpoint)}"]
    for svc in doc["service"]:
        if svc["name"] == "web":
            continue
        lines += ["[[service]]", f"name = {json.dumps(svc['name'])}"]
        if svc.get("args"):
            lines.append(f"args = {json.dumps(svc['args'])}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@dataclass
class Tap:
    """What the test's own session sees: every frame of every stage with its arrival time
    [monotonic s], and every liveliness token change of the fleet (the frames of ``train``
    alone when given; the soak of bench/soak_faults.py taps its genuine train)."""

    bus: Bus
    fleet: str
    train: str = "*"
    sensors: list = field(default_factory=list)  # (t, seq)
    creep: list = field(default_factory=list)  # (t, sensor_seq)
    adhesion: list = field(default_factory=list)  # (t, AdhesionEstimate)
    alerts: list = field(default_factory=list)  # (t, Alert)
    tokens: list = field(default_factory=list)  # (t, "PUT" | "DELETE", key)

    def __post_init__(self):
        import zenoh

        self._lock = threading.Lock()
        train = f"railgrip/{self.fleet}/train/{self.train}"
        self._subs = [
            self.bus.subscribe(f"{train}/sensors", self._on(self.sensors, sensor_seq)),
            self.bus.subscribe(
                f"{train}/creep", self._on(self.creep, lambda p: decode(p).sensor_seq)
            ),
            self.bus.subscribe(f"{train}/adhesion", self._on(self.adhesion, decode)),
            self.bus.subscribe(f"railgrip/{self.fleet}/alert/**", self._on(self.alerts, decode)),
        ]

        def on_token(sample) -> None:
            kind = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"
            with self._lock:
                self.tokens.append((time.monotonic(), kind, str(sample.key_expr)))

        self._subs.append(
            self.bus.session.liveliness().declare_subscriber(
                liveliness_key(self.fleet, "*", "*"), on_token
            )
        )

    def _on(self, into: list, pick):
        def on_sample(_key: str, payload: bytes) -> None:
            try:
                value = pick(payload)
            except MessageError:  # a forged frame (the soak's), not a stage's output
                return
            with self._lock:
                into.append((time.monotonic(), value))

        return on_sample

    def snapshot(self, name: str) -> list:
        with self._lock:
            return list(getattr(self, name))

    def last_sensor_seq(self) -> int:
        with self._lock:
            return self.sensors[-1][1] if self.sensors else -1

    def token_put_after(self, key: str, t: float) -> float | None:
        with self._lock:
            return next((u for u, k, x in self.tokens if x == key and k == "PUT" and u > t), None)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def sensor_seq(payload: bytes) -> int:
    """The ``seq`` of a sensor frame, read from its header (its arrays are not needed)."""
    return Encoded(payload)["seq"]


def up_stats(bus: Bus, fleet: str) -> ServiceStats | None:
    replies = bus.get(stats_key(fleet, "up", "up"), 2.0)
    return decode(replies[0][1], ServiceStats) if replies else None


def picture(bus: Bus, fleet: str) -> list[NetworkSegment]:
    got = (decode(p) for _, p in bus.get(f"railgrip/{fleet}/network/**", 5.0))
    return sorted(got, key=lambda s: (s.route, s.segment))


def table_pids(stdout: str) -> dict[str, int]:
    """name -> pid of the table ``up`` prints when everything has started."""
    out = {}
    for line in stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2].isdigit() and parts[3] == "running":
            out.setdefault(parts[0], int(parts[2]))
    return out


def proc_stat(pid: int) -> tuple[str, int, int] | None:
    """(state letter, process group, start time [clock ticks since boot]) of a process, None
    if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    f = stat[stat.rindex(")") + 2 :].split()  # from field 3 (state) on
    return f[0], int(f[2]), int(f[19])


def ticks_now() -> int:
    """The clock of /proc start times: ticks since boot."""
    return int(time.clock_gettime(time.CLOCK_BOOTTIME) * os.sysconf("SC_CLK_TCK"))


def leftovers(endpoint: str, groups: set[int], before_ticks: int) -> list[int]:
    """Live (not zombie) processes started before ``before_ticks`` (so no pid reused since)
    whose command line names ``endpoint`` or whose process group is one of ``groups``."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        st = proc_stat(int(entry.name))
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if st is None or st[0] == "Z" or st[2] > before_ticks:
            continue
        if endpoint in cmdline or st[1] in groups:
            out.append(int(entry.name))
    return out


def not_delivered(replay_stdout: str) -> int:
    """What replay says it could not deliver (0 when it says nothing)."""
    m = re.search(r"replay: (\d+) of (\d+) messages not delivered", replay_stdout)
    return int(m.group(1)) if m else 0


def seqs_between(items: list, t0: float, t1: float) -> int:
    return sum(1 for t, _ in items if t0 <= t <= t1)


# --------------------------------------------------------------------------------------
# kill -9 each process in turn during a replay
# --------------------------------------------------------------------------------------


def test_kill_each_process_during_a_replay(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    fleet = "faults"
    data = tmp_path / "data"
    pipe = pipeline_file(tmp_path / "faults.toml", endpoint, fleet)
    up = start_process(
        ["-m", "railgrip.cli", "up", str(pipe), "--data", str(data), "--grace", "3"],
        tmp_path,
        "up",
    )
    killed_up = False
    try:
        up.wait_output("STATE", timeout_s=STARTUP_S)
        pids = table_pids(up.stdout)
        assert set(pids) == {"router", "kbf", "lsq", "trackstore", "aggregator"}, up.stdout
        with Bus.open(BusOptions(connect=(endpoint,), instance="faults-test")) as bus:
            keys = {n: liveliness_key(fleet, n, n) for n in pids if n != "router"}

            def ready() -> bool:
                s = up_stats(bus, fleet)
                standbys = [v for k, v in s.extra.items() if k.startswith("standby/")] if s else []
                return len(standbys) == 5 and all(v == 1 for v in standbys)

            wait_until(ready, STARTUP_S, "every process and its standby ready", watch=[up])
            for key in keys.values():
                wait_until(lambda key=key: bus.alive(key, 1.0), STARTUP_S, key, watch=[up])
            tap = Tap(bus, fleet)
            try:
                cost = run_kills(tmp_path, bus, tap, up, endpoint, fleet, pids, data)
            finally:
                tap.close()
            final_checks(bus, tap, up, fleet, data, cost)
            bus.close()
        # a SIGKILL of up leaves nothing behind: its children and standbys die with it
        running = leftovers(endpoint, set(), ticks_now())
        assert len(running) == 10, running  # the router, 4 services, a standby of each
        groups = {proc_stat(p)[1] for p in running}
        assert groups == set(running)  # each the leader of its own process group
        up.popen.send_signal(signal.SIGKILL)
        up.popen.wait(10)
        killed_up = True
        t = ticks_now()
        wait_until(lambda: not leftovers(endpoint, groups, t), 10, "no process of the run left")
    finally:
        if not killed_up:
            up.stop(signal.SIGINT, timeout_s=30)


def run_kills(tmp_path, bus, tap, up, endpoint, fleet, pids, data) -> dict:
    """Replay step_full at real time, kill each process of KILLS at its time; what each cost."""
    rp = start_process(
        [
            "-m",
            "railgrip.cli",
            "replay",
            str(STEP),
            "--connect",
            endpoint,
            "--fleet",
            fleet,
            "--instance",
            "rp",
        ],
        tmp_path,
        "replay",
    )
    cost: dict[str, dict] = {}
    snapshot = data / "aggregator.picture.json"
    for name, at_s in KILLS:
        wait_until(
            lambda at_s=at_s: tap.last_sensor_seq() >= round(at_s * FRAMES_PER_S),
            60,
            f"replay at {at_s} s",
            watch=[up, rp],
        )
        t_kill = time.monotonic()
        os.kill(pids[name], signal.SIGKILL)
        # the picture's last save before the kill (on the monotonic clock; -inf: never saved)
        saved = snapshot.stat().st_mtime if snapshot.exists() else -float("inf")
        t_snap = saved - time.time() + time.monotonic()
        cost[name] = {"t_kill": t_kill, "t_snap": t_snap, "seq_at_kill": tap.last_sensor_seq()}
        if name == "router":
            wait_until(
                lambda t=t_kill: any(u > t for u, _ in tap.snapshot("sensors")),
                30,
                "frames after the router's restart",
                watch=[up, rp],
            )
            cost[name]["t_back"] = next(u for u, _ in tap.snapshot("sensors") if u > t_kill)
        else:
            key = liveliness_key(fleet, name, name)
            t_back = wait_until(
                lambda key=key, t=t_kill: tap.token_put_after(key, t),
                30,
                f"{name} back",
                watch=[up, rp],
            )
            cost[name]["t_back"] = t_back
    rc = rp.popen.wait(60)
    cost["replay"] = {"rc": rc, "stdout": rp.stdout}
    return cost


def stats_of(bus: Bus, fleet: str, name: str) -> ServiceStats:
    return decode(bus.get(stats_key(fleet, name, name), 2.0)[0][1], ServiceStats)


def final_checks(bus, tap, up, fleet, data, cost) -> None:
    sensors, creep = tap.snapshot("sensors"), tap.snapshot("creep")
    adhesion = tap.snapshot("adhesion")
    arrival = {s: t for t, s in sensors}
    seen = sorted(arrival)
    t_router = cost["router"]["t_kill"]
    # kbf: sensor frames that reached the router but came out of no kbf as a creep estimate
    # (but the last second's, still on their way); those after the router's kill are its
    made = {s for _, s in creep}
    unmade = [s for s in seen if s not in made and s < seen[-1] - FRAMES_PER_S]
    lost_kbf = [s for s in unmade if arrival[s] < t_router]
    # router: sensor frames that never reached it, which replay counts as not delivered
    lost_router = sorted(set(range(seen[0], seen[-1] + 1)) - set(seen))
    undelivered = not_delivered(cost["replay"]["stdout"])
    assert cost["replay"]["rc"] == (1 if undelivered else 0), cost["replay"]
    # and what each service missed of its input in the router's outage: its gaps (each runs
    # since before the router's kill, so that those are its only gaps)
    gaps = {n: stats_of(bus, fleet, n).gaps for n in ("kbf", "lsq", "aggregator")}
    c = cost["lsq"]
    lost_lsq = seqs_between(creep, c["t_kill"], c["t_back"])
    c = cost["aggregator"]
    lost_agg = seqs_between(adhesion, min(c["t_snap"], c["t_kill"]), c["t_back"])
    report = {
        "kbf": len(lost_kbf) / FRAMES_PER_S,
        "trackstore": 0.0,  # no frame passes through it
        "lsq": lost_lsq / FRAMES_PER_S,
        "aggregator": lost_agg / ESTIMATES_PER_S,
        "router": max(gaps["kbf"], gaps["lsq"]) / FRAMES_PER_S,
    }
    for name, _ in KILLS:
        c = cost[name]
        print(
            f"kill -9 {name}: back after {c['t_back'] - c['t_kill']:.2f} s, "
            f"{report[name]:.1f} s of frames lost",
            flush=True,
        )
    print(
        f"router outage: {len(lost_router)} sensor frames never reached it, replay says "
        f"{undelivered} not delivered; gaps {gaps}",
        flush=True,
    )
    for name, lost_s in report.items():
        assert lost_s <= MAX_LOST_S, f"kill -9 {name} lost {lost_s} s of frames ({report})"
    assert gaps["aggregator"] <= MAX_LOST_S * ESTIMATES_PER_S, gaps
    # replay counted the router's outage (but what zenoh had queued when the router died,
    # before the session noticed, and what came before the tap's session was back; an outage
    # shorter than a frame may lose none); a frame kbf missed is a gap in its counters
    assert undelivered <= len(lost_router) <= undelivered + 4
    assert gaps["kbf"] >= len(lost_router)

    # the very-low stretch is in the picture, with its alert, after all that
    def stretch_vlow():
        segs = [s for s in picture(bus, fleet) if s.route == "ref"]
        core = [s for s in segs if s.from_m >= VLOW_FROM_M and s.to_m <= VLOW_TO_M]
        return core and all(s.adhesion_class == "vlow" for s in core) and segs

    segs = wait_until(stretch_vlow, 30, "the very-low stretch in the picture")
    assert all(s.adhesion_class in ("good", "unknown") for s in segs if s.to_m <= 300.0)
    events = tap.snapshot("alerts")
    raised = [(t, a) for t, a in events if a.kind == "raised"]
    assert raised, events
    # one alert for the stretch: raised where the step's first windows turned the picture bad
    # (one-chain segments: it may start low at the edge), then updated as the stretch grew
    first = raised[0][1]
    latest = [a for _, a in events if a.alert_id == first.alert_id][-1]
    assert latest.kind in ("raised", "updated") and latest.severity == "vlow", latest
    assert latest.from_m <= VLOW_FROM_M <= latest.to_m, latest
    # raised before the aggregator's kill: the restarted one has it from the snapshot
    assert raised[0][0] < cost["aggregator"]["t_kill"], raised
    assert not [a for _, a in tap.snapshot("alerts") if a.kind == "cleared"]

    def active_alert():
        doc = json.loads((data / "aggregator.picture.json").read_text())
        return doc["alerts"]["ref"]["active"]

    assert wait_until(active_alert, 10, "the alert kept in the picture")
    # the supervisor counted one restart of each, and `railgrip status` shows them
    s = up_stats(bus, fleet)
    restarts = {k: v for k, v in s.extra.items() if k.startswith("restarts/")}
    assert restarts == {f"restarts/{n}": 1.0 for n, _ in KILLS}, restarts

    def status_line() -> str | None:
        shown = status.format_extra(status.collect_status(bus, fleet, 2.0)).splitlines()
        return next((ln for ln in shown if ln.split()[0] == "up/up"), None)

    line = wait_until(status_line, 10, "up's counters in `railgrip status`")
    assert all(f"restarts/{n}=1" in line.split() for n, _ in KILLS), line
    # the lsq started after the track store's restart got its d(x) from the new one
    lsq = stats_of(bus, fleet, "lsq")
    assert lsq.extra.get("track_unavailable", 0) == 0, lsq.extra
    assert up.popen.poll() is None
    assert len(adhesion) > 0


# --------------------------------------------------------------------------------------
# replay through a router outage
# --------------------------------------------------------------------------------------


def test_replay_counts_what_a_router_outage_lost_and_exits_1(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router_argv = ["-m", "railgrip.cli", "router", "--listen", endpoint]
    router = start_process(router_argv, tmp_path, "router")
    router.wait_output("router listening on", STARTUP_S)
    with Bus.open(BusOptions(connect=(endpoint,), instance="outage-test")) as bus:
        tap = Tap(bus, "outage")
        # the last 8 s of the recording (80 frames) at twice real time: 20 frames a second
        rp = start_process(
            [
                "-m",
                "railgrip.cli",
                "replay",
                str(STEP),
                "--connect",
                endpoint,
                "--fleet",
                "outage",
                "--start",
                "22",
                "--rate",
                "2",
            ],
            tmp_path,
            "replay",
        )
        wait_until(lambda: len(tap.sensors) >= 10, STARTUP_S, "frames on the bus", watch=[rp])
        router.stop(signal.SIGKILL)
        # down until replay has said it cannot deliver, then a new router on the same port
        rp.wait_output("not delivered", 30, stream="stderr")
        router = start_process(router_argv, tmp_path, "router2")
        try:
            assert rp.popen.wait(STARTUP_S) == 1, rp.stderr
            lost = not_delivered(rp.stdout)
            seen = [s for _, s in tap.snapshot("sensors")]
            missing = len(set(range(seen[0], seen[-1] + 1)) - set(seen))
        finally:
            tap.close()
            bus.close()
            router.stop(signal.SIGINT)
    # every frame replay put without a router is counted and was lost; the tap missed those,
    # and a few more: what zenoh had queued when the router died, before the session noticed,
    # and what came before the tap's own session was back (at 20 frames/s, 50 ms each)
    print(f"router outage: replay counted {lost} not delivered, the tap missed {missing}")
    assert lost >= 1 and lost <= missing <= lost + 4, (lost, missing)
    assert f"replay: {lost} of 80 messages not delivered" in rp.stdout  # 8 s of 10 frames
    assert (
        "cannot publish on railgrip/outage/train/ref-step/sensors: no router session" in rp.stderr
    )


# --------------------------------------------------------------------------------------
# a service that fails as it starts
# --------------------------------------------------------------------------------------


def test_a_service_failing_at_start_is_given_up_on_with_its_reason(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    pipe = tmp_path / "crash.toml"
    pipe.write_text(
        f'fleet = "crash"\n[router]\nlisten = "{endpoint}"\n'
        f'[[service]]\nname = "crasher"\nmodule = "tests.e2e.test_faults"\n'
    )
    up = start_process(["-m", "railgrip.cli", "up", str(pipe), "--grace", "2"], tmp_path, "up")
    try:
        assert up.popen.wait(STARTUP_S) == 1, up.stderr
    finally:
        up.stop(signal.SIGKILL)
    err = up.stderr
    lines = [ln for ln in err.splitlines() if ln.startswith("up: crasher")]
    assert [
        re.search(r"restarting (.*) \(restart (\d)\)", ln).groups()
        for ln in lines
        if "restarting" in ln
    ] == [("now", "1"), ("in 0.5 s", "2"), ("in 1 s", "3"), ("in 2 s", "4")]
    assert all(
        "exited 3" in ln and "cannot start: the crasher always fails" in ln
        for ln in lines
        if "restarting" in ln
    )
    assert "up: giving up on crasher (crasher): it failed 5 times in a row" in err
    assert "up: every service has ended; stopping" in err
    said = "crasher: cannot start: the crasher always fails"
    assert err.splitlines().count(said) == 5  # each run's stderr, passed through
    assert f"stderr ended with:\n    {said}" in err


def crasher_main() -> int:
    print("crasher: cannot start: the crasher always fails", file=sys.stderr, flush=True)
    return 3


if __name__ == "__main__":
    sys.exit(crasher_main())
