"""Shards by rule over real processes: ``railgrip up`` with ``workers = 2`` for lsq and no
train ids anywhere, the three shipped recordings replayed through it.

Each lsq worker subscribes to every train's creep estimates and keeps its own (a stable
hash of the train id, railgrip.services.shard); the test checks that between them they took
every estimate kbf published exactly once (each worker's ``received`` plus its
``not_mine`` is everything), that both served a train, and that every train's adhesion
estimates came, none twice (a train served by both would repeat its sequence numbers on its
key, which the aggregator would also reject as duplicates).
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from railgrip.services.shard import owner

from railgrip.io import keys as K
from railgrip.io.bus import Bus, BusOptions
from railgrip.io.codec import decode
from railgrip.records import AdhesionEstimate, ServiceStats
from tests.conftest import REPO, STARTUP_S, free_port, start_process, wait_until

pytestmark = pytest.mark.e2e

FLEET = "shd"
RECORDINGS = [REPO / "recordings" / f"{n}_full.mcap" for n in ("dry", "step", "vlow")]
TRAINS = ("ref-dry", "ref-step", "ref-vlow")
SERVICES = ("trackstore", "kbf", "lsq", "aggregator")


def pipeline(tmp: Path, endpoint: str) -> Path:
    path = tmp / "pipeline.toml"
    path.write_text(
        f'fleet = "{FLEET}"\n[router]\nlisten = "{endpoint}"\n'
        '[[service]]\nname = "trackstore"\n'
        '[[service]]\nname = "kbf"\n'
        '[[service]]\nname = "lsq"\nworkers = 2\n'
        '[[service]]\nname = "aggregator"\n'
    )
    return path


def stats(bus: Bus, name: str, instance: str) -> ServiceStats | None:
    replies = bus.get(K.stats_key(FLEET, name, instance), 5.0)
    return decode(replies[0][1], ServiceStats) if replies else None


def test_two_hashed_lsq_workers_serve_every_train_once(tmp_path):
    assert {owner(t, 2) for t in TRAINS} == {0, 1}  # both workers have a train to serve
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = start_process(
        ["-m", "railgrip.cli", "up", str(pipeline(tmp_path, endpoint)), "--no-standby"],
        tmp_path,
        "up",
    )
    try:
        opts = BusOptions(connect=(endpoint,), fleet=FLEET, instance="t", wait_router_s=STARTUP_S)
        with Bus.open(opts) as bus:
            seen: list[tuple[str, int]] = []
            sub = bus.subscribe(
                K.adhesion_key(FLEET, "*"),
                lambda k, p: seen.append((k, decode(p, AdhesionEstimate).seq)),
            )
            for name, inst in [(n, n) for n in SERVICES if n != "lsq"] + [
                ("lsq", "lsq-0"),
                ("lsq", "lsq-1"),
            ]:
                key = K.liveliness_key(FLEET, name, inst)
                wait_until(lambda k=key: bus.alive(k, 1.0), STARTUP_S, key, watch=[up])
            waits = [a for n in SERVICES for a in ("--wait-for", n)]
            rec = [str(r) for r in RECORDINGS]
            replay = start_process(
                ["-m", "railgrip.cli", "replay", *rec, "--fast", "--fleet", FLEET]
                + ["--connect", endpoint, *waits],
                tmp_path,
                "replay",
            )
            assert replay.popen.wait(STARTUP_S) == 0, replay.stderr
            got: dict = {}

            def settled() -> bool:
                got["kbf"] = stats(bus, "kbf", "kbf")
                got["lsq"] = [stats(bus, "lsq", f"lsq-{i}") for i in range(2)]
                got["agg"] = stats(bus, "aggregator", "aggregator")
                if got["kbf"] is None or got["agg"] is None or None in got["lsq"]:
                    return False
                lsq_out = sum(s.published for s in got["lsq"])
                taken = sum(s.received for s in got["lsq"])
                queued = [got["kbf"], *got["lsq"]]  # counted on arrival: drained too
                return (
                    got["kbf"].received >= 3 * 290
                    and all(s.extra.get("queue_depth", 0) == 0 for s in queued)
                    and taken == got["kbf"].published
                    and got["agg"].received == lsq_out
                    and len(seen) == lsq_out
                    and lsq_out > 0
                )

            wait_until(settled, STARTUP_S, "every estimate through both lsq workers")
            kbf, lsqs, agg = got["kbf"], got["lsq"], got["agg"]
            for s in lsqs:  # every estimate reached both: taken by one, left by the other
                assert s.received + s.extra["not_mine"] == kbf.published
                assert s.received > 0 and s.published > 0
                assert sum(s.rejected.values()) == 0, s.rejected
            assert sum(agg.rejected.values()) == 0, agg.rejected  # no duplicate, no reorder
            assert {k for k, _ in seen} == {K.adhesion_key(FLEET, t) for t in TRAINS}
            assert len(set(seen)) == len(seen)  # no train's estimate came twice
            sub.undeclare()
            bus.close()
    finally:
        up.stop(signal.SIGINT, timeout_s=60)
