"""Shared fixtures: a real zenoh router on 127.0.0.1, railgrip child processes, an in-memory bus.

``zenoh_router`` (session scope) starts ``railgrip router`` on a free loopback port and yields
its endpoint, e.g. ``"tcp/127.0.0.1:40123"``. ``spawn`` starts child processes (a railgrip
command or ``python -m module``) pointed at it and stops any still running at the end of the
test. ``bus`` is a client :class:`railgrip.io.bus.Bus` on that router. ``fake_bus`` is an
in-memory stand-in with the same methods, to run :class:`railgrip.services.common.Service` without
zenoh. Tests that start real processes are marked ``@pytest.mark.e2e``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Proc:
    """A child process whose stdout/stderr go to files (no pipe can fill up and block it)."""

    argv: list[str]
    popen: subprocess.Popen
    out_path: Path
    err_path: Path

    @property
    def stdout(self) -> str:
        return self.out_path.read_text()

    @property
    def stderr(self) -> str:
        return self.err_path.read_text()

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 10.0) -> int:
        """Send ``sig`` and wait for the exit code; SIGKILL (and fail) if it does not exit."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                return self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
                raise AssertionError(
                    f"{self.argv} did not exit {timeout_s} s after {signal.Signals(sig).name}; "
                    f"stderr:\n{self.stderr}"
                ) from None
        return self.popen.returncode

    def wait_output(self, text: str, timeout_s: float = 10.0, stream: str = "stdout") -> str:
        """Wait until ``text`` appears in the child's stdout (or stderr); the output so far.
        Gives up after ``timeout_s`` or :data:`PATIENCE_S`, whichever is longer, or when the
        child exits."""
        deadline = time.monotonic() + max(timeout_s, PATIENCE_S)
        while True:
            out = self.stdout if stream == "stdout" else self.stderr
            if text in out:
                return out
            if self.popen.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(
                    f"{text!r} not in the {stream} of {self.argv} (rc {self.popen.poll()}):\n"
                    f"stdout:\n{self.stdout}\nstderr:\n{self.stderr}"
                )
            time.sleep(0.02)


def start_process(argv: list[str], log_dir: Path, tag: str) -> Proc:
    """Start ``sys.executable *argv`` in the repository, output to ``log_dir/tag.{out,err}``.
    Its user state folder is ``log_dir/state`` (``railgrip up``'s default data folder is in
    it): no test reads or leaves state in the user's."""
    out_path, err_path = log_dir / f"{tag}.out", log_dir / f"{tag}.err"
    env = dict(os.environ, PYTHONUNBUFFERED="1", XDG_STATE_HOME=str(log_dir / "state"))
    with open(out_path, "w") as out, open(err_path, "w") as err:
        popen = subprocess.Popen(
            [sys.executable, *argv],
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=err,
            env=env,
            process_group=0,
        )
    return Proc([sys.executable, *argv], popen, out_path, err_path)


@pytest.fixture(scope="session")
def zenoh_router(tmp_path_factory) -> str:
    """A real ``railgrip router`` on a free 127.0.0.1 port; yields its endpoint."""
    from railgrip.io.bus import wait_for_router

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log_dir = tmp_path_factory.mktemp("router")
    proc = start_process(["-m", "railgrip.cli", "router", "--listen", endpoint], log_dir, "router")
    try:
        proc.wait_output("router listening on", timeout_s=10.0)
        wait_for_router(endpoint, timeout_s=10.0)
    except BaseException:
        proc.stop(signal.SIGKILL)
        raise
    yield endpoint
    proc.stop(signal.SIGTERM)


@pytest.fixture
def spawn(tmp_path) -> Callable[..., Proc]:
    """``spawn(*argv, tag=...)`` starts ``python *argv``; ``spawn.railgrip(cmd, endpoint,
    *args)`` starts ``railgrip cmd --connect endpoint *args``. All are stopped at teardown."""
    procs: list[Proc] = []
    counter = iter(range(1000))

    def _spawn(*argv: str, tag: str | None = None) -> Proc:
        p = start_process(list(argv), tmp_path, tag or f"proc{next(counter)}")
        procs.append(p)
        return p

    def _railgrip(command: str, endpoint: str, *args: str, tag: str | None = None) -> Proc:
        return _spawn("-m", "railgrip.cli", command, "--connect", endpoint, *args, tag=tag)

    _spawn.railgrip = _railgrip  # type: ignore[attr-defined]
    yield _spawn
    for p in procs:
        if p.popen.poll() is None:
            p.popen.kill()
            p.popen.wait()


@pytest.fixture
def bus(zenoh_router):
    """A client Bus on the test router."""
    from railgrip.io.bus import Bus, BusOptions

    with Bus.open(BusOptions(connect=(zenoh_router,), instance="pytest")) as b:
        yield b
        b.close()


#: Bound [s] on a wait that includes starting a railgrip process (imports, numba's cached
#: kernels, a zenoh session, the liveliness token): seconds on an idle machine, many times
#: that with every core kept busy by other work. It only catches a hang: a watched process
#: that exits fails the wait at once (``wait_until(watch=...)``).
STARTUP_S = 120.0

#: The shortest wait for a condition [s]. A figure a test names (``wait_until(..., 5)``) is
#: what the wait takes on an idle machine; with every core busy a child can take many times
#: that, so no wait gives up before this. A wait bounds a hang; it never asserts a speed
#: (speeds are measured in bench/).
PATIENCE_S = 60.0


def wait_until(
    predicate: Callable[[], object],
    timeout_s: float = 10.0,
    what: str = "",
    watch: Iterable[Proc] = (),
) -> object:
    """Poll ``predicate`` every 20 ms until it returns something truthy; that value. Fails
    at once, with its stderr, when a process of ``watch`` has exited meanwhile. Gives up after
    ``timeout_s`` or :data:`PATIENCE_S`, whichever is longer."""
    timeout_s = max(timeout_s, PATIENCE_S)
    deadline = time.monotonic() + timeout_s
    watch = list(watch)
    while True:
        value = predicate()
        if value:
            return value
        for p in watch:
            if p.popen.poll() is not None:
                raise AssertionError(
                    f"{p.argv} exited (rc {p.popen.returncode}) while waiting for "
                    f"{what or predicate}; stderr:\n{p.stderr}"
                )
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or predicate}")
        time.sleep(0.02)


def wait_alive(bus, key: str, proc: Proc, timeout_s: float = STARTUP_S) -> None:
    """Wait until the liveliness token ``key`` of the process ``proc`` is declared (it
    declares it last, when it is ready), failing at once if ``proc`` exits first."""
    wait_until(lambda: bus.alive(key, 1.0), timeout_s, f"{key} alive", watch=[proc])


# --------------------------------------------------------------------------------------
# In-memory bus
# --------------------------------------------------------------------------------------


def key_matches(pattern: str, key: str) -> bool:
    """Does the concrete ``key`` match the key expression ``pattern`` (``*`` one chunk,
    ``**`` any number of chunks)? Enough of zenoh's matching for the fake bus."""

    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])

    return match(pattern.split("/"), key.split("/"))


class _Handle:
    def __init__(self, registry: list, entry):
        self._registry, self._entry = registry, entry

    def undeclare(self) -> None:
        if self._entry in self._registry:
            self._registry.remove(self._entry)


class _TokenHandle:
    def __init__(self, bus, key: str):
        self._bus, self._key = bus, key

    def undeclare(self) -> None:
        if self._key in self._bus.tokens:
            self._bus.tokens.remove(self._key)
            self._bus._tell(self._key, False)


class FakeResponder:
    def __init__(self):
        self.replies: list[tuple[str, bytes]] = []
        self.errors: list[str] = []
        self.done = threading.Event()

    def reply(self, key: str, payload: bytes) -> None:
        self.replies.append((key, payload))

    def error(self, text: str) -> None:
        self.errors.append(text)

    def finish(self) -> None:
        self.done.set()

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.finish()


class FakeBus:
    """The methods of railgrip.io.bus.Bus, in memory. ``deliver(key, payload)`` plays a
    sample arriving from zenoh; ``published`` lists every ``put``."""

    def __init__(self):
        self.published: list[tuple[str, bytes]] = []
        self.subs: list[tuple[str, Callable]] = []
        self.qables: list[tuple[str, Callable]] = []
        self.tokens: list[str] = []
        self.watchers: list[tuple[str, Callable]] = []
        #: what ``connected()`` says (a test takes the router away by setting it False)
        self.up = True
        self._lock = threading.Lock()

    def put(self, key: str, payload: bytes, *, block: bool = True) -> None:
        assert isinstance(payload, bytes)
        with self._lock:
            self.published.append((key, payload))

    def subscribe(self, key_expr: str, on_sample: Callable) -> _Handle:
        entry = (key_expr, on_sample)
        self.subs.append(entry)
        return _Handle(self.subs, entry)

    def queryable(self, key_expr: str, on_query: Callable) -> _Handle:
        entry = (key_expr, on_query)
        self.qables.append(entry)
        return _Handle(self.qables, entry)

    def token(self, key: str) -> _TokenHandle:
        self.tokens.append(key)
        self._tell(key, True)
        return _TokenHandle(self, key)

    def connected(self) -> bool:
        return self.up

    def watch_tokens(self, key_expr: str, on_change: Callable) -> _Handle:
        """``on_change(key, alive)`` for the tokens alive now, then for every change."""
        entry = (key_expr, on_change)
        self.watchers.append(entry)
        for t in list(self.tokens):
            if key_matches(key_expr, t):
                on_change(t, True)
        return _Handle(self.watchers, entry)

    def _tell(self, key: str, alive: bool) -> None:
        for pattern, cb in list(self.watchers):
            if key_matches(pattern, key):
                cb(key, alive)

    def deliver(self, key: str, payload: bytes) -> int:
        """Hand a sample to every matching subscriber; how many got it."""
        targets = [cb for pattern, cb in list(self.subs) if key_matches(pattern, key)]
        for cb in targets:
            cb(key, payload)
        return len(targets)

    def get(self, selector: str, timeout_s: float = 2.0, payload: bytes | None = None):
        from railgrip.io.bus import Request

        key_expr, _, params = selector.partition("?")
        parameters = dict(p.split("=", 1) for p in params.split(";") if p)
        out = []
        for pattern, cb in list(self.qables):
            if key_matches(pattern, key_expr) or key_matches(key_expr, pattern):
                r = FakeResponder()
                cb(Request(key_expr, parameters, payload), r)
                assert r.done.wait(timeout_s), f"query {selector} was never finished"
                out += r.replies
        return out

    def alive(self, key_expr: str, timeout_s: float = 2.0) -> list[str]:
        return sorted(t for t in self.tokens if key_matches(key_expr, t))

    def close(self) -> None:
        pass

    def on(self, prefix: str) -> list[tuple[str, bytes]]:
        """Published (key, payload) whose key starts with ``prefix``."""
        with self._lock:
            return [(k, p) for k, p in self.published if k.startswith(prefix)]


@pytest.fixture
def fake_bus() -> FakeBus:
    return FakeBus()
