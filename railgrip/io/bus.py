"""The zenoh bus: the one place that builds a zenoh configuration and opens sessions.

Every railgrip process (services, the router, the launcher, ``railgrip status``) builds its
zenoh configuration with :func:`make_config` and opens its session with :func:`open_session`,
so that the safety settings below hold everywhere:

- multicast scouting and gossip are off: a process only talks to the endpoints it is given;
- without an explicit zenoh config file, every endpoint must be a loopback address
  (``127.0.0.0/8``, ``::1`` or ``localhost``); a file given with ``--zenoh-config`` is how a
  deployment (compose.yaml, several machines, TLS, auth) says otherwise;
- ``scouting/delay`` is 0: with scouting off there is nothing to wait for, and zenoh's default
  makes opening a router session take 0.5 s instead of about 3 ms;
- a session that loses its router tries again after 50 ms, then every 0.1 s (:data:`RECONNECT`,
  zenoh's ``connect/retry``; its default starts at 1 s and grows to 4 s): a restarted router
  is in use again within a tenth of a second of listening, unless a ``--zenoh-config`` file
  says otherwise;
- a client's :meth:`Bus.put` while it has no router raises :class:`NotDelivered` (zenoh would
  drop the message without a word), which the services count as ``publish_failed``;
- with ``--secure DIR`` (a directory ``railgrip secure init`` wrote, :mod:`railgrip.io.secure`)
  every endpoint must be ``tls/...``: a service connects with mutual TLS and user/password as
  its identity ``DIR/services/<instance>/`` (the instance defaults to the command's name), a
  tool such as ``railgrip status`` as ``DIR/services/<command>/``, a train as
  ``DIR/trains/<id>/`` (:meth:`BusOptions.train_config`), and the router with the access
  control of ``DIR/router/``. A directory written without TLS (``secure init --no-tls``)
  takes any endpoint but ``tls/...`` and user/password alone. Without ``--secure`` the bus is
  open to any process that reaches the port; the router says so when it starts.

Command-line flags shared by every service come from :func:`add_bus_arguments` and are read
back with :meth:`BusOptions.from_args`.

Endpoints have the zenoh form ``<protocol>/<host>:<port>`` (``tcp/127.0.0.1:7447``,
``tcp/[::1]:7447``), optionally followed by ``?metadata`` or ``#config``.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import logging
import os
import re
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from railgrip.errors import ConfigError, RailgripError
from railgrip.io import secure as _secure

#: Where a service connects when told nothing else: a router on this machine.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: The same with ``--secure``: the router's TLS endpoint.
DEFAULT_SECURE_ENDPOINT = "tls/127.0.0.1:7447"
#: Encoding set on every railgrip publication and reply.
MSGPACK = "application/msgpack"
MODES = ("client", "peer", "router")
#: Protocols whose address part is ``host:port``.
_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_INSTANCE_BAD = re.compile(r"[^A-Za-z0-9_.-]+")
#: zenoh ``connect/retry``: how soon a session tries its router again [ms]
#: the consolidation of a get that keeps every reply (zenoh's default keeps one per key: of
#: two queryables answering on one key, the client would see one reply and never the other)
EVERY_REPLY = zenoh.ConsolidationMode.NONE
_ENCODING = zenoh.Encoding(MSGPACK)
#: publishers a Bus keeps declared (one per key put to; the least recently used goes first):
#: more trains than a service serves at once (bench: 325 on one pipeline)
MAX_PUBLISHERS = 1024
RECONNECT = {"period_init_ms": 50, "period_max_ms": 100, "period_increase_factor": 2}

log = logging.getLogger("railgrip.bus")


# --------------------------------------------------------------------------------------
# Endpoints
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Endpoint:
    """A parsed zenoh endpoint ``protocol/host:port``."""

    protocol: str
    host: str
    port: int
    text: str

    @property
    def is_loopback(self) -> bool:
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_endpoint(text: str, *, role: str = "connect") -> Endpoint:
    """Parse ``text`` as a zenoh endpoint; ``role`` ('connect' or 'listen') names the flag.

    Raises ConfigError naming the endpoint and the expected form. Port 0 (any free port) is
    accepted only for ``listen``.
    """
    if not isinstance(text, str) or not text:
        raise ConfigError(f"{role} endpoint must be a non-empty string like {DEFAULT_ENDPOINT}")
    core = re.split(r"[?#]", text, maxsplit=1)[0]
    protocol, sep, address = core.partition("/")
    if not sep or not address:
        raise ConfigError(
            f"{role} endpoint {text!r} is not of the form <protocol>/<host>:<port>, "
            f"e.g. {DEFAULT_ENDPOINT}"
        )
    if protocol not in _HOST_PORT_PROTOCOLS:
        raise ConfigError(
            f"{role} endpoint {text!r}: protocol {protocol!r} is not one of "
            f"{', '.join(_HOST_PORT_PROTOCOLS)}"
        )
    m = re.fullmatch(r"\[([0-9A-Fa-f:.]+)\]:(\d+)|([^:\[\]]+):(\d+)", address)
    if m is None:
        raise ConfigError(
            f"{role} endpoint {text!r}: address {address!r} is not <host>:<port> "
            "(IPv6 hosts in brackets, e.g. tcp/[::1]:7447)"
        )
    host = m.group(1) or m.group(3)
    port = int(m.group(2) or m.group(4))
    if not 0 <= port <= 65535 or (port == 0 and role != "listen"):
        raise ConfigError(f"{role} endpoint {text!r}: port must be 1-65535, got {port}")
    return Endpoint(protocol, host, port, text)


def _check_endpoints(
    endpoints: Sequence[str], role: str, loopback_only: bool, tls_only: bool | None = None
) -> list[str]:
    """``endpoints`` checked; ``tls_only`` True: every one ``tls/...``; False: none is (a
    secured bus without TLS has no certificate to offer); None: either."""
    if isinstance(endpoints, str):
        raise ConfigError(
            f"{role} endpoints must be a list of strings, got the string {endpoints!r}"
        )
    out = []
    for text in endpoints:
        ep = parse_endpoint(text, role=role)
        if tls_only and ep.protocol != "tls":
            raise ConfigError(
                f"{role} endpoint {text!r}: a secured bus (--secure) uses TLS endpoints only, "
                f"e.g. {DEFAULT_SECURE_ENDPOINT}"
            )
        if tls_only is False and ep.protocol == "tls":
            raise ConfigError(
                f"{role} endpoint {text!r}: the secure directory has no certificates (written "
                f"with --no-tls): use a tcp endpoint, e.g. {DEFAULT_ENDPOINT}"
            )
        if loopback_only and not ep.is_loopback:
            raise ConfigError(
                f"{role} endpoint {text!r} is not a loopback address: without a zenoh config "
                "file railgrip only uses 127.0.0.1 (or ::1, localhost); pass --zenoh-config "
                "FILE to deploy across machines"
            )
        out.append(text)
    return out


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


def make_config(
    *,
    mode: str = "client",
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    config_file: str | os.PathLike | None = None,
    secure: _secure.ClientIdentity | _secure.RouterIdentity | None = None,
) -> zenoh.Config:
    """Build the zenoh configuration for one railgrip process.

    Parameters
    ----------
    mode
        ``client`` (services: talk to a router), ``peer`` or ``router``.
    connect
        Endpoints to connect to. ``None`` means the file's endpoints when ``config_file`` is
        given, else ``[DEFAULT_ENDPOINT]``.
    listen
        Endpoints to listen on. ``None`` means the file's endpoints when ``config_file`` is
        given, else none. A router needs at least one.
    config_file
        A zenoh JSON5/YAML config file loaded first; our settings are applied on top. Giving
        one lifts the loopback-only rule for ``connect``/``listen``.
    secure
        An identity of a secure directory (:func:`railgrip.io.secure.client_identity`, or
        :func:`~railgrip.io.secure.router_identity` for a router): its TLS, user/password
        (and for a router access control) settings are applied too, every endpoint must be
        ``tls/...``, and ``connect`` defaults to :data:`DEFAULT_SECURE_ENDPOINT` (an identity
        without TLS: user/password and access control only, no ``tls/...`` endpoint, the
        default endpoint :data:`DEFAULT_ENDPOINT`).

    Raises ConfigError for an unknown mode, a malformed or (without a file) non-loopback
    endpoint, a non-TLS endpoint with a TLS ``secure`` (a TLS one with one without TLS), a
    router with nothing to listen on, or an unreadable config file.
    """
    if mode not in MODES:
        raise ConfigError(f"zenoh mode must be one of {', '.join(MODES)}, got {mode!r}")
    loopback_only = config_file is None
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ConfigError(f"zenoh config file {str(path)!r} does not exist or is not a file")
        try:
            conf = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh config file {str(path)!r} cannot be read: {exc}") from exc
    else:
        conf = zenoh.Config()
        if connect is None:
            tls = secure is not None and secure.tls
            default = DEFAULT_SECURE_ENDPOINT if tls else DEFAULT_ENDPOINT
            connect = [default] if mode != "router" else []
        if listen is None:
            listen = []
    settings: dict[str, Any] = {
        "mode": mode,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "scouting/delay": 0,
    }
    if config_file is None:
        settings["connect/retry"] = RECONNECT
    tls_only = None if secure is None else secure.tls
    if connect is not None:
        settings["connect/endpoints"] = _check_endpoints(
            connect, "connect", loopback_only, tls_only
        )
    if listen is not None:
        settings["listen/endpoints"] = _check_endpoints(listen, "listen", loopback_only, tls_only)
    if mode == "router" and config_file is None and not settings["listen/endpoints"]:
        raise ConfigError(f"a router needs a listen endpoint, e.g. {DEFAULT_ENDPOINT}")
    if secure is not None:
        if config_file is not None:
            for role in ("connect", "listen"):
                if role not in settings:
                    _check_endpoints(config_endpoints(conf, role), role, False, tls_only)
        if isinstance(secure, _secure.RouterIdentity) != (mode == "router"):
            raise ConfigError(
                f"a {mode} uses {'the router' if mode == 'router' else 'a client'} identity "
                "of the secure directory"
            )
        settings.update(secure.settings())
    for key, value in settings.items():
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh rejected {key} = {value!r}: {exc}") from exc
    return conf


def config_endpoints(conf: zenoh.Config, role: str = "connect") -> list[str]:
    """The ``connect`` or ``listen`` endpoints a configuration holds (for messages and logs)."""
    value = json.loads(conf.get_json(f"{role}/endpoints"))
    if isinstance(value, dict):  # mode-dependent form {"router": [...], "peer": [...]}
        mode = json.loads(conf.get_json("mode")) or "peer"
        value = value.get(mode, [])
    return list(value or [])


# --------------------------------------------------------------------------------------
# Sessions
# --------------------------------------------------------------------------------------


def _open_with_retry(conf: zenoh.Config, wait_s: float, period_s: float = 0.05) -> zenoh.Session:
    deadline = time.monotonic() + max(wait_s, 0.0)
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                where = ", ".join(config_endpoints(conf)) or "(no connect endpoint)"
                raise ConfigError(
                    f"cannot open a zenoh session to {where} within {wait_s:g} s ({exc}); "
                    "start a router (`railgrip router` or `railgrip up`) or fix --connect"
                ) from exc
            time.sleep(period_s)
            period_s = min(period_s * 1.5, 0.5)


@contextmanager
def open_session(conf: zenoh.Config, *, wait_s: float = 0.0) -> Iterator[zenoh.Session]:
    """Open a zenoh session, retrying for up to ``wait_s`` [s], and close it on exit.

    A client session cannot open while no router answers; the retries cover a router that is
    still starting. Raises ConfigError when the time is up.
    """
    session = _open_with_retry(conf, wait_s)
    try:
        yield session
    finally:
        session.close()


def wait_for_router(
    endpoint: str = DEFAULT_ENDPOINT,
    timeout_s: float = 10.0,
    *,
    config_file: str | os.PathLike | None = None,
    secure: _secure.ClientIdentity | None = None,
) -> float:
    """Block until a zenoh router accepts a client session at ``endpoint``.

    Returns the time waited [s]; raises ConfigError after ``timeout_s`` [s]. A TCP accept is
    not enough (the port can be open before zenoh answers), so this opens and closes a real
    client session (as the identity ``secure`` on a secured router).
    """
    conf = make_config(mode="client", connect=[endpoint], config_file=config_file, secure=secure)
    t0 = time.monotonic()
    session = _open_with_retry(conf, timeout_s)
    session.close()
    return time.monotonic() - t0


def declare_token(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    """Declare a liveliness token; it disappears when undeclared or the session ends."""
    return session.liveliness().declare_token(key)


def declare_publisher(session: zenoh.Session, key: str, *, block: bool = False) -> zenoh.Publisher:
    """Declare a reliable msgpack publisher on ``key``.

    ``block=True`` makes ``put`` wait when zenoh's transmit queue is full instead of dropping
    the message (back-pressure for pipeline outputs; never use it on a zenoh callback thread).
    """
    cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
    return session.declare_publisher(
        key,
        encoding=_ENCODING,
        congestion_control=cc,
        reliability=zenoh.Reliability.RELIABLE,
    )


def declare_subscriber(
    session: zenoh.Session,
    key_expr: str,
    callback: Callable[[zenoh.Sample], Any] | None = None,
    *,
    capacity: int = 1024,
) -> zenoh.Subscriber:
    """Subscribe to ``key_expr``.

    With ``callback``, zenoh calls it for each sample on its own thread: keep it short and
    never block in it. Without, samples go into a bounded FIFO channel of ``capacity``
    items read with ``sub.recv()`` / ``sub.try_recv()``; note that a full FIFO makes zenoh
    wait, which stalls that subscription.
    """
    if callback is not None:
        return session.declare_subscriber(key_expr, callback)
    if capacity < 1:
        raise ConfigError(f"subscriber capacity must be >= 1, got {capacity}")
    return session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))


def declare_queryable(
    session: zenoh.Session,
    key_expr: str,
    callback: Callable[[zenoh.Query], Any],
    *,
    complete: bool = False,
) -> zenoh.Queryable:
    """Declare a queryable; ``callback(query)`` runs on a zenoh thread.

    A query can be kept and answered later from another thread: ``with query:
    query.reply(key, payload)``; leaving the ``with`` block ends the reply stream.
    """
    return session.declare_queryable(key_expr, callback, complete=complete)


# --------------------------------------------------------------------------------------
# Bytes-level bus: what services/common.py runs on (a fake with the same methods drives
# services in memory in tests)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Request:
    """A query as a service sees it: ``selector`` = ``key_expr`` [``?`` parameters]."""

    key_expr: str
    parameters: dict[str, str] = field(default_factory=dict)
    payload: bytes | None = None

    @property
    def selector(self) -> str:
        if not self.parameters:
            return self.key_expr
        return self.key_expr + "?" + ";".join(f"{k}={v}" for k, v in self.parameters.items())


class Responder:
    """Answers one zenoh query, possibly later and from another thread.

    ``reply`` may be called several times; ``finish`` (or leaving a ``with`` block) ends the
    reply stream, after which the querier's ``get`` returns.
    """

    def __init__(self, query: zenoh.Query):
        self._query = query
        self._done = False

    def reply(self, key: str, payload: bytes) -> None:
        self._query.reply(key, payload, encoding=zenoh.Encoding(MSGPACK))

    def error(self, text: str) -> None:
        self._query.reply_err(text.encode())

    def finish(self) -> None:
        if not self._done:
            self._done = True
            self._query.drop()

    def __enter__(self) -> Responder:
        return self

    def __exit__(self, *_exc) -> None:
        self.finish()


class NotDelivered(RailgripError):
    """A message put while the session had no router to give it to (it is dropped)."""


class Bus:
    """A zenoh session seen as bytes in, bytes out: the transport under every service.

    Keys are plain strings, payloads plain ``bytes``; callbacks run on zenoh threads and must
    return quickly. A key's first put goes out without a publisher; from its second a
    publisher is declared and reused, the :data:`MAX_PUBLISHERS` most recently used kept (the
    least recently used is undeclared first): a stream of new keys (trains) never accumulates
    declarations in the session and the router, and one-off keys declare nothing (a
    declaration with its put costs 0.36 ms against 0.026 ms for a put without one, measured
    over a local router). ``client``: the session reaches the others through a router only, so a put
    without one is :class:`NotDelivered`.
    """

    def __init__(self, session: zenoh.Session, *, client: bool = False):
        self.session = session
        self.client = client
        self._publishers: OrderedDict[tuple[str, bool], zenoh.Publisher] = OrderedDict()
        self._pub_lock = threading.Lock()
        #: keys put to once (no publisher yet), least recently first
        self._once: OrderedDict[tuple[str, bool], None] = OrderedDict()
        #: publishers undeclared to make room (least recently used first)
        self.publishers_evicted = 0

    @classmethod
    @contextmanager
    def open(
        cls, options: BusOptions, *, mode: str = "client", train: str | None = None
    ) -> Iterator[Bus]:
        """Open a session from ``options`` (waiting ``options.wait_router_s`` for a router);
        with ``train``, as that train (:meth:`BusOptions.train_config`)."""
        conf = options.config(mode) if train is None else options.train_config(train)
        with open_session(conf, wait_s=options.wait_router_s) as session:
            yield cls(session, client=mode == "client")

    def put(self, key: str, payload: bytes, *, block: bool = True) -> None:
        """Publish ``payload`` on ``key`` (``block``: wait while zenoh's queue is full).
        NotDelivered, and nothing sent, when a client session has no router (the check asks
        zenoh for the session's routers: microseconds)."""
        if self.client and not self.session.info.routers_zid():
            raise NotDelivered(f"no router session: {key} not delivered")
        pubs, k = self._publishers, (key, block)
        with self._pub_lock:  # the worker and the stats thread both put
            pub = pubs.get(k)
            if pub is not None:
                pubs.move_to_end(k)
            elif k in self._once:  # the second put on the key: a stream, declared
                del self._once[k]
                pub = pubs[k] = declare_publisher(self.session, key, block=block)
                while len(pubs) > MAX_PUBLISHERS:
                    pubs.popitem(last=False)[1].undeclare()
                    self.publishers_evicted += 1
            else:  # a key's first put goes without a publisher (declaring one costs 14x)
                self._once[k] = None
                while len(self._once) > MAX_PUBLISHERS:
                    self._once.popitem(last=False)
        if pub is None:
            cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            self.session.put(key, payload, encoding=_ENCODING, congestion_control=cc)
        else:
            pub.put(payload)

    def connected(self) -> bool:
        """Whether the session reaches the others: a client session has a router (a peer or
        router session always does)."""
        return not self.client or bool(self.session.info.routers_zid())

    def subscribe(self, key_expr: str, on_sample: Callable[[str, bytes], Any]) -> Any:
        """Call ``on_sample(key, payload)`` for every PUT on ``key_expr``; returns a handle
        with ``undeclare()``. DELETE samples are ignored (railgrip never deletes)."""

        def callback(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                on_sample(str(sample.key_expr), sample.payload.to_bytes())

        return declare_subscriber(self.session, key_expr, callback)

    def queryable(self, key_expr: str, on_query: Callable[[Request, Responder], Any]) -> Any:
        """Call ``on_query(request, responder)`` for every query on ``key_expr``."""

        def callback(query: zenoh.Query) -> None:
            params = dict(query.parameters) if query.parameters else {}
            payload = query.payload.to_bytes() if query.payload is not None else None
            on_query(Request(str(query.key_expr), params, payload), Responder(query))

        return declare_queryable(self.session, key_expr, callback)

    def token(self, key: str) -> Any:
        return declare_token(self.session, key)

    def get(
        self, selector: str, timeout_s: float = 2.0, payload: bytes | None = None
    ) -> list[tuple[str, bytes]]:
        """Query ``selector``; the successful replies as ``(key, payload)``, errors skipped."""
        kwargs: dict[str, Any] = {"timeout": timeout_s}
        if payload is not None:
            kwargs["payload"] = payload
        out = []
        for reply in self.session.get(selector, **kwargs):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def alive(self, key_expr: str, timeout_s: float = 2.0) -> list[str]:
        """Keys of the liveliness tokens matching ``key_expr``, sorted."""
        replies = self.session.liveliness().get(key_expr, timeout=timeout_s)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def watch_tokens(self, key_expr: str, on_change: Callable[[str, bool], Any]) -> Any:
        """Call ``on_change(key, alive)`` (on a zenoh thread) for every liveliness token
        matching ``key_expr`` that appears (those alive now first) or goes; returns a handle
        with ``undeclare()``."""

        def callback(sample: zenoh.Sample) -> None:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self.session.liveliness().declare_subscriber(key_expr, callback, history=True)

    def close(self) -> None:
        for pub in self._publishers.values():
            pub.undeclare()
        self._publishers.clear()


# --------------------------------------------------------------------------------------
# Command-line flags
# --------------------------------------------------------------------------------------


def default_instance() -> str:
    """``<hostname>-<pid>``, restricted to characters valid in a key-expression chunk."""
    host = _INSTANCE_BAD.sub("-", socket.gethostname().split(".")[0]).strip("-") or "host"
    return f"{host}-{os.getpid()}"


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def _chunk(text: str) -> str:
    if not text or _INSTANCE_BAD.search(text):
        raise argparse.ArgumentTypeError(
            f"{text!r} must be non-empty and use only letters, digits, '_', '.', '-'"
        )
    return text


def add_bus_arguments(parser: argparse.ArgumentParser, *, service: bool = True) -> None:
    """Add the flags every railgrip service has (read back with BusOptions.from_args).

    ``service=False`` (tools such as ``railgrip status``) adds only ``--connect``,
    ``--zenoh-config``, ``--secure``, ``--fleet`` and ``--log-level``.
    """
    g = parser.add_argument_group("bus")
    g.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help=f"zenoh router endpoint, repeatable (default: {DEFAULT_ENDPOINT}, or the "
        "endpoints of --zenoh-config)",
    )
    g.add_argument(
        "--zenoh-config",
        metavar="FILE",
        default=None,
        help="zenoh config file (JSON5/YAML) applied first; needed for non-loopback endpoints",
    )
    who = "DIR/services/<instance>/" if service else "DIR/services/<command>/"
    g.add_argument(
        "--secure",
        metavar="DIR",
        default=None,
        help=f"connect with TLS and user/password as the identity {who} of a secure directory "
        f"(`railgrip secure init`); endpoints tls/..., default {DEFAULT_SECURE_ENDPOINT} "
        f"(a directory written with --no-tls: user/password only, default {DEFAULT_ENDPOINT})",
    )
    g.add_argument("--fleet", type=_chunk, default="default", help="fleet name (key prefix)")
    parser.set_defaults(bus_service=service)
    if service:
        _add_service_only(g)
    g.add_argument(
        "--log-level",
        default="info",
        choices=["debug", "info", "warning", "error"],
        help="stderr log level",
    )


def _add_service_only(g: Any) -> None:
    g.add_argument(
        "--instance",
        type=_chunk,
        default=None,
        help="instance name of this process (default: <hostname>-<pid>; with --secure, the "
        "command's name)",
    )
    g.add_argument(
        "--stats-interval",
        type=_positive_float,
        default=2.0,
        metavar="S",
        help="seconds between ServiceStats publications",
    )


@dataclass(frozen=True)
class BusOptions:
    """What a service needs to join the bus: endpoints, fleet, instance and cadence, and on
    a secured bus the secure directory and the identity (under ``DIR/services/``) it
    connects as."""

    connect: tuple[str, ...] | None = None
    zenoh_config: str | None = None
    fleet: str = "default"
    instance: str = field(default_factory=default_instance)
    stats_interval_s: float = 2.0  # [s]
    log_level: str = "info"
    wait_router_s: float = 10.0  # [s] how long a starting service waits for its router
    secure: str | None = None
    identity: str | None = None

    def __post_init__(self):
        for name in ("fleet", "instance"):
            v = getattr(self, name)
            if not isinstance(v, str) or not v or _INSTANCE_BAD.search(v):
                raise ConfigError(
                    f"{name} {v!r} must be non-empty and use only letters, digits, '_', '.', '-'"
                )
        if (self.secure is None) != (self.identity is None):
            raise ConfigError(
                "a secured bus needs both the secure directory and the identity to connect as "
                f"(got secure={self.secure!r}, identity={self.identity!r})"
            )
        if self.identity is not None:
            _secure.check_identity(self.identity)
        if not self.stats_interval_s > 0:
            raise ConfigError(f"stats interval must be > 0 s, got {self.stats_interval_s!r}")
        if self.wait_router_s < 0:
            raise ConfigError(f"router wait must be >= 0 s, got {self.wait_router_s!r}")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BusOptions:
        """Read back :func:`add_bus_arguments`' flags. With ``--secure``, a service's
        identity is its ``--instance`` (default: the command's name, ``args.command``), a
        tool's the command's name."""
        instance = getattr(args, "instance", None)
        secure = getattr(args, "secure", None)
        identity = None
        if secure is not None:
            service = getattr(args, "bus_service", True)
            identity = (instance if service else None) or getattr(args, "command", None)
            if identity is None:
                raise ConfigError(
                    "--secure DIR needs --instance NAME: the identity DIR/services/NAME/ to "
                    "connect as"
                )
            if service:
                instance = identity
        return cls(
            connect=tuple(args.connect) if args.connect else None,
            zenoh_config=args.zenoh_config,
            fleet=args.fleet,
            instance=instance or default_instance(),
            stats_interval_s=getattr(args, "stats_interval", 2.0),
            log_level=args.log_level,
            secure=secure,
            identity=identity,
        )

    def _identity(self, kind: str, name: str) -> _secure.ClientIdentity:
        ident = _secure.client_identity(self.secure, kind, name)
        if ident.fleet != self.fleet:
            raise ConfigError(
                f"{self.secure!r} secures fleet {ident.fleet!r}, not {self.fleet!r}: pass "
                f"--fleet {ident.fleet}"
            )
        return ident

    def config(self, mode: str = "client") -> zenoh.Config:
        """This process's zenoh configuration (as its identity on a secured bus)."""
        ident = self._identity("services", self.identity) if self.secure is not None else None
        return make_config(
            mode=mode, connect=self.connect, config_file=self.zenoh_config, secure=ident
        )

    def train_config(self, train: str) -> zenoh.Config:
        """The configuration of a client session as train ``train`` (``DIR/trains/<id>/``):
        what ``railgrip replay --secure`` publishes each train's frames through. ConfigError
        on an unsecured bus, where a train has no identity."""
        if self.secure is None:
            raise ConfigError(f"train {train!r} has an identity only on a secured bus (--secure)")
        ident = self._identity("trains", train)
        return make_config(connect=self.connect, config_file=self.zenoh_config, secure=ident)
