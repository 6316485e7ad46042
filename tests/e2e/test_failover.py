"""Failover of a sharded lsq over real processes: a worker killed with SIGKILL mid-run, its
train taken over by the survivor with its synchronisation, and given back when it returns.

kbf, two lsq workers (``--shard 0/2`` and ``1/2``, one ``--state-dir``) and the aggregator
on the test router; ``railgrip replay --loop`` plays recordings/step_full.mcap (dry, then
very low from 15 s of each pass) at 3x. Worker 1 owns ``ref-step`` (the hash rule; checked
first). Once it has published estimates and written the train's synchronisation, it is
killed; the survivor takes the train (``trains_taken``) and its first estimate is already
synchronised on the 5 m odometry offset of the recording (the state came from worker 1's
file: without it the coarse acquisition needs 150 m first); worker 1 is started again and
takes the train back (``trains_released`` on the survivor), synchronised again.

No frame range of the train is served by two workers: each owner's estimates form a run
whose ``seq`` counts from 0 by one (a new estimator for each tenure), and each run's first
window starts after the previous run's last window ended (two owners at once would
interleave their runs). At the end the very-low stretch is in the picture. The times from
the kill to the take-over and to the survivor's first estimate are printed (measured, not
asserted).

Three hosts in a mesh, each its own ``railgrip up --host`` of one pipeline file with
``[[host]]`` tables (a router each; kbf and the ref-step replay on b, worker 1 and a replay of
ref-vlow on c, worker 0 and the aggregator on a): host c's router is killed and its ``up``
starts it again. Worker 1 lives on, cut off: it serves nothing and says so; worker 0 takes
ref-step and releases it when worker 1 is back, which then takes it back; ref-step's estimates
go on synchronised, the picture keeps the very-low stretch, and the ref-vlow frames put while
c's router was gone are counted by their replay.
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading
import time

import pytest
from railgrip.services.shard import owner

from railgrip.io import keys as K
from railgrip.io.bus import Bus, BusOptions
from railgrip.io.codec import decode
from railgrip.records import AdhesionEstimate, ServiceStats
from tests.conftest import REPO, STARTUP_S, free_port, wait_alive, wait_until
from tests.e2e.test_faults import table_pids

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

FLEET = "fo"
TRAIN = "ref-step"
STEP = REPO / "recordings" / "step_full.mcap"
TRACK = REPO / "recordings" / "step_full.track.npz"
#: the recording's odometry offset [m] and scale error [-] (recordings/README.md), and the
#: farthest chainage of the run [m]: the offset at a window lies between OFFSET_M and
#: OFFSET_M + SCALE * END_M
OFFSET_M, SCALE, END_M = 5.0, 0.005, 700.0
#: the very-low stretch of step_full (from ~350 m to the end, ~650 m; test_faults) [m]
VLOW_FROM_M, VLOW_TO_M = 400.0, 550.0
RATE = 3.0


def stats(bus, name: str, instance: str, fleet: str = FLEET) -> ServiceStats | None:
    replies = bus.get(K.stats_key(fleet, name, instance), 2.0)
    return decode(replies[0][1], ServiceStats) if replies else None


def plausible(offset_m: float | None) -> bool:
    """Whether a window's synchronisation offset [m] is the recording's (1 m of slack)."""
    return offset_m is not None and OFFSET_M - 1.0 < offset_m < OFFSET_M + SCALE * END_M + 1.0


def synced(path) -> bool:
    """Whether the state file ``path`` has the train synchronised."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    rows = [r for r in doc["trains"] if r["train"] == TRAIN]
    return bool(rows) and plausible(rows[0]["sync"]["fine"]["a"])


def runs(estimates: list[AdhesionEstimate]) -> list[list[AdhesionEstimate]]:
    """The estimates in arrival order cut where ``seq`` starts again at 0 (a new owner's
    estimator)."""
    out: list[list[AdhesionEstimate]] = []
    for e in estimates:
        if e.seq == 0 or not out:
            out.append([])
        out[-1].append(e)
    return out


def test_a_killed_workers_train_moves_to_the_survivor_with_its_state_and_back(
    zenoh_router, bus, spawn, tmp_path
):
    assert owner(TRAIN, [0, 1]) == 1 and owner(TRAIN, [0]) == 0
    sync_dir = tmp_path / "sync"
    sync_dir.mkdir()
    common = ["--fleet", FLEET]
    tracks = ["--tracks", str(TRACK)]

    def lsq(i: int, tag: str):
        return spawn.railgrip(
            "lsq",
            zenoh_router,
            *common,
            "--instance",
            f"lsq-{i}",
            "--shard",
            f"{i}/2",
            "--state-dir",
            str(sync_dir),
            "--state-interval",
            "0.5",
            *tracks,
            tag=tag,
        )

    got: list[tuple[float, AdhesionEstimate]] = []
    lock = threading.Lock()

    def on_estimate(_key: str, payload: bytes) -> None:
        with lock:
            got.append((time.monotonic(), decode(payload, AdhesionEstimate)))

    def since(t: float) -> list[AdhesionEstimate]:
        with lock:
            return [e for u, e in got if u > t]

    sub = bus.subscribe(K.adhesion_key(FLEET, TRAIN), on_estimate)
    gone: list[float] = []  # when worker 1's member token went, as this session saw it
    member1 = f"{K.shard_key(FLEET, 'lsq')}/member/1/"
    watcher = bus.watch_tokens(
        f"{K.shard_key(FLEET, 'lsq')}/**",
        lambda key, alive: (
            gone.append(time.monotonic()) if key.startswith(member1) and not alive else None
        ),
    )
    procs = {
        "kbf": spawn.railgrip("kbf", zenoh_router, *common, "--instance", "kbf", tag="kbf"),
        "lsq-0": lsq(0, "lsq0"),
        "lsq-1": lsq(1, "lsq1"),
        "aggregator": spawn.railgrip(
            "aggregator", zenoh_router, *common, "--instance", "agg", *tracks, tag="agg"
        ),
    }
    for (name, inst), proc in zip(
        [("kbf", "kbf"), ("lsq", "lsq-0"), ("lsq", "lsq-1"), ("aggregator", "agg")],
        procs.values(),
        strict=True,
    ):
        wait_alive(bus, K.liveliness_key(FLEET, name, inst), proc)
    replay = spawn.railgrip(
        "replay", zenoh_router, str(STEP), "--loop", "--rate", str(RATE), *common, tag="replay"
    )
    watch = [replay, procs["kbf"], procs["lsq-0"], procs["aggregator"]]

    # worker 1 serves the train and has written its synchronisation
    wait_until(lambda: synced(sync_dir / "1.json"), STARTUP_S, "worker 1's state", watch=watch)
    wait_until(lambda: since(0.0), 30, "worker 1's estimates", watch=watch)

    # kill -9 the owner
    procs["lsq-1"].popen.kill()
    t_kill = time.monotonic()
    procs["lsq-1"].popen.wait(10)

    def taken():
        s = stats(bus, "lsq", "lsq-0")
        return s is not None and s.extra.get("trains_taken", 0) >= 1 and s

    s0 = wait_until(taken, 10, "the survivor's take-over", watch=watch)
    t_taken = time.monotonic()
    wait_until(lambda: gone, 10, "worker 1's member token gone")
    # the survivor's estimator: a new run of seq from 0 (worker 1's last estimates may still
    # arrive after the kill)
    first = wait_until(
        lambda: [e for e in since(t_kill) if e.seq == 0], 30, "the survivor's first estimate"
    )[0]
    t_first = time.monotonic()
    assert s0.extra["trains_taken"] == 1 and not s0.extra.get("trains_released")
    # restored from worker 1's file: synchronised from its first window (a fresh estimator
    # needs 150 m of coarse acquisition, 7.5 s at 20 m/s, more than its first 5 s window)
    assert stats(bus, "lsq", "lsq-0").extra["sync_restored"] == 1
    assert plausible(first.features["sync_offset_m"]), first.features

    # worker 1 comes back and takes its train back (the survivor releases it first)
    t_restart = time.monotonic()
    back = lsq(1, "lsq1b")
    wait_alive(bus, K.liveliness_key(FLEET, "lsq", "lsq-1"), back)
    t_back = time.monotonic()
    watch.append(back)

    def released():
        s = stats(bus, "lsq", "lsq-0")
        return s is not None and s.extra.get("trains_released", 0) >= 1 and s

    s0 = wait_until(released, 10, "the survivor's release", watch=watch)
    assert s0.extra["trains_released"] == 1
    again = wait_until(
        lambda: [e for e in since(t_back) if e.seq == 0], 30, "worker 1's estimates again"
    )[0]
    assert plausible(again.features["sync_offset_m"]), again.features
    s1 = stats(bus, "lsq", "lsq-1")
    assert s1.extra["sync_restored"] == 1  # from the survivor's entry, written at its release

    # the very-low stretch in the picture
    def stretch_vlow():
        segs = [decode(p) for _, p in bus.get(f"railgrip/{FLEET}/network/**", 5.0)]
        core = [s for s in segs if s.from_m >= VLOW_FROM_M and s.to_m <= VLOW_TO_M]
        return core and all(s.adhesion_class == "vlow" for s in core)

    wait_until(stretch_vlow, 30, "the very-low stretch in the picture", watch=watch)
    replay.stop(signal.SIGINT)

    # no frame range served twice: one run per tenure, each after the previous one
    with lock:
        estimates = [e for _, e in got]
    tenures = runs(estimates)
    assert len(tenures) >= 3  # worker 1, the survivor, worker 1 again
    for run in tenures:
        assert [e.seq for e in run] == list(range(len(run)))
        assert all(b.t_ns > a.t_ns for a, b in zip(run, run[1:], strict=False))
    frame_ns = 1e9 / 100.0  # 100 Hz
    for prev, nxt in zip(tenures, tenures[1:], strict=False):
        start = nxt[0].t_ns - nxt[0].window_s * 1e9
        assert start >= prev[-1].t_ns - frame_ns, (prev[-1], nxt[0])
    for name in ("lsq-0", "lsq-1"):
        s = stats(bus, "lsq", name)
        assert set(s.rejected) <= {"shard_moved"}, s.rejected
    took = re.findall(
        r"took 1 train\(s\), released 0 \(of \d+ seen\), (\d+) ms after", procs["lsq-0"].stderr
    )
    print(
        f"\nlsq failover: survivor's hand-over {took} ms after the token went; "
        f"kill -> member token gone {gone[0] - t_kill:.3f} s, -> survivor's "
        f"take-over seen {t_taken - t_kill:.2f} s (stats poll), "
        f"-> its first estimate {t_first - t_kill:.2f} s (the 5 s window refills at {RATE:g}x); "
        f"restart -> token {t_back - t_restart:.1f} s"
    )
    sub.undeclare()
    watcher.undeclare()


def test_three_hosts_one_router_killed_the_trains_that_reach_another_carry_on(spawn, tmp_path):
    # hosts a, b, c, each its own `railgrip up --host`: kbf and the ref-step replay on b,
    # worker 1 (the owner of ref-step) and a replay of ref-vlow on c, worker 0 and the
    # aggregator on a, this test's session on a
    assert owner(TRAIN, [0, 1]) == 1
    fleet = FLEET + "-mesh"
    a, b, c = (f"tcp/127.0.0.1:{free_port()}" for _ in range(3))
    sync = tmp_path / "sync"
    lsq_args = ["--state-dir", str(sync), "--state-interval", "0.5", "--tracks", str(TRACK)]
    pipeline = tmp_path / "hosts.toml"
    pipeline.write_text(
        f"fleet = {json.dumps(fleet)}\n"
        + "".join(
            f"[[host]]\nname = {json.dumps(n)}\nlisten = {json.dumps(e)}\n"
            for n, e in (("a", a), ("b", b), ("c", c))
        )
        + '[[service]]\nname = "kbf"\nhost = "b"\n'
        + '[[service]]\nname = "lsq"\nworkers = 2\nhost = ["a", "c"]\n'
        + f"args = {json.dumps(lsq_args)}\n"
        + '[[service]]\nname = "aggregator"\nhost = "a"\n'
        + f"args = {json.dumps(['--tracks', str(TRACK)])}\n"
    )  # fmt: skip
    ups = {
        h: spawn("-m", "railgrip.cli", "up", str(pipeline), "--host", h, "--no-standby",
                 "--data", str(tmp_path / f"data-{h}"), tag=f"up-{h}")
        for h in ("a", "b", "c")
    }  # fmt: skip

    def replay(name: str, endpoint: str):
        rec = REPO / "recordings" / f"{name}_full.mcap"
        return spawn.railgrip("replay", endpoint, str(rec), "--loop", "--rate", str(RATE),
                              "--fleet", fleet, tag=f"replay-{name}")  # fmt: skip

    got: list[tuple[float, AdhesionEstimate]] = []
    lock = threading.Lock()

    def on_estimate(_key: str, payload: bytes) -> None:
        with lock:
            got.append((time.monotonic(), decode(payload, AdhesionEstimate)))

    def first_run_after(t: float) -> list[AdhesionEstimate]:
        with lock:
            return [e for u, e in got if u > t and e.seq == 0]

    for up in ups.values():
        up.wait_output("router ready", timeout_s=STARTUP_S, stream="stderr")
    opts = BusOptions(connect=(a,), fleet=fleet, instance="pytest", wait_router_s=STARTUP_S)
    with Bus.open(opts) as bus:
        sub = bus.subscribe(K.adhesion_key(fleet, TRAIN), on_estimate)
        watch = list(ups.values())
        for name, inst in [("kbf", "kbf"), ("lsq", "lsq-0"), ("lsq", "lsq-1"),
                           ("aggregator", "aggregator")]:  # fmt: skip
            key = K.liveliness_key(fleet, name, inst)
            wait_until(lambda k=key: bus.alive(k, 1.0), STARTUP_S, key, watch=watch)
        step, vlow = replay("step", b), replay("vlow", c)
        watch += [step, vlow]

        def counted(name: str) -> object:
            s = stats(bus, "lsq", "lsq-0", fleet)
            return s is not None and s.extra.get(name, 0) >= 1 and s

        wait_until(lambda: first_run_after(0.0), STARTUP_S, "worker 1's estimates", watch=watch)
        wait_until(lambda: synced(sync / "1.json"), 60, "worker 1's state", watch=watch)
        router_c = wait_until(lambda: table_pids(ups["c"].stdout).get("router"), 10, "c's table")
        os.kill(router_c, signal.SIGKILL)  # host c's router; its `up` starts it again
        t_kill = time.monotonic()
        wait_until(lambda: counted("trains_taken"), 10, "worker 0 takes ref-step")
        t_taken = time.monotonic()
        # c's `up` starts its router again within a second: worker 1, cut off meanwhile,
        # takes ref-step back once worker 0 has released it (worker 0's window, 5 s of data,
        # may not have filled in between)
        s0 = wait_until(lambda: counted("trains_released"), 60, "worker 0 lets go", watch=watch)
        assert s0.extra["trains_taken"] == s0.extra["trains_released"] == 1
        assert "no router" in ups["c"].stderr  # worker 1 said it was cut off
        # ref-step's estimates carry on, synchronised from the state handed over
        after = wait_until(lambda: first_run_after(t_kill), 30, "ref-step's estimates again")
        assert all(plausible(e.features["sync_offset_m"]) for e in after), after

        def stretch_vlow():
            segs = [decode(p) for _, p in bus.get(f"railgrip/{fleet}/network/**", 5.0)]
            core = [s for s in segs if s.from_m >= VLOW_FROM_M and s.to_m <= VLOW_TO_M]
            return core and all(s.adhesion_class == "vlow" for s in core)

        wait_until(stretch_vlow, 30, "the very-low stretch in the picture", watch=watch)
        # what c's router cost is counted: the ref-vlow frames put while it was gone
        assert step.stop(signal.SIGINT) == 128 + signal.SIGINT
        assert vlow.stop(signal.SIGINT) == 128 + signal.SIGINT
        lost = re.search(r"replay: (\d+) of (\d+) messages not delivered", vlow.stdout)
        assert lost and int(lost.group(1)) > 0, vlow.stdout
        assert "not delivered" not in step.stdout, step.stdout
        sub.undeclare()
        bus.close()
    for up in ups.values():
        assert up.stop(signal.SIGINT, timeout_s=60) == 0, up.stderr

    with lock:
        estimates = [e for _, e in got]
    tenures = runs(estimates)
    assert len(tenures) >= 2  # worker 1, then the holders after the kill
    for run in tenures:
        assert [e.seq for e in run] == list(range(len(run)))
    for prev, nxt in zip(tenures, tenures[1:], strict=False):
        assert nxt[0].t_ns - nxt[0].window_s * 1e9 >= prev[-1].t_ns - 1e7, (prev[-1], nxt[0])
    print(
        f"\nhost c's router killed: worker 0 took ref-step {t_taken - t_kill:.2f} s after; "
        f"ref-vlow lost {lost.group(1)} of {lost.group(2)} frames"
    )
