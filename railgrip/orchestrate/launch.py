"""Pipelines: parse a pipeline file, plan its command lines, start and stop its processes.

Pipeline file (TOML)
--------------------
::

    fleet = "default"                  # key prefix railgrip/<fleet>/...   (default "default")
    zenoh_config = "client.json5"      # optional: --zenoh-config for the router and services
    secure = "secure"                  # optional: --secure for the router and services

    [router]
    listen = "tcp/127.0.0.1:7447"      # the router's endpoint; every service connects to it

    [[service]]
    name = "kbf"                       # a railgrip command (railgrip kbf ...)
    workers = 2                        # processes, instances kbf-0, kbf-1 (default 1)
    shards = ["T1,T2", "T3,T4"]        # optional: one --trains value per worker
    args = ["--batch", "64"]           # extra command-line arguments, given to every worker

    [[service]]
    name = "echo"
    module = "tests.e2e.test_router"   # optional: run `python -m MODULE` instead of `railgrip NAME`

Several machines (a router each, in a mesh) take ``[[host]]`` tables instead of ``[router]``::

    [[host]]
    name = "a"
    listen = "tcp/127.0.0.1:7447"      # host a's router
    [[host]]
    name = "b"
    listen = "tcp/127.0.0.1:7448"

    [[service]]
    name = "lsq"
    workers = 2
    host = ["a", "b"]                  # one host per worker, or one name for all (default:
                                       # the first host)

``railgrip up --host b`` runs host b's part (:func:`for_host`): its router, connected to the
other hosts' routers, and the workers placed on it, each with its index and instance in the
whole service (``--shard 1/2``, ``lsq-1``), connected to that router; ``up``'s own stats and
token are instance ``up-b``. Each host runs its own ``up``; a secured pipeline runs on one
router.

Relative ``zenoh_config`` and ``secure`` paths are taken from the pipeline file's directory.
With no file, ``railgrip up`` runs ``pipelines/default.toml``; ``--listen`` overrides
``[router] listen``.

``secure`` names a directory ``railgrip secure init`` wrote (``railgrip up --secure DIR``
sets it too): the router then listens on TLS only (a ``tcp/`` listen of the file becomes
``tls/`` on the same address), with DIR's access control, and every service worker connects
as its instance, ``DIR/services/<instance>/``, which must exist (:func:`check_secure`). A
directory written with ``--no-tls`` keeps the ``tcp/`` listen (user/password and access
control without TLS).

What it does
------------
1. ``railgrip router --listen <listen>`` as a child process, and waits until it accepts
   sessions;
2. each service worker as a child process ``railgrip <name> --connect <listen> --fleet
   <fleet> --instance <name>[-<i>] [--trains <shard> | --shard <i>/<N>] <args>``: several
   ``workers`` without ``shards`` share the trains by a stable hash of the train id over
   the workers alive (``--shard i/N``, :mod:`railgrip.services.shard`: a dead worker's
   trains move to the others until it is back), no id written anywhere; with
   ``shards``, worker ``i`` serves the ids of ``shards[i]`` (:func:`plan` lists these
   command lines exactly; ``--dry-run`` prints them and starts nothing); each is parsed
   with its service's own options first, when the file is loaded, so that a typo in
   ``args`` is reported with the file and the service before anything starts;
3. prints a table (name, instance, pid, state) and supervises them
   (:mod:`railgrip.orchestrate.supervise`): a child that fails is reported with its exit
   status and restarted with back-off (by its standby, a process of the same command line
   started ahead, so that it takes over in a fraction of a second), a service that keeps
   failing as it starts is given up on with the reason; the restarts are counted in the
   stats of ``up`` itself (service ``up``, shown by ``railgrip status``);
4. on SIGINT/SIGTERM (or when no service is left running): SIGINT to the services, SIGTERM
   after ``--grace`` seconds, SIGKILL after as long again; then the router the same way,
   last.

Children run in their own process groups, so a Ctrl-C in the terminal reaches only
``railgrip up``, which stops them in order, and die with it (parent-death signal) when it is
killed. Exit status 0 when the last run of every child ended with 0 and none was given up on.
The command's arguments are in :mod:`railgrip.commands.up`.

Data folder (``{data}``)
------------------------
What the services keep across restarts (lsq's ``--state``, the aggregator's ``--snapshot``)
lives in the data folder: ``railgrip up --data DIR`` (a relative DIR is taken from the
current directory), by default ``<user state folder>/<fleet>``, i.e.
``$XDG_STATE_HOME/railgrip/<fleet>`` or ``~/.local/state/railgrip/<fleet>``
(:func:`railgrip.resources.user_state_dir`). In a service's ``args``, ``{data}`` stands for
the data folder's absolute path and ``{instance}`` for the worker's instance name; nothing
else is replaced. The shipped pipeline::

    [[service]]
    name = "lsq"
    args = ["--state", "{data}/{instance}.sync.json"]      # -> <data>/lsq.sync.json

``up`` creates the folder when a command line names it; ``--dry-run`` prints the paths.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import re
import sys
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from railgrip.errors import ConfigError
from railgrip.io.bus import DEFAULT_ENDPOINT, parse_endpoint
from railgrip.orchestrate.supervise import RestartPolicy, Slot, Supervisor, signals_to
from railgrip.orchestrate.supervise import executable as executable
from railgrip.resources import folder, user_state_dir
from railgrip.services import SERVICES

#: the shipped default pipeline (``pipelines/default.toml``)
DEFAULT_PIPELINE = folder("pipelines") / "default.toml"
_TOP_KEYS = {"fleet", "zenoh_config", "secure", "router", "host", "service"}
_ROUTER_KEYS = {"listen"}
_HOST_KEYS = {"name", "listen"}
_SERVICE_KEYS = {"name", "args", "workers", "shards", "module", "host"}
#: limits of a pipeline file: its size [bytes], its [[service]] tables, and one service's
#: workers (ASSUMPTION: 64, processes for one machine's cores many times over)
MAX_FILE_BYTES = 1024 * 1024
_HOST_NAME = re.compile(r"[A-Za-z0-9_.-]+")
MAX_SERVICES = 64
MAX_WORKERS = 64


# --------------------------------------------------------------------------------------
# Pipeline
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ServiceEntry:
    """One ``[[service]]`` table."""

    name: str
    args: tuple[str, ...] = ()
    workers: int = 1
    shards: tuple[str, ...] | None = None
    module: str | None = None
    #: the host of each worker (``[[host]]`` names), or None without hosts
    hosts: tuple[str, ...] | None = None
    #: the workers this ``up`` runs (:func:`for_host`), or None for all
    only: tuple[int, ...] | None = None

    def __post_init__(self):
        where = f"[[service]] {self.name!r}"
        if not isinstance(self.name, str) or not self.name or "/" in self.name:
            raise ConfigError(f"[[service]] name must be a non-empty string, got {self.name!r}")
        if not all(isinstance(a, str) for a in self.args):
            raise ConfigError(f"{where}: args must be a list of strings, got {list(self.args)!r}")
        if type(self.workers) is not int or not 1 <= self.workers <= MAX_WORKERS:
            raise ConfigError(
                f"{where}: workers must be an integer 1..{MAX_WORKERS}, got {self.workers!r}"
            )
        if self.shards is not None:
            if not self.shards or not all(isinstance(s, str) and s for s in self.shards):
                raise ConfigError(f"{where}: shards must be a list of non-empty strings")
            if len(self.shards) != self.workers:
                raise ConfigError(
                    f"{where}: {self.workers} workers but {len(self.shards)} shards; "
                    "give one shard per worker"
                )
        elif self.workers > 1 and ("--trains" in self.args or "--shard" in self.args):
            raise ConfigError(
                f"{where}: {self.workers} workers share the trains by --shard i/N; --trains or "
                "--shard in args would give every worker the same trains (use `shards` to "
                "list each worker's)"
            )
        if "--instance" in self.args and self.workers > 1:
            raise ConfigError(f"{where}: --instance in args cannot name {self.workers} workers")
        if self.module is not None and (not isinstance(self.module, str) or not self.module):
            raise ConfigError(f"{where}: module must be a dotted module name")

    def instances(self) -> list[str]:
        if self.workers == 1:
            return [self.name]
        return [f"{self.name}-{i}" for i in range(self.workers)]

    def here(self) -> list[tuple[int, str]]:
        """(worker index, instance) of the workers this ``up`` runs."""
        return [
            (i, x) for i, x in enumerate(self.instances()) if self.only is None or i in self.only
        ]


@dataclass(frozen=True)
class Host:
    """One ``[[host]]`` table: a machine's router, meshed with the other hosts' routers."""

    name: str
    listen: str


@dataclass(frozen=True)
class Pipeline:
    """A parsed pipeline file: the router endpoint, the fleet and the services."""

    listen: str = DEFAULT_ENDPOINT
    fleet: str = "default"
    services: tuple[ServiceEntry, ...] = ()
    zenoh_config: str | None = None
    source: str = "<memory>"
    secure: str | None = None
    #: whether the secure directory uses TLS (its ``fleet.json``; :func:`with_secure`)
    secure_tls: bool = True
    #: the ``[[host]]`` tables (empty: one router, ``[router]``)
    hosts: tuple[Host, ...] = ()
    #: the host this ``up`` runs (:func:`for_host`), and the other hosts' routers its router
    #: connects to
    host: str | None = None
    peers: tuple[str, ...] = ()

    def __post_init__(self):
        # services connect to it, so port 0 ("any") is refused like for --connect
        ep = parse_endpoint(self.listen, role="[router] listen")
        if self.zenoh_config is None and not ep.is_loopback:
            raise ConfigError(
                f"{self.source}: [router] listen {self.listen!r} is not a loopback address; "
                "set zenoh_config to deploy across machines"
            )
        if self.secure is not None and (ep.protocol == "tls") != self.secure_tls:
            raise ConfigError(
                f"{self.source}: [router] listen {self.listen!r}: a secured pipeline listens "
                + (
                    "on TLS, e.g. tls/127.0.0.1:7447"
                    if self.secure_tls
                    else "on tcp when its secure directory has no certificates (--no-tls), "
                    "e.g. tcp/127.0.0.1:7447"
                )
            )
        for h in self.hosts:
            hep = parse_endpoint(h.listen, role=f"[[host]] {h.name!r} listen")
            if self.zenoh_config is None and not hep.is_loopback:
                raise ConfigError(
                    f"{self.source}: [[host]] {h.name!r} listens on {h.listen!r}, not a "
                    "loopback address; set zenoh_config to deploy across machines"
                )
        seen: dict[str, str] = {}
        for svc in self.services:
            for inst in svc.instances():
                key = f"{svc.name}/{inst}"
                if key in seen:
                    raise ConfigError(
                        f"{self.source}: two [[service]] tables start {svc.name} instance {inst}"
                    )
                seen[key] = svc.name


def parse_pipeline(data: dict[str, Any], source: str = "<memory>") -> Pipeline:
    """Build a Pipeline from the TOML document ``data``; ConfigError names what is wrong."""
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ConfigError(
            f"{source}: unknown top-level keys {sorted(unknown)}; known: {sorted(_TOP_KEYS)}"
        )
    router = data.get("router", {})
    if not isinstance(router, dict) or set(router) - _ROUTER_KEYS:
        raise ConfigError(f"{source}: [router] takes only {sorted(_ROUTER_KEYS)}")
    listen = router.get("listen", DEFAULT_ENDPOINT)
    hosts = _parse_hosts(data.get("host", []), source)
    if hosts:
        if "router" in data:
            raise ConfigError(
                f"{source}: [router] and [[host]] both say where routers listen: give one"
            )
        listen = hosts[0].listen
    fleet = data.get("fleet", "default")
    if not isinstance(fleet, str) or not fleet:
        raise ConfigError(f"{source}: fleet must be a non-empty string, got {fleet!r}")
    tables = data.get("service", [])
    if not isinstance(tables, list):
        raise ConfigError(f"{source}: services are [[service]] tables (an array of tables)")
    if len(tables) > MAX_SERVICES:
        raise ConfigError(
            f"{source}: {len(tables)} services; a pipeline has at most {MAX_SERVICES}"
        )
    services = []
    for i, t in enumerate(tables):
        if not isinstance(t, dict) or "name" not in t:
            raise ConfigError(f"{source}: [[service]] number {i + 1} has no name")
        extra = set(t) - _SERVICE_KEYS
        if extra:
            raise ConfigError(
                f"{source}: [[service]] {t['name']!r} has unknown keys {sorted(extra)}; "
                f"known: {sorted(_SERVICE_KEYS)}"
            )
        args = t.get("args", [])
        shards = t.get("shards")
        if not isinstance(args, list) or (shards is not None and not isinstance(shards, list)):
            raise ConfigError(f"{source}: [[service]] {t['name']!r}: args and shards are lists")
        workers = t.get("workers", len(shards) if shards else 1)
        services.append(
            ServiceEntry(
                name=t["name"],
                args=tuple(args),
                workers=workers,
                shards=tuple(shards) if shards is not None else None,
                module=t.get("module"),
                hosts=_service_hosts(t, workers, hosts, source),
            )
        )
    paths = {}
    for key in ("zenoh_config", "secure"):
        value = data.get(key)
        if value is not None:
            if not isinstance(value, str) or not value:
                raise ConfigError(f"{source}: {key} must be a path")
            if source != "<memory>" and not os.path.isabs(value):
                value = str(Path(source).parent / value)
        paths[key] = value
    if hosts and paths["secure"]:
        raise ConfigError(
            f"{source}: a secured pipeline runs on one router ([router], no [[host]])"
        )
    pipeline = Pipeline(listen, fleet, tuple(services), paths["zenoh_config"], source, hosts=hosts)
    return with_secure(pipeline, paths["secure"]) if paths["secure"] else pipeline


def _parse_hosts(tables: Any, source: str) -> tuple[Host, ...]:
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise ConfigError(f"{source}: hosts are [[host]] tables (an array of tables)")
    hosts = []
    for t in tables:
        if set(t) != _HOST_KEYS:
            raise ConfigError(f"{source}: a [[host]] has exactly {sorted(_HOST_KEYS)}, got {t!r}")
        name, listen = t["name"], t["listen"]
        if not isinstance(name, str) or _HOST_NAME.fullmatch(name) is None:
            raise ConfigError(f"{source}: [[host]] name {name!r}: letters, digits, '_', '.', '-'")
        if not isinstance(listen, str):
            raise ConfigError(f"{source}: [[host]] {name!r}: listen is an endpoint")
        hosts.append(Host(name, listen))
    names = [h.name for h in hosts]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: two [[host]] tables have the same name")
    listens = [h.listen for h in hosts]
    if len(set(listens)) != len(listens):
        raise ConfigError(f"{source}: two [[host]] tables listen on the same endpoint")
    return tuple(hosts)


def _service_hosts(
    t: dict, workers: Any, hosts: tuple[Host, ...], source: str
) -> tuple[str, ...] | None:
    """Each worker's host: ``host = "a"`` (every worker) or a list, one per worker; without
    it the first host's. None without hosts."""
    where = f"{source}: [[service]] {t['name']!r}"
    given = t.get("host")
    if not hosts:
        if given is not None:
            raise ConfigError(f"{where}: host {given!r} but the pipeline has no [[host]]")
        return None
    if type(workers) is not int:
        return None  # ServiceEntry says what is wrong with it
    names = {h.name for h in hosts}
    if given is None:
        given = hosts[0].name
    per = [given] * workers if isinstance(given, str) else given
    if not isinstance(per, list) or len(per) != workers:
        raise ConfigError(f"{where}: host is a host's name or a list of one per worker")
    for h in per:
        if h not in names:
            raise ConfigError(f"{where}: no [[host]] named {h!r} (hosts: {sorted(names)})")
    return tuple(per)


def for_host(pipeline: Pipeline, name: str) -> Pipeline:
    """The part of ``pipeline`` that ``railgrip up --host NAME`` runs: the host's router,
    connected to the other hosts' routers, and the service workers placed on it (each keeps
    its index and instance: ``--shard i/N`` of the whole service)."""
    by_name = {h.name: h for h in pipeline.hosts}
    if name not in by_name:
        known = ", ".join(by_name) or "none"
        raise ConfigError(f"{pipeline.source}: no [[host]] named {name!r} (hosts: {known})")
    services = []
    for svc in pipeline.services:
        mine = tuple(i for i, h in enumerate(svc.hosts or ()) if h == name)
        if mine:
            services.append(replace(svc, only=mine))
    peers = tuple(h.listen for h in pipeline.hosts if h.name != name)
    return replace(
        pipeline, listen=by_name[name].listen, services=tuple(services), host=name, peers=peers
    )


def with_secure(pipeline: Pipeline, directory: str, listen: str | None = None) -> Pipeline:
    """``pipeline`` secured by the secure directory ``directory``: listening on ``listen``,
    else on its own listen address with ``tcp/`` made ``tls/`` (unless the directory has no
    certificates). ConfigError if ``directory`` is not a secure directory."""
    from railgrip.io.secure import read_fleet

    tls = read_fleet(directory).tls
    if listen is None:
        listen = pipeline.listen
        if listen.startswith("tcp/") and tls:
            listen = "tls/" + listen[len("tcp/") :]
    return replace(pipeline, listen=listen, secure=str(directory), secure_tls=tls)


def load_pipeline(path: str | os.PathLike | None = None) -> Pipeline:
    """Read a pipeline TOML file (default ``pipelines/default.toml``)."""
    path = Path(path) if path is not None else DEFAULT_PIPELINE
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"pipeline file {str(path)!r} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"cannot read pipeline file {str(path)!r}: {exc.strerror}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(f"pipeline file {str(path)!r} is over {MAX_FILE_BYTES} bytes")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"pipeline file {str(path)!r} is not UTF-8 text (byte {exc.start}): a binary file? "
            "A pipeline is a TOML file"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"pipeline file {str(path)!r} is not valid TOML: {exc}") from None
    pipeline = parse_pipeline(data, str(path))
    check_service_args(pipeline)
    return pipeline


def data_dir(pipeline: Pipeline, data: str | os.PathLike | None = None) -> Path:
    """The data folder of ``pipeline``: ``data`` (relative to the current directory) or, by
    default, ``<user state folder>/<fleet>``; an absolute path."""
    if data is None:
        return user_state_dir() / pipeline.fleet
    return Path(data).expanduser().absolute()


def _placeholders(args: tuple[str, ...] | list[str], data: Path, instance: str) -> list[str]:
    """``args`` with ``{data}`` and ``{instance}`` replaced (module docstring)."""
    return [a.replace("{data}", str(data)).replace("{instance}", instance) for a in args]


def uses_data(pipeline: Pipeline) -> bool:
    """Whether a service's ``args`` name the data folder (``{data}``)."""
    return any("{data}" in a for svc in pipeline.services for a in svc.args)


def plan(pipeline: Pipeline, data: str | os.PathLike | None = None) -> list[list[str]]:
    """The command lines ``railgrip up`` starts, in order: the router first, then every
    service worker. Each starts with ``railgrip`` (or ``python -m MODULE``); ``{data}`` in
    the args is :func:`data_dir` of ``data``."""
    folder_ = data_dir(pipeline, data)
    zc = ["--zenoh-config", pipeline.zenoh_config] if pipeline.zenoh_config else []
    if pipeline.secure is not None:
        zc += ["--secure", pipeline.secure]
    links = [a for p in pipeline.peers for a in ("--connect", p)]
    cmds = [["railgrip", "router", "--listen", pipeline.listen, *links, *zc]]
    for svc in pipeline.services:
        head = ["python", "-m", svc.module] if svc.module else ["railgrip", svc.name]
        for i, inst in svc.here():
            cmd = [*head, "--connect", pipeline.listen, "--fleet", pipeline.fleet, *zc]
            if "--instance" not in svc.args:
                cmd += ["--instance", inst]
            if svc.shards is not None:
                cmd += ["--trains", svc.shards[i]]
            elif svc.workers > 1:
                cmd += ["--shard", f"{i}/{svc.workers}"]
            if "--instance" in svc.args[:-1]:
                inst = svc.args[svc.args.index("--instance") + 1]
            cmds.append(cmd + _placeholders(svc.args, folder_, inst))
    return cmds


def _importable(module: str) -> bool:
    """Whether a child (which gets this process's import path) can import ``module``."""
    try:
        return importlib.util.find_spec(module) is not None
    except ImportError:  # a parent package is missing
        return False


def check_runnable(pipeline: Pipeline) -> None:
    """ConfigError unless every service is a railgrip service or an importable module."""
    for svc in pipeline.services:
        if svc.module is not None:
            if not _importable(svc.module):
                raise ConfigError(f"{pipeline.source}: module {svc.module!r} cannot be imported")
        elif svc.name not in SERVICES:
            raise ConfigError(
                f"{pipeline.source}: {svc.name!r} is not a railgrip service (known: "
                f"{', '.join(sorted(SERVICES))}); use --dry-run to see the plan"
            )


def instance_identities(pipeline: Pipeline) -> list[str]:
    """Every service worker's instance name, as :func:`plan` gives it (``--instance`` in
    ``args`` wins): on a secured pipeline, the identity it connects as."""
    out = []
    for svc in pipeline.services:
        for inst in svc.instances():
            if "--instance" in svc.args:
                i = svc.args.index("--instance")
                inst = svc.args[i + 1] if i + 1 < len(svc.args) else inst
            out.append(inst)
    return out


def check_secure(pipeline: Pipeline) -> None:
    """ConfigError unless the secure directory of a secured ``pipeline`` has the router's
    files, secures the pipeline's fleet and holds an identity for every service worker."""
    if pipeline.secure is None:
        return
    from railgrip.io.secure import read_fleet, router_identity

    made = read_fleet(pipeline.secure)
    router_identity(pipeline.secure)
    if made.fleet != pipeline.fleet:
        raise ConfigError(
            f"{pipeline.source}: {pipeline.secure!r} secures fleet {made.fleet!r}, not the "
            f"pipeline's {pipeline.fleet!r}"
        )
    missing = [i for i in instance_identities(pipeline) if i not in made.services]
    if missing:
        raise ConfigError(
            f"{pipeline.source}: {pipeline.secure!r} has no service identity for "
            f"{', '.join(missing)} (it has {', '.join(made.services)}); write one with "
            f"`railgrip secure init {pipeline.secure} --fleet {made.fleet} --trains "
            f"{','.join(made.trains)} --services {','.join([*made.services, *missing])} --force`"
        )


def _probe_identity(pipeline: Pipeline) -> Any:
    """The identity ``railgrip up`` checks a secured router with: ``status`` if the
    directory has it (a reader), else the first service worker's."""
    from railgrip.io.secure import client_identity, read_fleet

    made = read_fleet(pipeline.secure)
    names = ["status"] if "status" in made.services else instance_identities(pipeline)[:1]
    if not names:
        raise ConfigError(f"{pipeline.secure!r}: no service identity to check the router with")
    return client_identity(pipeline.secure, "services", names[0])


class _ArgsRefused(Exception):
    """What :class:`_ArgsParser` raises where argparse would print the usage and exit."""


class _ArgsParser(argparse.ArgumentParser):
    """A service's parser as ``railgrip NAME`` parses (no abbreviated options), raising
    :class:`_ArgsRefused` instead of exiting; no ``--help``, which args cannot ask for."""

    def __init__(self, prog: str):
        super().__init__(prog=prog, allow_abbrev=False, add_help=False)

    def error(self, message: str):
        raise _ArgsRefused(message)


def check_service_args(pipeline: Pipeline) -> None:
    """ConfigError naming the pipeline file, the service and the argument, unless the command
    line of every worker of every railgrip service (as :func:`plan` writes it: the launcher's
    options, then ``args``) parses with that service's own ``configure``. ``module`` entries
    and names that are no railgrip service are left to :func:`check_runnable`."""
    cmds = iter(plan(pipeline)[1:])
    for svc in pipeline.services:
        lines = [next(cmds) for _ in svc.here()]
        if svc.module is not None or svc.name not in SERVICES:
            continue
        parser = _ArgsParser(f"railgrip {svc.name}")
        importlib.import_module(SERVICES[svc.name][0]).configure(parser)
        for cmd in lines:
            try:
                parser.parse_args(cmd[2:])
            except _ArgsRefused as exc:
                raise ConfigError(
                    f"{pipeline.source}: [[service]] {svc.name!r}: {exc} (args = "
                    f"{list(svc.args)!r}; see `railgrip {svc.name} --help`)"
                ) from None


# --------------------------------------------------------------------------------------
# Children
# --------------------------------------------------------------------------------------


def _router_ready(pipeline: Pipeline, timeout_s: float) -> None:
    """Return once the router of ``pipeline`` accepts a client session (ConfigError after
    ``timeout_s`` [s])."""
    from railgrip.io.bus import wait_for_router

    wait_for_router(
        pipeline.listen,
        timeout_s,
        config_file=pipeline.zenoh_config,
        secure=_probe_identity(pipeline) if pipeline.secure is not None else None,
    )


def up_instance(pipeline: Pipeline) -> str:
    """The instance of ``up``'s own stats and token: ``up``, or ``up-<host>``."""
    return "up" if pipeline.host is None else f"up-{pipeline.host}"


@contextlib.contextmanager
def _supervisor_bus(pipeline: Pipeline) -> Iterator[Any]:
    """The session ``up`` publishes its own stats through (service ``up``, instance ``up``),
    or None on a secured pipeline whose directory has no identity ``up``."""
    from railgrip.io.bus import Bus, BusOptions

    kw: dict[str, Any] = {}
    if pipeline.secure is not None:
        from railgrip.io.secure import read_fleet

        if "up" not in read_fleet(pipeline.secure).services:
            print(
                f"up: {pipeline.secure!r} has no service identity 'up': the restart counters "
                "are not published (add `up` to `railgrip secure init --services`)",
                file=sys.stderr,
                flush=True,
            )
            yield None
            return
        kw = {"secure": pipeline.secure, "identity": "up"}
    opts = BusOptions(
        connect=(pipeline.listen,),
        zenoh_config=pipeline.zenoh_config,
        fleet=pipeline.fleet,
        instance=up_instance(pipeline),
        stats_interval_s=1.0,
        **kw,
    )
    with Bus.open(opts) as bus:
        try:
            yield bus
        finally:
            bus.close()


def run_pipeline(
    pipeline: Pipeline,
    *,
    grace_s: float = 5.0,
    router_timeout_s: float = 10.0,
    data: str | os.PathLike | None = None,
    standby: bool = True,
    policy: RestartPolicy | None = None,
) -> int:
    """Start ``pipeline`` (router first, then every service worker) with its data folder
    ``data`` (:func:`data_dir`), supervise it (restarts, standbys:
    :mod:`railgrip.orchestrate.supervise`) and stop everything on SIGINT/SIGTERM or when no
    service is left running. Exit status 0 when the last run of every child ended with 0 and
    none was given up on."""
    cmds = plan(pipeline, data)
    check_runnable(pipeline)
    check_service_args(pipeline)
    check_secure(pipeline)
    if uses_data(pipeline):
        folder_ = data_dir(pipeline, data)
        try:
            folder_.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"cannot create the data folder {folder_}: {exc}") from None
    pairs = [(s.name, inst) for s in pipeline.services for _, inst in s.here()]
    slots = [Slot("router", "-", cmds[0], router=True)]
    slots += [Slot(n, i, cmd) for (n, i), cmd in zip(pairs, cmds[1:], strict=True)]
    supervisor = Supervisor(
        slots,
        router_ready=lambda timeout_s: _router_ready(pipeline, timeout_s),
        open_bus=lambda: _supervisor_bus(pipeline),
        fleet=pipeline.fleet,
        instance=up_instance(pipeline),
        policy=policy,
        standby=standby,
        grace_s=grace_s,
        router_timeout_s=router_timeout_s,
    )
    with signals_to(supervisor):
        return supervisor.run()
