"""compose.mesh.yaml, the multi-host example: two zenohd routers in a mesh and two hashed lsq
workers, every railgrip command line one the CLI accepts, nothing beyond loopback and the
compose network.

Read with PyYAML; the routers' and clients' zenoh configs are read by railgrip's own
:func:`railgrip.io.bus.make_config`, and each service's command line is parsed by the
command's real parser (``railgrip.cli.build_parser``).
"""

from __future__ import annotations

import ipaddress
from pathlib import Path

import pytest
import yaml
from railgrip.services.shard import Shard

from railgrip.cli import build_parser
from railgrip.io.bus import BusOptions, config_endpoints, make_config

REPO = Path(__file__).resolve().parents[2]
MESH = REPO / "compose.mesh.yaml"
ROUTERS = {"router": "./deploy/zenoh-router.json5", "router-b": "./deploy/zenoh-router-b.json5"}
#: the host of each railgrip service, by the client config it mounts
HOST_OF_CONFIG = {"zenoh-client.json5": "router", "zenoh-client-b.json5": "router-b"}


@pytest.fixture(scope="module")
def doc() -> dict:
    return yaml.safe_load(MESH.read_text())


def _mounted(svc: dict, target: str) -> Path:
    """The repository file ``svc`` mounts at ``target``."""
    for v in svc.get("volumes", []):
        source, at = v.split(":")[:2]
        if at == target:
            return REPO / source
    raise AssertionError(f"nothing mounted at {target}")


def _args(svc: dict):
    """The service's command line parsed by its command's parser, with the container path
    of its zenoh config replaced by the repository file mounted there."""
    argv = list(svc["command"])
    i = argv.index("--zenoh-config") + 1
    argv[i] = str(_mounted(svc, argv[i]))
    return build_parser([argv[0]]).parse_args(argv)


def _railgrip(doc: dict) -> dict[str, dict]:
    return {k: s for k, s in doc["services"].items() if k not in ROUTERS}


def test_two_routers_in_a_mesh(doc):
    a = make_config(mode="router", config_file=REPO / ROUTERS["router"])
    b = make_config(mode="router", config_file=REPO / ROUTERS["router-b"])
    for key, source in ROUTERS.items():
        svc = doc["services"][key]
        assert svc["image"].startswith("eclipse/zenoh:")
        assert svc["command"] == ["--config", "/etc/zenoh/zenoh-router.json5"]
        assert _mounted(svc, "/etc/zenoh/zenoh-router.json5") == REPO / source
    (listen,) = config_endpoints(a, "listen")
    port = listen.rsplit(":", 1)[1]
    # b connects to a by its name on the compose network, a to nobody (one link, no loop)
    assert config_endpoints(b, "connect") == [f"tcp/router:{port}"]
    assert config_endpoints(a, "connect") == []
    assert "router" in doc["services"]["router-b"]["depends_on"]


def test_each_service_is_a_client_of_its_hosts_router(doc):
    hosts: dict[str, set[str]] = {}
    for key, svc in _railgrip(doc).items():
        args = _args(svc)
        conf = BusOptions.from_args(args).config()
        router = HOST_OF_CONFIG[Path(args.zenoh_config).name]
        rconf = make_config(mode="router", config_file=REPO / ROUTERS[router])
        (listen,) = config_endpoints(rconf, "listen")
        assert config_endpoints(conf) == [f"tcp/{router}:{listen.rsplit(':', 1)[1]}"], key
        assert router in svc["depends_on"], key
        # its healthcheck asks through the same config
        assert svc["healthcheck"]["test"][4] == svc["command"][2], key
        hosts.setdefault(router, set()).add(args.command)
    assert hosts == {"router": {"trackstore", "kbf", "aggregator"}, "router-b": {"lsq"}}


def test_the_lsq_workers_are_hashed_shards_sharing_their_state_folder(doc):
    workers = {k: _args(s) for k, s in _railgrip(doc).items() if s["command"][0] == "lsq"}
    assert {a.shard for a in workers.values()} == {Shard(0, 2), Shard(1, 2)}
    assert sorted(a.instance for a in workers.values()) == ["lsq-0", "lsq-1"]
    assert all(a.trains == ["*"] for a in workers.values())  # by rule, no id lists
    (folder,) = {str(a.state_dir) for a in workers.values()}
    vols = [
        {
            v.split(":")[0]
            for v in doc["services"][k]["volumes"]
            if folder.startswith(v.split(":")[1])
        }
        for k in workers
    ]
    assert vols[0] == vols[1] and len(vols[0]) == 1 and next(iter(vols[0])) in doc["volumes"]


def test_nothing_beyond_loopback_and_the_compose_network(doc):
    names = set(doc["services"])
    for key, svc in doc["services"].items():
        for p in svc.get("ports", []):
            assert p.startswith("127.0.0.1:"), f"{key} publishes {p} beyond loopback"
    for source in [
        *ROUTERS.values(),
        "./deploy/zenoh-client.json5",
        "./deploy/zenoh-client-b.json5",
    ]:
        mode = "client" if "client" in source else "router"
        conf = make_config(mode=mode, config_file=REPO / source)
        for ep in config_endpoints(conf, "connect") + config_endpoints(conf, "listen"):
            host = ep.split("/", 1)[1].rsplit(":", 1)[0]
            if host in names:
                continue
            assert ipaddress.ip_address(host).is_unspecified, f"{source}: {ep}"
