"""Shards by rule (railgrip.services.shard): the hash rule's invariants over the live set
(only a dead worker's trains move; balance against the binomial closed form), the membership
tokens, the --shard option, sharded services on an in-memory bus (each train served once,
trains moving to a survivor and back, a joiner waiting for the owner's release), and the
launcher's ``workers = N``."""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import threading
from collections import Counter

import pytest
from railgrip.services import shard

from railgrip.errors import ConfigError, MessageError
from railgrip.io.bus import BusOptions
from railgrip.io.keys import adhesion_key, creep_key, sensors_key
from railgrip.orchestrate import launch
from tests.conftest import REPO, FakeBus, wait_until

TRAINS = [f"t{i:04d}" for i in range(2000)]


def test_every_train_has_exactly_one_owner_among_the_workers():
    for n in (1, 2, 3, 5):
        shards = [shard.Shard(i, n) for i in range(n)]
        for t in TRAINS[:300]:
            assert [s.owns(t) for s in shards].count(True) == 1


def test_the_owner_is_the_largest_blake2b_weight():
    # an independent statement of the rule: the worker whose 64-bit blake2b of "w/train" is
    # the largest
    for t in TRAINS[:50]:
        w = [hashlib.blake2b(f"{i}/{t}".encode(), digest_size=8).digest() for i in range(4)]
        assert shard.owner(t, 4) == max(range(4), key=lambda i: w[i])


def test_the_trains_spread_evenly():
    for n in (2, 3):
        counts = Counter(shard.owner(t, n) for t in TRAINS)
        # 2000 trains: a binomial share's standard deviation is at most 22; 4 of them
        assert all(abs(c - len(TRAINS) / n) < 90 for c in counts.values()), counts


def test_taking_a_worker_out_moves_only_its_trains_spread_over_the_others():
    before = {t: shard.owner(t, 3) for t in TRAINS}
    after = {t: shard.owner(t, [0, 2]) for t in TRAINS}
    moved = [t for t in TRAINS if before[t] != after[t]]
    assert moved == [t for t in TRAINS if before[t] == 1]
    got = Counter(after[t] for t in moved)
    assert abs(got[0] - got[2]) < 0.15 * len(moved), got


def test_the_owner_is_the_same_in_another_process():
    code = (
        "from railgrip.services.shard import owner;"
        "print(''.join(str(owner(f't{i:04d}', 3)) for i in range(200)))"
    )
    seen = {
        subprocess.run(
            [sys.executable, "-c", code],
            cwd=REPO,
            env={"PYTHONHASHSEED": seed, "PATH": "/usr/bin:/bin"},
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        for seed in ("1", "2")
    }
    assert seen == {"".join(str(shard.owner(t, 3)) for t in TRAINS[:200])}


@pytest.mark.parametrize("text", ["2/2", "0/0", "-1/2", "a/b", "1", "1/2/3", ""])
def test_bad_shards_are_refused(text):
    with pytest.raises(argparse.ArgumentTypeError, match="--shard"):
        shard.parse_shard(text)


def test_a_shard_parses_and_prints():
    s = shard.parse_shard(" 1/3 ")
    assert (s.index, s.count, str(s)) == (1, 3, "1/3")


def test_a_shard_takes_every_trains_key_and_not_a_list_too():
    s = shard.Shard(0, 2)
    assert shard.train_inputs(creep_key, "f", ["*"], s) == [creep_key("f", "*")]
    assert shard.train_inputs(creep_key, "f", ["A", "B"], None) == [
        creep_key("f", "A"),
        creep_key("f", "B"),
    ]
    with pytest.raises(ConfigError, match="both choose the trains"):
        shard.train_inputs(creep_key, "f", ["A"], s)


def test_the_intake_filter_reads_the_train_from_the_key():
    m = shard.ShardMember(shard.Shard(1, 2), "echo", "f")
    m._filter = (shard.View(frozenset({0, 1}), True), {})
    for t in TRAINS[:100]:
        got = m.admit(creep_key("f", t))
        assert got == (None if shard.owner(t, 2) == 1 else "not_mine")
    assert m.admit("railgrip/f/network/r/3") == "not_mine"
    assert m.admit("railgrip/f/train/x") == "not_mine"
    assert set(m.trains) == set(TRAINS[:100])  # every train seen, for the hand-over
    m._filter = (shard.View(frozenset({0, 1}), False), {})  # not acknowledged: nothing
    assert all(m.admit(creep_key("f", t)) == "not_mine" for t in TRAINS[:100])


# --------------------------------------------------------------------------------------
# Ownership over the live set
# --------------------------------------------------------------------------------------

IDS = [f"T{i}" for i in range(1000)]


def test_only_the_dead_workers_trains_move_and_come_back():
    for n, dead in ((2, 0), (3, 1), (4, 3)):
        alive = [w for w in range(n) if w != dead]
        before = {t: shard.owner(t, range(n)) for t in IDS}
        after = {t: shard.owner(t, alive) for t in IDS}
        moved = {t for t in IDS if before[t] != after[t]}
        assert moved == {t for t in IDS if before[t] == dead}
        # each moves to the worker second for it: the largest weight among the others
        for t in moved:
            assert after[t] == max(alive, key=lambda w: shard.weight(w, t))
        assert {t: shard.owner(t, range(n)) for t in IDS} == before  # back when it returns


def test_the_trains_are_balanced_within_four_binomial_deviations():
    # each of 1000 ids lands on each of n workers with probability 1/n (independent 64-bit
    # weights): the count is binomial(1000, 1/n), standard deviation sqrt(1000 p (1 - p))
    for n in (2, 3, 5):
        p = 1 / n
        sd = (len(IDS) * p * (1 - p)) ** 0.5  # 15.8, 14.9, 12.6
        counts = Counter(shard.owner(t, n) for t in IDS)
        assert set(counts) == set(range(n))
        assert all(abs(c - len(IDS) * p) < 4 * sd for c in counts.values()), (n, counts)
    # a dead worker's share spreads over the survivors the same way: binomial(k, 1/2)
    mine = [t for t in IDS if shard.owner(t, 3) == 1]
    got = Counter(shard.owner(t, [0, 2]) for t in mine)
    assert abs(got[0] - len(mine) / 2) < 4 * (len(mine) / 4) ** 0.5, got


def test_moves_lists_the_trains_taken_and_released():
    v2 = shard.View(frozenset({0, 1}), True)
    v1 = shard.View(frozenset({1}), True)
    taken, released = shard.moves(IDS, v2, v1, me=1)
    assert set(taken) == {t for t in IDS if shard.owner(t, 2) == 0} and released == []
    taken, released = shard.moves(IDS, v1, v2, me=1)
    assert taken == [] and set(released) == {t for t in IDS if shard.owner(t, 2) == 0}
    # a worker not acknowledged owns nothing
    taken, released = shard.moves(IDS, shard.View(frozenset({0, 1}), False), v2, me=0)
    assert set(taken) == {t for t in IDS if shard.owner(t, 2) == 0} and released == []


def test_membership_follows_member_and_ack_tokens():
    p = "railgrip/f/shard/lsq"
    m = shard.Membership(1, "n1")
    assert m.live() == {1} and m.acknowledged() and not m.twin()
    m.update(f"{p}/member/0/n0", True)
    assert m.live() == {0, 1} and not m.acknowledged()  # worker 0 has not released yet
    m.update(f"{p}/ack/n0/n1", True)
    assert m.acknowledged()
    m.update(f"{p}/member/1/n1b", True)  # a second process with index 1
    assert m.twin()
    m.update(f"{p}/member/1/n1b", False)
    m.update(f"{p}/member/0/n0", False)  # worker 0 died: its token and its acks go
    assert m.live() == {1} and m.acks == set() and m.acknowledged()
    m.update(f"{p}/member/0/n0c", True)  # it came back: a new incarnation, no ack yet
    assert not m.acknowledged()
    m.update(f"{p}/member/1/n1", False)  # our own token never goes while we run
    assert m.live() == {0, 1}


# --------------------------------------------------------------------------------------
# Sharded services on an in-memory bus
# --------------------------------------------------------------------------------------


def echo_worker(i: int, n: int, handover=None, step=None):
    def echo(state, payload):
        return state, [(adhesion_key("f", payload.decode()), f"{i}".encode())]

    return shard.service(
        shard.Shard(i, n),
        "echo",
        BusOptions(fleet="f", instance=f"echo-{i}"),
        inputs=shard.train_inputs(creep_key, "f", ["*"], shard.Shard(i, n)),
        step=step or echo,
        decoder=lambda _k, p: p,
        track_seq=False,
        handover=handover,
    )


def test_sharded_workers_on_one_bus_serve_each_train_once():
    bus = FakeBus()
    workers = [echo_worker(i, 2).start(bus) for i in range(2)]
    try:
        assert all(w.shard.ready for w in workers)
        trains = TRAINS[:40]
        for t in trains:
            assert bus.deliver(creep_key("f", t), t.encode()) == 2  # both subscribe to all
        for w in workers:
            w.stop()
        got = Counter(k for k, _ in bus.on("railgrip/f/train/"))
        assert got == Counter(adhesion_key("f", t) for t in trains)  # once each, all of them
        stats = [w.engine.snapshot() for w in workers]
        mine = [sum(shard.owner(t, 2) == i for t in trains) for i in range(2)]
        assert [s.received for s in stats] == mine and 0 < mine[0] < len(trains)
        assert [s.extra["not_mine"] for s in stats] == [len(trains) - m for m in mine]
    finally:
        for w in workers:
            w.stop(abort=True)


def served_by(bus: FakeBus, train: str) -> list[str]:
    return [p.decode() for k, p in bus.on(adhesion_key("f", train))]


def drained(w):
    return lambda: w.engine.received == w.engine.published


def test_a_stopped_workers_trains_move_to_the_survivor_and_back_when_it_returns():
    bus = FakeBus()
    calls = []
    trains = TRAINS[:40]
    of0 = [t for t in trains if shard.owner(t, 2) == 0]

    def handover(state, mine):
        calls.append({t for t in trains if mine(t)})
        return state

    w0 = echo_worker(0, 2).start(bus)
    w1 = echo_worker(1, 2, handover=handover).start(bus)

    def feed():
        for t in trains:
            bus.deliver(creep_key("f", t), t.encode())

    w0b = None
    try:
        feed()
        assert w0.stop() == 0  # leaves after its on_stop: worker 1 takes its trains
        wait_until(lambda: w1.engine.extra["trains_taken"] == len(of0), 10, "the take")
        feed()
        wait_until(drained(w1), 10, "worker 1 drained")
        w0b = echo_worker(0, 2).start(bus)  # back: worker 1 releases them first
        assert w0b.shard.ready and w1.engine.extra["trains_released"] == len(of0)
        feed()
        for w in (w0b, w1):
            wait_until(drained(w), 10, "drained")
        for t in trains:
            want = ["0", "1", "0"] if t in of0 else ["1", "1", "1"]
            assert served_by(bus, t) == want, t  # once per round, by one worker
        assert calls[-1] == set(trains) - set(of0) and calls[-2] == set(trains)
        assert w1.engine.rejected == {}
    finally:
        for w in (w0, w1, w0b):
            if w is not None:
                w.stop(abort=True)


def test_a_joining_worker_waits_until_the_owner_has_released_its_trains():
    bus = FakeBus()
    gate = threading.Event()

    def slow(state, payload):
        gate.wait()  # worker 0 busy with a queued sample of every train
        return state, [(adhesion_key("f", payload.decode()), b"0")]

    w0 = echo_worker(0, 2, step=slow).start(bus)
    trains = TRAINS[:20]
    started = []
    try:
        for t in trains:
            bus.deliver(creep_key("f", t), t.encode())
        joiner = threading.Thread(target=lambda: started.append(echo_worker(1, 2).start(bus)))
        joiner.start()
        # worker 0 sees worker 1's token; its hand-over is queued behind the samples
        wait_until(lambda: w0.shard._filter[0].live == {0, 1}, 10, "the join seen")
        assert not started and not w0.engine.extra["trains_released"]  # not acknowledged
        gate.set()
        joiner.join()
        w1 = started[0]
        assert w1.shard.ready
        for t in trains:
            bus.deliver(creep_key("f", t), t.encode())
        for w in (w0, w1):
            wait_until(drained(w), 10, "drained")
        for t in trains:
            second = "0" if shard.owner(t, 2) == 0 else "1"
            assert served_by(bus, t) == ["0", second]
    finally:
        gate.set()
        for w in [w0, *started]:
            w.stop(abort=True)


def test_a_sample_queued_before_a_hand_over_is_not_served_after_it():
    m = shard.ShardMember(shard.Shard(0, 2), "echo", "f")
    theirs = next(t for t in TRAINS if shard.owner(t, 2) == 1)  # 0's alone, 1's with 1 alive
    key = creep_key("f", theirs)
    m._wview = shard.View(frozenset({0}), True)
    m.check(key)  # served
    m._wview, m._wverdicts = shard.View(frozenset({0, 1}), True), {}  # applied the join
    with pytest.raises(MessageError, match="handed to another worker") as err:
        m.check(key)
    assert err.value.reason == "shard_moved"


def test_workers_without_shards_share_the_trains_by_the_rule():
    services = [{"name": "lsq", "workers": 3}, {"name": "kbf", "workers": 2}, {"name": "web"}]
    p = launch.parse_pipeline({"service": services})
    cmds = launch.plan(p)[1:]
    shards = [c[c.index("--shard") + 1] for c in cmds[:5]]
    assert shards == ["0/3", "1/3", "2/3", "0/2", "1/2"] and "--shard" not in cmds[5]
    assert all("--trains" not in c for c in cmds)
    launch.check_service_args(p)  # lsq and kbf take --shard
    parser = argparse.ArgumentParser()
    from railgrip.services import lsq

    lsq.configure(parser)
    assert parser.parse_args(cmds[1][2:]).shard == shard.Shard(1, 3)
    agg = launch.parse_pipeline({"service": [{"name": "aggregator", "workers": 2}]})
    with pytest.raises(ConfigError, match="--shard"):  # a service without shards says so
        launch.check_service_args(agg)
    assert sensors_key("f", "*") in shard.train_inputs(sensors_key, "f", ["*"], shard.Shard(0, 1))


class Side:
    """One worker's view of a shared FakeBus, with its own router (``up``) and tokens its
    router does not know yet (``hidden``, left out of ``alive``)."""

    def __init__(self, bus: FakeBus):
        self._bus, self.up, self.hidden = bus, True, set()

    def __getattr__(self, name):
        return getattr(self._bus, name)

    def connected(self) -> bool:
        return self.up

    def alive(self, key_expr: str, timeout_s: float = 2.0) -> list[str]:
        return [k for k in self._bus.alive(key_expr, timeout_s) if k not in self.hidden]


def test_a_worker_cut_from_its_router_serves_nothing_and_joins_again_when_back():
    bus = FakeBus()
    s0, s1 = Side(bus), Side(bus)
    gate = threading.Event()
    gate.set()

    def gated(state, payload):
        gate.wait()
        return state, [(adhesion_key("f", payload.decode()), b"0")]

    w0, w1 = echo_worker(0, 2, step=gated).start(s0), echo_worker(1, 2).start(s1)
    trains = TRAINS[:30]
    of1 = [t for t in trains if shard.owner(t, 2) == 1]
    m0 = f"{w0.shard.prefix}/member/0/{w0.shard.nonce}"
    m1 = f"{w1.shard.prefix}/member/1/{w1.shard.nonce}"

    def feed():
        for t in trains:
            bus.deliver(creep_key("f", t), t.encode())

    try:
        feed()
        # worker 1's router goes: each sees the other's token go
        s1.up = False
        w1.shard._on_token(m0, False)
        w0.shard._on_token(m1, False)
        wait_until(lambda: w0.engine.extra["trains_taken"] == len(of1), 10, "0 takes 1's")
        wait_until(lambda: w1.engine.extra["trains_released"] == len(of1), 10, "1 lets go")
        feed()  # (a worker without a router gets nothing; this one would not serve it)
        wait_until(drained(w0), 10, "drained")
        # the router is back; worker 0, busy, has not released worker 1's trains yet
        gate.clear()
        bus.deliver(creep_key("f", trains[0]), trains[0].encode())
        s1.up = True
        w0.shard._on_token(m1, True)
        # worker 1 is told nothing: it reads the tokens alive itself once it has a router
        wait_until(lambda: w1.shard._seeded, 10, "worker 1 read the tokens alive again")
        assert w1.shard.members.live() == {0, 1}
        assert not w1.shard._target.ready  # no acknowledgement from worker 0 yet
        gate.set()
        wait_until(lambda: w1.shard._target.ready, 10, "worker 1 acknowledged again")
        assert w0.engine.extra["trains_released"] == len(of1)
        wait_until(lambda: w1.engine.extra["trains_taken"] == len(of1), 10, "1 takes back")
        feed()
        for w in (w0, w1):
            wait_until(drained(w), 10, "drained")
        for t in trains:
            want = ["1", "0", "1"] if t in of1 else ["0", "0", "0"]
            if t == trains[0]:
                want.insert(2, "0")
            assert served_by(bus, t) == want, t
    finally:
        gate.set()
        for w in (w0, w1):
            w.stop(abort=True)


def test_a_worker_back_from_an_isolation_waits_for_the_workers_it_saw_before():
    # its router restarted and has not learnt worker 0's token yet: worker 1 does not take
    # that for worker 0's death
    bus = FakeBus()
    s0, s1 = Side(bus), Side(bus)
    w0, w1 = echo_worker(0, 2).start(s0), echo_worker(1, 2).start(s1)
    m0 = f"{w0.shard.prefix}/member/0/{w0.shard.nonce}"
    m1 = f"{w1.shard.prefix}/member/1/{w1.shard.nonce}"
    try:
        s1.up = False
        w1.shard._on_token(m0, False)
        w0.shard._on_token(m1, False)
        wait_until(lambda: not w1.shard._target.ready, 10, "worker 1 isolated")
        s1.hidden = {k for k in bus.tokens if w0.shard.nonce in k.split("/")[-2:]}
        s1.up = True
        wait_until(lambda: w1.shard._seeded, 10, "worker 1 read the tokens alive again")
        assert w1.shard.members.live() == {1}  # alone, as far as its router knows
        assert not w1.shard._target.ready  # but it waits for worker 0
        w0.shard._on_token(m1, True)
        w1.shard._on_token(m0, True)  # worker 0's token reaches worker 1's router
        wait_until(lambda: w1.shard._target.ready, 10, "worker 1 acknowledged again")
        assert w1.shard._target.live == {0, 1}
    finally:
        for w in (w0, w1):
            w.stop(abort=True)
