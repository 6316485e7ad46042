"""Pipelines over several hosts (railgrip.orchestrate.launch ``[[host]]``, ``up --host``):
parsing, each host's part of the plan (its router meshed with the others', its workers with
their index in the whole service), and the refusals."""

from __future__ import annotations

import pytest

from railgrip.errors import ConfigError
from railgrip.orchestrate import launch

A, B, C = (f"tcp/127.0.0.1:{p}" for p in (7447, 7448, 7449))


def doc(**service_extra) -> dict:
    return {
        "fleet": "f",
        "host": [{"name": n, "listen": e} for n, e in (("a", A), ("b", B), ("c", C))],
        "service": [
            {"name": "kbf", "host": "b"},
            {"name": "lsq", "workers": 2, "host": ["a", "c"], **service_extra},
            {"name": "aggregator"},  # the first host's
        ],
    }


def test_each_host_runs_its_router_meshed_with_the_others_and_its_own_workers():
    p = launch.parse_pipeline(doc())
    got = {h: launch.plan(launch.for_host(p, h)) for h in ("a", "b", "c")}
    assert got["a"][0] == ["railgrip", "router", "--listen", A, "--connect", B, "--connect", C]
    assert got["c"][0] == ["railgrip", "router", "--listen", C, "--connect", A, "--connect", B]
    names = {h: [(c[1], c[c.index("--instance") + 1]) for c in cmds[1:]] for h, cmds in got.items()}
    assert names == {
        "a": [("lsq", "lsq-0"), ("aggregator", "aggregator")],
        "b": [("kbf", "kbf")],
        "c": [("lsq", "lsq-1")],
    }
    # every worker connects to its host's router and keeps its index in the whole service
    lsq1 = got["c"][1]
    assert lsq1[lsq1.index("--connect") + 1] == C
    assert lsq1[lsq1.index("--shard") + 1] == "1/2"
    assert launch.up_instance(launch.for_host(p, "b")) == "up-b"
    assert launch.up_instance(p) == "up"
    # every worker of the pipeline runs on exactly one host
    everywhere = sorted(
        i for h in got.values() for c in h[1:] for i in [c[c.index("--instance") + 1]]
    )
    assert everywhere == sorted(launch.instance_identities(p))


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda d: d.update(router={"listen": A}), "both say where routers listen"),
        (lambda d: d["service"][0].update(host="z"), "no \\[\\[host\\]\\] named 'z'"),
        (lambda d: d["service"][1].update(host=["a"]), "one per worker"),
        (lambda d: d["host"].append({"name": "a", "listen": "tcp/127.0.0.1:7450"}), "same name"),
        (lambda d: d["host"].append({"name": "d", "listen": A}), "same endpoint"),
        (lambda d: d["host"].append({"name": "d"}), "exactly"),
        (lambda d: d["host"].append({"name": "d", "listen": "tcp/10.0.0.1:7447"}), "loopback"),
    ],
)
def test_bad_hosts_are_refused_with_what_is_wrong(change, match):
    d = doc()
    change(d)
    with pytest.raises(ConfigError, match=match):
        launch.parse_pipeline(d)


def test_a_host_without_hosts_and_an_unknown_host_are_refused():
    with pytest.raises(ConfigError, match="no \\[\\[host\\]\\]"):
        launch.parse_pipeline({"service": [{"name": "kbf", "host": "a"}]})
    with pytest.raises(ConfigError, match="no \\[\\[host\\]\\] named 'x'"):
        launch.for_host(launch.parse_pipeline(doc()), "x")


def test_a_pipeline_without_hosts_plans_as_before():
    p = launch.parse_pipeline({"service": [{"name": "lsq", "workers": 2}]})
    assert p.hosts == () and p.peers == ()
    cmds = launch.plan(p)
    assert cmds[0] == ["railgrip", "router", "--listen", launch.DEFAULT_ENDPOINT]
    assert [c[c.index("--shard") + 1] for c in cmds[1:]] == ["0/2", "1/2"]
