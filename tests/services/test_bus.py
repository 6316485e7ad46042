"""Unit tests of the bus layer and the service framework, without a router.

make_config (endpoint checks, loopback rule, config files), the shared flags, SeqTracker
verdicts, the rate-limited log, the Engine (decode -> seq -> step -> outputs, counters) and
the threaded Service on an in-memory FakeBus (queue, queries, ticks, drain on stop), and the
pipeline file of ``railgrip up`` (parse, plan).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import threading
import time

import msgpack
import pytest
from railgrip.services import status
from railgrip.services.common import (
    Engine,
    RateLimitedLog,
    SeqTracker,
    SeqVerdict,
    Service,
    parse_trains,
    seq_verdict,
)

from railgrip.errors import ConfigError, MessageError
from railgrip.io import bus as busmod
from railgrip.io.bus import BusOptions, add_bus_arguments, make_config, parse_endpoint
from railgrip.io.codec import decode, encode
from railgrip.io.keys import adhesion_key, liveliness_key, stats_key
from railgrip.orchestrate import launch, supervise
from railgrip.orchestrate.supervise import Backoff, RestartPolicy
from railgrip.records import AdhesionEstimate, ServiceStats
from tests.conftest import key_matches, wait_until


def cfg(conf, key):
    return json.loads(conf.get_json(key))


def adhesion(seq: int, train: str = "T1", origin_ns: int = 0, mu: float = 0.3):
    return AdhesionEstimate(
        fleet="f",
        train=train,
        seq=seq,
        route="r1",
        direction=1,
        t_ns=seq * 1_000_000_000,
        window_s=5.0,
        from_m=0.0,
        to_m=100.0,
        speed_mps=30.0,
        adhesion_class="good",
        mu_estimate=mu,
        confidence=0.8,
        features={"z0": 1.0},
        origin_ns=origin_ns,
    )


# --------------------------------------------------------------------------------------
# make_config
# --------------------------------------------------------------------------------------


def test_make_config_client_defaults_are_loopback_and_quiet():
    conf = make_config()
    assert cfg(conf, "mode") == "client"
    assert cfg(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert cfg(conf, "listen/endpoints") == []
    assert cfg(conf, "scouting/multicast/enabled") is False
    assert cfg(conf, "scouting/gossip/enabled") is False
    assert cfg(conf, "scouting/delay") == 0
    # a lost router is tried again after 50 ms, then every 0.1 s (zenoh's own: 1 s to 4 s)
    assert cfg(conf, "connect/retry") == {
        "period_init_ms": 50,
        "period_max_ms": 100,
        "period_increase_factor": 2.0,
    }


def test_make_config_router_listens_where_told_and_connects_nowhere():
    conf = make_config(mode="router", listen=["tcp/127.0.0.1:17447"])
    assert cfg(conf, "mode") == "router"
    assert cfg(conf, "listen/endpoints") == ["tcp/127.0.0.1:17447"]
    assert cfg(conf, "connect/endpoints") == []


def test_make_config_router_without_listen_is_refused():
    with pytest.raises(ConfigError, match="router needs a listen endpoint"):
        make_config(mode="router")


@pytest.mark.parametrize(
    "endpoint, match",
    [
        ("foo", "not of the form"),
        ("tcp/127.0.0.1", "is not <host>:<port>"),
        ("tcp/127.0.0.1:99999", "port must be 1-65535"),
        ("tcp/127.0.0.1:0", "port must be 1-65535"),
        ("xyz/127.0.0.1:7447", "protocol 'xyz'"),
        ("tcp/10.0.0.5:7447", "not a loopback address"),
        ("tcp/0.0.0.0:7447", "not a loopback address"),
        ("tcp/[::]:7447", "not a loopback address"),
        ("tcp/example.com:7447", "not a loopback address"),
        ("", "non-empty"),
    ],
)
def test_make_config_rejects_bad_connect_endpoints(endpoint, match):
    with pytest.raises(ConfigError, match=match):
        make_config(connect=[endpoint])


@pytest.mark.parametrize(
    "endpoint", ["tcp/127.0.0.1:7447", "tcp/127.0.0.2:1", "tcp/[::1]:7447", "tcp/localhost:7447"]
)
def test_make_config_accepts_loopback(endpoint):
    assert cfg(make_config(connect=[endpoint]), "connect/endpoints") == [endpoint]


def test_listen_may_use_port_zero_but_not_a_public_address():
    conf = make_config(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[])
    assert cfg(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    with pytest.raises(ConfigError, match="listen endpoint 'tcp/0.0.0.0:0' is not a loopback"):
        make_config(mode="peer", listen=["tcp/0.0.0.0:0"])


def test_a_string_is_not_a_list_of_endpoints():
    with pytest.raises(ConfigError, match="list of strings"):
        make_config(connect="tcp/127.0.0.1:7447")


def test_unknown_mode_is_refused():
    with pytest.raises(ConfigError, match="mode must be one of"):
        make_config(mode="server")


def test_config_file_lifts_loopback_rule_and_keeps_its_endpoints(tmp_path):
    path = tmp_path / "client.json5"
    path.write_text(
        '{ mode: "peer", connect: { endpoints: ["tcp/router:7447"] },'
        " scouting: { multicast: { enabled: true }, gossip: { enabled: true } } }"
    )
    conf = make_config(config_file=path)
    assert cfg(conf, "mode") == "client"
    assert cfg(conf, "connect/endpoints") == ["tcp/router:7447"]
    # our safety settings win over the file's
    assert cfg(conf, "scouting/multicast/enabled") is False
    assert cfg(conf, "scouting/gossip/enabled") is False
    conf = make_config(config_file=path, connect=["tcp/10.1.2.3:7447"])
    assert cfg(conf, "connect/endpoints") == ["tcp/10.1.2.3:7447"]
    assert cfg(conf, "connect/retry") is None  # the file's own: zenoh's default here


class _FakeSession:
    """What Bus.put touches of a zenoh session."""

    def __init__(self, routers: list):
        self.routers, self.sent = routers, []
        self.info = self

    def routers_zid(self) -> list:
        return self.routers

    def put(self, key: str, payload: bytes, **_kw) -> None:  # a put without a publisher
        self.sent.append((key, payload))

    def declare_publisher(self, key: str, **_kw):
        session = self
        session.declared = getattr(session, "declared", []) + [key]

        class Publisher:
            def put(self, payload: bytes) -> None:
                session.sent.append((key, payload))

            def undeclare(self) -> None:
                session.undeclared = getattr(session, "undeclared", []) + [key]

        return Publisher()


def test_a_client_put_without_a_router_is_not_delivered():
    session = _FakeSession([])
    b = busmod.Bus(session, client=True)
    with pytest.raises(busmod.NotDelivered, match="no router session: k/1 not delivered"):
        b.put("k/1", b"x")
    assert session.sent == []
    session.routers.append("zid")
    b.put("k/1", b"y")
    assert session.sent == [("k/1", b"y")]
    # a peer's or a router's own session has no router to lose
    busmod.Bus(peer := _FakeSession([])).put("k/2", b"z")
    assert peer.sent == [("k/2", b"z")]


def test_a_key_put_to_again_gets_a_publisher_and_the_least_recently_used_goes(monkeypatch):
    monkeypatch.setattr(busmod, "MAX_PUBLISHERS", 2)
    session = _FakeSession(["zid"])
    b = busmod.Bus(session, client=True)
    for key in ("a", "b", "a", "a", "b", "c", "c", "a", "d"):
        b.put(key, key.encode())
    assert [k for k, _ in session.sent] == ["a", "b", "a", "a", "b", "c", "c", "a", "d"]
    assert session.declared == ["a", "b", "c"]  # on each key's second put; "d" once: none
    assert session.undeclared == ["a"] and b.publishers_evicted == 1  # "c" made room
    assert [k for k, _ in b._publishers] == ["b", "c"]


def test_missing_or_broken_config_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        make_config(config_file=tmp_path / "nope.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ConfigError, match="cannot be read"):
        make_config(config_file=bad)


def test_parse_endpoint_parts():
    ep = parse_endpoint("tcp/[::1]:7447#iface=lo")
    assert (ep.protocol, ep.host, ep.port, ep.is_loopback) == ("tcp", "::1", 7447, True)
    assert parse_endpoint("udp/192.168.1.2:9").is_loopback is False


def test_open_session_without_router_says_what_to_do():
    conf = make_config(connect=["tcp/127.0.0.1:1"])
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match="start a router"), busmod.open_session(conf, wait_s=0.2):
        pass
    assert 0.2 <= time.monotonic() - t0 < 3.0


# --------------------------------------------------------------------------------------
# Shared flags
# --------------------------------------------------------------------------------------


def test_bus_arguments_defaults_and_options():
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    args = p.parse_args([])
    opts = BusOptions.from_args(args)
    assert opts.connect is None and opts.fleet == "default" and opts.stats_interval_s == 2.0
    assert opts.instance.endswith(f"-{os.getpid()}")
    assert cfg(opts.config(), "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    args = p.parse_args(
        ["--connect", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2", "--fleet", "f"]
        + ["--instance", "a-1", "--stats-interval", "0.5"]
    )
    opts = BusOptions.from_args(args)
    assert opts.connect == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")
    assert (opts.fleet, opts.instance, opts.stats_interval_s) == ("f", "a-1", 0.5)


@pytest.mark.parametrize(
    "argv", [["--fleet", "a/b"], ["--instance", "x*"], ["--stats-interval", "0"]]
)
def test_bus_arguments_reject_bad_values(argv, capsys):
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    with pytest.raises(SystemExit):
        p.parse_args(argv)
    assert "error" in capsys.readouterr().err


def test_tool_flags_have_no_instance():
    p = argparse.ArgumentParser()
    add_bus_arguments(p, service=False)
    args = p.parse_args(["--fleet", "x"])
    assert not hasattr(args, "instance") and BusOptions.from_args(args).fleet == "x"


def test_parse_trains():
    assert parse_trains("T1,T2") == ["T1", "T2"]
    assert parse_trains("*") == ["*"]
    with pytest.raises(argparse.ArgumentTypeError):
        parse_trains("T1,,T2")


# --------------------------------------------------------------------------------------
# SeqTracker
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "last, seq, kind, missing, accepted",
    [
        (None, 7, "first", 0, True),
        (4, 5, "ok", 0, True),
        (4, 8, "gap", 3, True),
        (4, 4, "duplicate", 0, False),
        (4, 2, "out_of_order", 0, False),
        (4, 0, "restart", 0, True),
        (0, 0, "duplicate", 0, False),
    ],
)
def test_seq_verdict(last, seq, kind, missing, accepted):
    v = seq_verdict(last, seq)
    assert v == SeqVerdict(kind, missing)
    assert v.accepted is accepted
    assert v.reason == (None if accepted else kind)


def test_seq_tracker_is_per_key_and_remembers_only_accepted():
    t = SeqTracker()
    kinds = [t.check("a", s).kind for s in (0, 1, 1, 3, 2, 4)]
    assert kinds == ["first", "ok", "duplicate", "gap", "out_of_order", "ok"]
    assert t.last("a") == 4
    assert t.check("b", 1).kind == "first"  # another stream has its own history
    assert t.check("a", 0).kind == "restart" and t.last("a") == 0
    assert len(t) == 2


def test_rate_limited_log_holds_back_repeats(caplog):
    now = [0.0]
    rl = RateLimitedLog(logging.getLogger("t.rl"), every_s=10.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, "t.rl"):
        assert rl.event("malformed", "first") is True
        assert rl.event("malformed", "second") is False
        assert rl.event("duplicate", "other reason") is True
        now[0] = 10.5
        assert rl.event("malformed", "third") is True
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["first", "other reason", "third (1 more since the last report)"]


# --------------------------------------------------------------------------------------
# Engine (no threads, no zenoh)
# --------------------------------------------------------------------------------------


def sum_step(state, msg):
    """Test step: state = sum of mu; one output per input, echoing it under test/<train>."""
    if msg.mu_estimate is not None and msg.mu_estimate > 1.0:
        raise MessageError("implausible_mu", f"mu {msg.mu_estimate} > 1")
    if msg.mu_estimate == 0.5:
        raise ZeroDivisionError("boom")
    return state + msg.mu_estimate, [(f"test/{msg.train}", msg)]


def make_engine(step=sum_step, state=0.0, **kw):
    published = []
    engine = Engine(
        "echo",
        "f",
        "i1",
        step=step,
        state=state,
        publish=lambda k, d: published.append((k, d)),
        decoder=lambda _k, p: decode(p, AdhesionEstimate),
        **kw,
    )
    return engine, published


def test_engine_steps_publishes_and_counts():
    engine, published = make_engine()
    key = adhesion_key("f", "T1")
    for seq in (0, 1, 4):
        engine.feed(key, encode(adhesion(seq)))
    assert engine.state == pytest.approx(0.9)
    assert [k for k, _ in published] == ["test/T1"] * 3
    assert decode(published[2][1]) == adhesion(4)
    s = engine.snapshot()
    assert (s.received, s.published, s.gaps, s.rejected) == (3, 3, 2, {})
    assert s.fleet == "f" and s.service == "echo" and s.instance == "i1"


def test_engine_rejects_with_reasons_and_keeps_state():
    engine, published = make_engine()
    key = adhesion_key("f", "T1")
    engine.feed(key, encode(adhesion(0)))
    engine.feed(key, b"\xc1 not msgpack")  # malformed
    engine.feed(key, msgpack.packb([1, 2]))  # malformed: not a map
    engine.feed(
        key,
        encode(
            ServiceStats(
                fleet="f",
                service="s",
                instance="i",
                seq=0,
                t_ns=0,
                uptime_s=0.0,
                received=0,
                published=0,
            )
        ),
    )  # wrong_type
    engine.feed(key, encode(adhesion(0)))  # duplicate
    engine.feed(key, encode(adhesion(2, mu=2.0)))  # step rejects: implausible_mu
    engine.feed(key, encode(adhesion(3, mu=0.5)))  # step bug: internal_error
    engine.feed(key, encode(adhesion(1)))  # out of order (3 was accepted by the tracker)
    engine.feed(key, encode(adhesion(4)))  # fine
    assert engine.state == pytest.approx(0.6)
    assert len(published) == 2
    s = engine.snapshot()
    assert s.received == 9 and s.published == 2
    assert s.rejected == {
        "malformed": 2,
        "wrong_type": 1,
        "duplicate": 1,
        "implausible_mu": 1,
        "internal_error": 1,
        "out_of_order": 1,
    }
    assert s.gaps == 1  # 1 missing between 0 and 2


def test_engine_without_seq_tracking_passes_duplicates():
    engine, published = make_engine(track_seq=False)
    for _ in range(3):
        engine.feed("k", encode(adhesion(0)))
    assert len(published) == 3 and engine.snapshot().rejected == {}


def test_engine_output_that_cannot_be_encoded_is_output_invalid():
    engine, published = make_engine(step=lambda s, m: (s + 1, [("test/x", object())]))
    engine.feed("k", encode(adhesion(0)))
    engine.feed("k", encode(adhesion(1)))
    assert published == [] and engine.state == 0
    assert engine.snapshot().rejected == {"output_invalid": 2}


def test_engine_step_must_return_a_pair():
    engine, _ = make_engine(step=lambda s, m: s)
    engine.feed("k", encode(adhesion(0)))
    assert engine.snapshot().rejected == {"internal_error": 1}


def test_engine_bytes_outputs_are_published_raw_and_none_means_nothing():
    engine, published = make_engine(step=lambda s, m: (s, [("raw", b"\x01\x02")]))
    engine.feed("k", encode(adhesion(0)))
    assert published == [("raw", b"\x01\x02")]
    engine2, published2 = make_engine(step=lambda s, m: (s, None))
    engine2.feed("k", encode(adhesion(0)))
    assert published2 == [] and engine2.snapshot().published == 0


def test_engine_lag_uses_origin_per_interval_and_keeps_the_latest_with_inputs():
    wall = [10_000_000_000]
    mono = [0]
    engine, _ = make_engine(wall_ns=lambda: wall[0], mono_ns=lambda: mono[0])
    s = engine.snapshot()
    assert s.lag_ms is None and "lag_age_s" not in s.extra  # nothing processed yet
    engine.process("k", encode(adhesion(0, origin_ns=wall[0] - 250_000_000)), 0)
    engine.process("k", encode(adhesion(1, origin_ns=wall[0] - 40_000_000)), 0)
    s = engine.snapshot(advance=True)
    assert s.lag_ms == pytest.approx(250.0) and s.seq == 0
    # no origin: the in-process latency (arrival -> step done) stands in
    mono[0] = 3_000_000
    engine.process("k", encode(adhesion(2)), 1_000_000)
    s = engine.snapshot(advance=True)
    assert s.lag_ms == pytest.approx(2.0) and s.extra["queue_ms"] == pytest.approx(2.0)
    assert s.seq == 1 and s.extra["lag_age_s"] == 0.0
    # intervals without inputs, and a reader coming late: the latest completed interval's
    # figures (2 ms, closed at mono 3 ms), with their age, instead of nothing
    mono[0] = 1_003_000_000
    assert engine.snapshot(advance=True).lag_ms == pytest.approx(2.0)
    mono[0] = 2_503_000_000
    s = engine.snapshot()
    assert s.lag_ms == pytest.approx(2.0) and s.extra["queue_ms"] == pytest.approx(2.0)
    assert s.extra["lag_age_s"] == pytest.approx(2.5)
    # an input in the running interval replaces them, even when smaller
    engine.process("k", encode(adhesion(3, origin_ns=wall[0] - 1_000_000)), mono[0])
    s = engine.snapshot()
    assert s.lag_ms == pytest.approx(1.0) and s.extra["queue_ms"] == 0.0
    assert s.extra["lag_age_s"] == 0.0


def test_engine_failing_publish_is_counted_not_fatal():
    def publish(_k, _d):
        raise RuntimeError("session closed")

    engine = Engine(
        "e", "f", "i", step=sum_step, state=0.0, publish=publish, decoder=lambda _k, p: decode(p)
    )
    engine.feed("k", encode(adhesion(0)))
    s = engine.snapshot()
    assert s.published == 0 and s.extra["publish_failed"] == 1.0 and engine.state == 0.3


# --------------------------------------------------------------------------------------
# Service on the in-memory bus (real threads and queue)
# --------------------------------------------------------------------------------------


def opts(**kw):
    return BusOptions(fleet="f", instance="i1", **kw)


def stats_of(fake_bus, name="echo"):
    return [decode(p) for _, p in fake_bus.on(stats_key("f", name, "i1"))]


@pytest.mark.parametrize("gather_s", [0.0, 0.002])
def test_service_runs_step_answers_queries_and_drains_on_stop(fake_bus, gather_s):
    stopped = []

    def answer(state, request):
        return [(f"test/sum/{request.parameters.get('who', 'anyone')}", adhesion(0, mu=state))]

    svc = Service(
        "echo",
        opts(),
        inputs=[adhesion_key("f", "*")],
        step=sum_step,
        state=0.0,
        expect=AdhesionEstimate,
        queryables={"test/sum/**": answer},
        on_stop=lambda state, ctx: stopped.append((state, ctx.name, ctx.instance)),
        gather_s=gather_s,
    ).start(fake_bus)
    assert fake_bus.tokens == [liveliness_key("f", "echo", "i1")]
    n = 2000
    for seq in range(n):
        assert fake_bus.deliver(adhesion_key("f", "T1"), encode(adhesion(seq, mu=0.001))) == 1
    fake_bus.deliver(adhesion_key("f", "T2"), b"garbage")
    assert svc.stop() == 0  # drains everything queued before returning
    assert len(fake_bus.on("test/T1")) == n
    ((final, name, inst),) = stopped
    assert final == pytest.approx(n * 0.001) and (name, inst) == ("echo", "i1")
    last = stats_of(fake_bus)[-1]
    assert (last.received, last.published, last.rejected) == (n + 1, n, {"malformed": 1})
    assert fake_bus.tokens == [] and fake_bus.subs == [] and fake_bus.qables == []


def test_service_queries_see_the_current_state(fake_bus):
    def answer(state, request):
        return [("test/sum/x", adhesion(0, mu=state))]

    svc = Service(
        "echo",
        opts(),
        inputs=[adhesion_key("f", "*")],
        step=sum_step,
        state=0.0,
        queryables={"test/sum/**": answer},
    ).start(fake_bus)
    try:
        for seq in range(3):
            fake_bus.deliver(adhesion_key("f", "T1"), encode(adhesion(seq, mu=0.25)))
        wait_until(lambda: svc.engine.received == 3 and len(fake_bus.on("test/T1")) == 3)
        ((key, payload),) = fake_bus.get("test/sum/x?who=me")
        assert key == "test/sum/x" and decode(payload).mu_estimate == pytest.approx(0.75)
        # the stats queryable answers the current counters (what `railgrip status` reads)
        ((_, payload),) = fake_bus.get(stats_key("f", "*", "*"))
        s = decode(payload, ServiceStats)
        assert (s.service, s.received, s.published) == ("echo", 3, 3)
        assert s.extra["queries"] == 1.0
    finally:
        svc.stop()


def test_service_counts_queue_overflow_and_keeps_going(fake_bus):
    gate, busy = threading.Event(), threading.Event()

    def slow_step(state, msg):
        busy.set()
        gate.wait(5)
        return state + 1, []

    svc = Service("echo", opts(), inputs=["in/**"], step=slow_step, state=0, queue_size=5)
    svc.start(fake_bus)
    fake_bus.deliver("in/a", encode(adhesion(0)))
    assert busy.wait(5)  # the worker holds message 0 inside the step
    for seq in range(1, 20):
        fake_bus.deliver("in/a", encode(adhesion(seq)))
    gate.set()
    assert svc.stop() == 0
    s = stats_of(fake_bus)[-1]
    # one in the step, five in the queue: the other 14 were dropped and counted
    assert s.rejected == {"dropped_queue_full": 14} and svc.engine.state == 6
    assert s.received == 20


def test_service_bounds_its_queue_in_bytes_too(fake_bus):
    gate, busy = threading.Event(), threading.Event()

    def slow_step(state, msg):
        busy.set()
        gate.wait(5)
        return state + 1, []

    one = len(encode(adhesion(0))) + len("in/a")
    budget = 3 * one + one // 2  # three messages (their sizes differ by a few bytes)
    svc = Service("echo", opts(), inputs=["in/**"], step=slow_step, state=0, queue_bytes=budget)
    svc.start(fake_bus)
    fake_bus.deliver("in/a", encode(adhesion(0)))
    assert busy.wait(5)  # message 0 is in the step, out of the queue's bytes
    for seq in range(1, 20):
        fake_bus.deliver("in/a", encode(adhesion(seq)))
    gate.set()
    assert svc.stop() == 0
    s = stats_of(fake_bus)[-1]
    assert s.rejected == {"dropped_queue_full": 16} and svc.engine.state == 4


def test_service_tick_runs_on_the_worker(fake_bus):
    threads = set()

    def tick(state, now_ns):
        threads.add(threading.current_thread().name)
        return state + 1, [("test/tick", adhesion(state))]

    svc = Service("ticker", opts(), tick=tick, tick_interval_s=0.02, state=0, track_seq=False)
    svc.start(fake_bus)
    wait_until(lambda: len(fake_bus.on("test/tick")) >= 3, 5.0)
    assert svc.stop() == 0
    assert threads == {"ticker-worker"}
    assert [decode(p).seq for _, p in fake_bus.on("test/tick")][:3] == [0, 1, 2]


def test_service_stats_are_published_every_interval(fake_bus):
    svc = Service("echo", opts(stats_interval_s=0.05), inputs=["in/**"], step=sum_step, state=0.0)
    svc.start(fake_bus)
    wait_until(lambda: len(stats_of(fake_bus)) >= 4, 5.0)
    svc.stop()
    seqs = [s.seq for s in stats_of(fake_bus)]
    assert seqs == list(range(len(seqs)))  # one stats stream, contiguous seq


def test_service_on_stop_failure_gives_exit_code_1(fake_bus):
    def bad_stop(state, ctx):
        raise OSError("disk full")

    svc = Service("echo", opts(), inputs=["in"], step=sum_step, state=0.0, on_stop=bad_stop)
    assert svc.start(fake_bus).stop() == 1


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(name="a/b", inputs=["x"], step=sum_step), "service name"),
        (dict(name="e", inputs=["x"]), "no step function"),
        (dict(name="e"), "needs inputs"),
        (dict(name="e", inputs=["x"], step=sum_step, queue_size=0), "queue_size"),
        (dict(name="e", inputs=["x"], step=sum_step, gather_s=-0.001), "gather_s"),
        (dict(name="e", inputs=["x"], step=sum_step, gather_s=0.011), "gather_s"),
    ],
)
def test_service_constructor_validates(kw, match):
    name = kw.pop("name")
    with pytest.raises(ConfigError, match=match):
        Service(name, opts(), **kw)


def test_fake_bus_key_matching():
    assert key_matches("railgrip/f/stats/**", "railgrip/f/stats/a/b")
    assert key_matches("railgrip/*/x", "railgrip/f/x")
    assert not key_matches("railgrip/*/x", "railgrip/f/g/x")


# --------------------------------------------------------------------------------------
# Pipelines (railgrip up) and status formatting
# --------------------------------------------------------------------------------------


def test_default_pipeline_plan(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    p = launch.load_pipeline()
    cmds = launch.plan(p)
    assert cmds[0] == ["railgrip", "router", "--listen", "tcp/127.0.0.1:7447"]
    names = [c[1] for c in cmds[1:]]
    assert names == ["kbf", "lsq", "trackstore", "aggregator", "web"]
    # lsq's synchronisation and the aggregator's picture in the data folder, by default the
    # user's state folder for the fleet
    data = tmp_path / "state" / "railgrip" / "default"
    assert cmds[2][-2:] == ["--state", f"{data}/lsq.sync.json"]
    assert cmds[4][-4:-2] == ["--snapshot", f"{data}/aggregator.picture.json"]
    assert launch.uses_data(p)
    assert cmds[1] == [
        "railgrip",
        "kbf",
        "--connect",
        "tcp/127.0.0.1:7447",
        "--fleet",
        "default",
        "--instance",
        "kbf",
    ]


def test_plan_with_workers_shards_module_and_config():
    p = launch.parse_pipeline(
        {
            "fleet": "demo",
            "zenoh_config": "/etc/z.json5",
            "router": {"listen": "tcp/127.0.0.1:7500"},
            "service": [
                {"name": "kbf", "shards": ["T1,T2", "T3"], "args": ["--batch", "8"]},
                {"name": "echo", "module": "tests.e2e.test_router"},
            ],
        }
    )
    common = [
        "--connect",
        "tcp/127.0.0.1:7500",
        "--fleet",
        "demo",
        "--zenoh-config",
        "/etc/z.json5",
    ]
    assert launch.plan(p) == [
        ["railgrip", "router", "--listen", "tcp/127.0.0.1:7500", "--zenoh-config", "/etc/z.json5"],
        ["railgrip", "kbf", *common, "--instance", "kbf-0", "--trains", "T1,T2", "--batch", "8"],
        ["railgrip", "kbf", *common, "--instance", "kbf-1", "--trains", "T3", "--batch", "8"],
        ["python", "-m", "tests.e2e.test_router", *common, "--instance", "echo"],
    ]
    assert launch.executable(launch.plan(p)[1])[1:4] == ["-m", "railgrip.cli", "kbf"]


@pytest.mark.parametrize(
    "data, match",
    [
        ({"flet": "x"}, "unknown top-level keys"),
        ({"router": {"listen": "tcp/10.0.0.1:7447"}}, "not a loopback"),
        ({"router": {"listen": "tcp/127.0.0.1:0"}}, "port must be"),
        ({"service": [{"args": []}]}, "has no name"),
        ({"service": [{"name": "kbf", "worker": 2}]}, "unknown keys"),
        ({"service": [{"name": "kbf", "workers": 2, "args": ["--trains", "T1"]}]}, "share the"),
        ({"service": [{"name": "kbf", "workers": 3, "shards": ["a", "b"]}]}, "3 workers but 2"),
        ({"service": [{"name": "kbf", "workers": 0}]}, "workers must be"),
        ({"service": [{"name": "kbf"}, {"name": "kbf"}]}, "two \\[\\[service\\]\\] tables"),
        ({"service": [{"name": "kbf", "args": "--x"}]}, "are lists"),
    ],
)
def test_bad_pipelines(data, match):
    with pytest.raises(ConfigError, match=match):
        launch.parse_pipeline(data)


def test_pipeline_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        launch.load_pipeline(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[router\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        launch.load_pipeline(bad)


def test_unknown_service_is_refused_before_starting_anything():
    p = launch.parse_pipeline({"service": [{"name": "nosuchservice"}]})
    with pytest.raises(ConfigError, match="'nosuchservice' is not a railgrip service"):
        launch.check_runnable(p)
    launch.check_runnable(launch.parse_pipeline({"service": [{"name": "router"}]}))


def test_up_dry_run_prints_the_plan(capsys):
    from railgrip.cli import main

    assert main(["up", "--dry-run", "--listen", "tcp/127.0.0.1:7600"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "railgrip router --listen tcp/127.0.0.1:7600"
    assert lines[1].startswith("railgrip kbf --connect tcp/127.0.0.1:7600 --fleet default")


def test_data_folder_placeholders(tmp_path, monkeypatch):
    p = launch.parse_pipeline(
        {
            "fleet": "north",
            "service": [
                {
                    "name": "lsq",
                    "shards": ["T1", "T2"],
                    "args": ["--state", "{data}/{instance}.json"],
                },
                {"name": "aggregator", "args": ["--snapshot={data}/p.json", "--instance", "agg"]},
                {"name": "kbf", "args": ["--batch", "{8}"]},
            ],
        }
    )
    cmds = launch.plan(p, tmp_path / "d")
    assert [c[-2:] for c in cmds[1:3]] == [
        ["--state", f"{tmp_path}/d/lsq-0.json"],
        ["--state", f"{tmp_path}/d/lsq-1.json"],
    ]
    assert cmds[3][-3:] == [f"--snapshot={tmp_path}/d/p.json", "--instance", "agg"]
    assert cmds[4][-2:] == ["--batch", "{8}"]  # nothing else is replaced
    # a relative folder is taken from the current directory; the default is the user's
    monkeypatch.chdir(tmp_path)
    assert launch.data_dir(p, "rel") == tmp_path / "rel"
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xs"))
    assert launch.data_dir(p) == tmp_path / "xs" / "railgrip" / "north"
    monkeypatch.delenv("XDG_STATE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert launch.data_dir(p) == tmp_path / "home" / ".local" / "state" / "railgrip" / "north"
    assert not launch.uses_data(launch.parse_pipeline({"service": [{"name": "kbf"}]}))


def test_up_dry_run_names_the_data_folder(capsys, tmp_path, monkeypatch):
    from railgrip.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["up", "--dry-run", "--data", "here"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[2].endswith(f"--state {tmp_path}/here/lsq.sync.json")
    assert not (tmp_path / "here").exists()  # a dry run creates nothing


def test_restart_policy_backs_off_resets_and_gives_up():
    policy = RestartPolicy()
    assert [policy.delay(n) for n in range(1, 10)] == [0, 0.5, 1, 2, 4, 8, 16, 30, 30]
    b = Backoff()
    # a service that keeps dying after a few seconds: back-off grows, give up at the 5th
    assert [b.failed(2.0, policy) for _ in range(4)] == [0, 0.5, 1, 2]
    assert b.failed(2.0, policy) is None
    # runs between quick and stable: never given up on, the back-off keeps growing
    b = Backoff()
    assert [b.failed(30.0, policy) for _ in range(7)] == [0, 0.5, 1, 2, 4, 8, 16]
    # a quick failure after a longer run starts the count of quick ones again
    b = Backoff()
    delays = [b.failed(run_s, policy) for run_s in (1, 1, 1, 1, 20, 1, 1, 1, 1)]
    assert None not in delays and b.quick == 4
    # a stable run resets the back-off: the next restart is immediate again
    assert b.failed(61.0, policy) == 0 and b.failures == 1 and b.quick == 0
    with pytest.raises(ConfigError, match="max_quick"):
        RestartPolicy(max_quick=0)
    with pytest.raises(ConfigError, match="below first_s"):
        RestartPolicy(first_s=2.0, max_s=1.0)


def test_standby_preloads_what_a_command_imports_in_its_functions(tmp_path, monkeypatch):
    src = tmp_path / "made_up_service.py"
    src.write_text(
        "import json\n"
        "from railgrip.io import keys\n"
        "def run(args):\n"
        "    from railgrip.io.bus import Bus\n"
        "    import railgrip.physics.track, numpy\n"
        "    def inner():\n"
        "        from railgrip.io.bus import BusOptions\n"
        "        from . import sibling\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    import made_up_service

    assert supervise.deferred_imports(made_up_service) == [
        "railgrip.io.bus",
        "railgrip.physics.track",
    ]
    assert supervise.deferred_imports(json) == []  # none of railgrip's


def test_standby_command_and_slot_keys():
    cmd = ["railgrip", "kbf", "--connect", "tcp/127.0.0.1:7447", "--instance", "kbf-0"]
    argv = supervise.standby_command(cmd)
    assert argv[:2] == [sys.executable, "-c"] and argv[3:] == cmd[1:]
    assert "standby_main" in argv[2]
    with pytest.raises(ConfigError, match="only railgrip commands"):
        supervise.standby_command(["python", "-m", "tests.e2e.test_router"])
    assert supervise.Slot("kbf", "kbf", cmd).key == "kbf"
    assert supervise.Slot("kbf", "kbf-0", cmd).key == "kbf/kbf-0"
    assert supervise.Slot("router", "-", cmd, router=True).key == "router"


def test_collect_and_format_status(fake_bus):
    svc = Service("echo", opts(), inputs=["in/**"], step=sum_step, state=0.0).start(fake_bus)
    try:
        fake_bus.token(liveliness_key("f", "ghost", "g1"))  # alive, but answers no stats
        fake_bus.deliver("in/a", b"junk")
        wait_until(lambda: svc.engine.snapshot().rejected)
        rows = status.collect_status(fake_bus, "f", 1.0)
        assert [(r.name, r.instance) for r in rows] == [("echo", "i1"), ("ghost", "g1")]
        assert rows[0].stats.rejected == {"malformed": 1} and rows[1].stats is None
        text = status.format_status(rows).splitlines()
        assert text[0].split() == [
            "NAME",
            "INSTANCE",
            "UPTIME_S",
            "RECEIVED",
            "PUBLISHED",
            "REJECTED",
            "GAPS",
            "LAG_MS",
        ]
        assert text[1].split()[:2] == ["echo", "i1"] and "malformed=1" in text[1]
        assert text[1].split()[-1] == "-" and text[2].split()[-2:] == ["no", "stats"]
    finally:
        svc.stop()


def test_format_status_gives_the_age_of_a_lag_from_an_ended_interval():
    def row(lag_ms, extra):
        stats = ServiceStats(
            fleet="f",
            service="kbf",
            instance="k1",
            seq=0,
            t_ns=0,
            uptime_s=12.0,
            received=5,
            published=5,
            rejected={},
            gaps=0,
            lag_ms=lag_ms,
            extra=extra,
        )
        return status.StatusRow("kbf", "k1", stats)

    fresh, stale, none = status.format_status(
        [row(3.26, {"lag_age_s": 0.0}), row(3.26, {"lag_age_s": 4.04}), row(None, {})]
    ).splitlines()[1:]
    assert fresh.split()[-1] == "3.3"
    assert stale.split()[-4:] == ["3.3", "(4.0", "s", "ago)"]
    assert none.split()[-1] == "-"
