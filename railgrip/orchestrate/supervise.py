"""Supervision of the processes ``railgrip up`` starts: restarts, standbys, no orphans.

:func:`railgrip.orchestrate.launch.run_pipeline` builds the command lines; :class:`Supervisor`
runs them: the router first, then every service worker, each in a :class:`Slot` that holds the
running process (and its standby) for as long as ``up`` runs.

Restarts
--------
A process that ends with a non-zero status or a signal while ``up`` runs is restarted: the
router on the same endpoint, a service with the same command line (so the same instance,
state file and snapshot). The delay before a restart (:class:`RestartPolicy`) is 0 for the
first failure after a stable run (a standby takes over at once), then 0.5 s doubling up to
30 s; a run of 60 s or more is stable and resets it. A run shorter than 10 s is a quick
failure, and after 5 quick failures in a row (a service that crashes as it starts: a bad
argument, an unreadable state file) ``up`` gives up on it and says why: its exit status and
the last lines of its stderr. A process that exits 0 was stopped on purpose (someone sent it
SIGINT or SIGTERM) and is not restarted. When no service is left running ``up`` stops; when
it gives up on the router, everything stops.

Standbys
--------
Starting a railgrip service takes seconds before it can take a frame (importing numpy, scipy
and numba, loading the compiled kernels, a full garbage collection of all that), which at 10
frames per second is what a cold restart would lose. So for every railgrip command (the
router and each service worker; not ``module`` entries) ``up`` keeps a standby: a second
process of the same command line that has done what depends on no state (imported the
command's module and the railgrip modules its functions import, called its ``preload()`` if
it has one, frozen the result out of the garbage collector's sight) and waits on its stdin.
When the running process fails, the standby is told to go: it parses its arguments, opens its
session, loads its state file and subscribes, in a fraction of a second; a new standby is
started for the next time (what a kill costs, measured: docs/NOTES.md). Standbys start one at
a time (each costs as much CPU as a start), the router's first, and only while every service
is alive (its liveliness token is seen) or has run :data:`STANDBY_AFTER_S`: they do not slow
the pipeline's own start. A standby is one more idle process per worker (its memory: the
imported modules); ``railgrip up --no-standby`` starts none, and every restart is a cold
start.

Children die with their parent
------------------------------
Every child runs in a process group of its own (a Ctrl-C in the terminal reaches only ``up``,
which stops them in order) and, on Linux, with the parent-death signal SIGKILL
(``prctl(PR_SET_PDEATHSIG)``, set in the child before it runs the command): a ``railgrip up``
killed with SIGKILL takes its children and standbys with it. The signal follows the thread
that started the child, so every child is started from the thread that runs
:meth:`Supervisor.run`. Stop signals go to each child's process group.

Output
------
Every child's stdout and stderr pass through ``up`` line by line (stdout to stdout, stderr to
stderr); the last :data:`TAIL_LINES` lines of stderr are kept for the report of a failure.

Counters
--------
``up`` is a service on the bus itself (``railgrip/<fleet>/service/up/up``), whose ServiceStats
``extra`` has, per process, ``restarts/<key>``, ``standby/<key>`` (1 while a standby is ready
to take over) and ``gave_up/<key>`` (1 once given up on), where ``<key>`` is ``router``, the
service's name (``kbf``) or ``<name>/<instance>`` when they differ (``kbf/kbf-0``);
``railgrip status`` prints them with the other services' extra counters.
"""

from __future__ import annotations

import ast
import collections
import contextlib
import ctypes
import gc
import importlib
import inspect
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, TextIO

from railgrip.errors import ConfigError

#: the line a standby prints on stdout once it is ready to take over (not forwarded)
STANDBY_READY = "railgrip standby ready"
#: the line the router prints once it listens
ROUTER_READY = "router listening on"
#: lines of a child's stderr kept for the report of its failure
TAIL_LINES = 5
#: standbys start once every service is alive or has run this long [s]
STANDBY_AFTER_S = 30.0
#: the period of the supervision loop when nothing wakes it [s]
POLL_S = 0.2

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_STANDBY_CODE = (
    "import sys; from railgrip import cli; from railgrip.orchestrate.supervise import "
    "standby_main; sys.exit(standby_main(sys.argv[1:], cli))"
)


# --------------------------------------------------------------------------------------
# Restart policy (pure)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RestartPolicy:
    """When to restart a failed process, and when to give up on it.

    first_s, max_s
        Delay before the second restart in a row [s], doubling for each further one up to
        ``max_s`` [s]; the first restart after a stable run is immediate.
    stable_s
        A run at least this long [s] resets the back-off.
    quick_s, max_quick
        A run shorter than ``quick_s`` [s] is a quick failure; after ``max_quick`` of them in
        a row the process is given up on.
    """

    first_s: float = 0.5
    max_s: float = 30.0
    stable_s: float = 60.0
    quick_s: float = 10.0
    max_quick: int = 5

    def __post_init__(self):
        for name in ("first_s", "max_s", "stable_s", "quick_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 < v < float("inf")):
                raise ConfigError(f"restart policy: {name} must be a number > 0, got {v!r}")
        if self.max_s < self.first_s:
            raise ConfigError(f"restart policy: max_s {self.max_s} is below first_s {self.first_s}")
        if type(self.max_quick) is not int or self.max_quick < 1:
            raise ConfigError(f"restart policy: max_quick must be >= 1, got {self.max_quick!r}")

    def delay(self, failures: int) -> float:
        """Seconds before the restart after failure number ``failures`` (1 = the first since
        the last stable run): 0, then ``first_s``, doubling, at most ``max_s``."""
        if failures <= 1:
            return 0.0
        return min(self.first_s * 2.0 ** (failures - 2), self.max_s)


@dataclass
class Backoff:
    """One process's failures: since its last stable run, and quick ones in a row."""

    failures: int = 0
    quick: int = 0

    def failed(self, run_s: float, policy: RestartPolicy) -> float | None:
        """A run of ``run_s`` [s] ended in failure: the delay before the restart [s], or None
        to give up."""
        if run_s >= policy.stable_s:
            self.failures = 0
        self.failures += 1
        self.quick = self.quick + 1 if run_s < policy.quick_s else 0
        if self.quick >= policy.max_quick:
            return None
        return policy.delay(self.failures)


# --------------------------------------------------------------------------------------
# Child processes
# --------------------------------------------------------------------------------------


def executable(cmd: list[str]) -> list[str]:
    """A :func:`railgrip.orchestrate.launch.plan` command line as this interpreter runs it."""
    if cmd[0] == "railgrip":
        return [sys.executable, "-m", "railgrip.cli", *cmd[1:]]
    if cmd[0] == "python":
        return [sys.executable, *cmd[1:]]
    return list(cmd)


def standby_command(cmd: list[str]) -> list[str]:
    """The command line of a standby for the railgrip command ``cmd`` (:func:`standby_main`)."""
    if cmd[0] != "railgrip":
        raise ConfigError(f"only railgrip commands have standbys, not {cmd[0]!r}")
    return [sys.executable, "-c", _STANDBY_CODE, *cmd[1:]]


def child_env() -> dict[str, str]:
    """The environment of every child: ours, with our import path (so that a ``module``
    entry this process can import, such as a test's service, imports in the child too) and
    unbuffered output."""
    path = [p for p in sys.path if p] + [p for p in [os.environ.get("PYTHONPATH")] if p]
    return dict(os.environ, PYTHONPATH=os.pathsep.join(path), PYTHONUNBUFFERED="1")


def _die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that gives the child SIGKILL when this process dies (Linux), or None
    where there is no parent-death signal."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl
    parent = os.getpid()

    def preexec() -> None:  # in the child, between fork and exec: no allocation to speak of
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the signal was armed
            os._exit(1)

    return preexec


@dataclass(eq=False)
class Child:
    """One process ``up`` started, its output pumps and what they noticed."""

    name: str
    instance: str
    cmd: list[str]
    proc: subprocess.Popen
    #: started as a standby: waits for "go" on its stdin
    standby: bool = False
    #: monotonic time of its start (of its "go", for a standby) [s]
    started: float = field(default_factory=time.monotonic)
    tail: collections.deque = field(default_factory=lambda: collections.deque(maxlen=TAIL_LINES))
    #: a standby has printed STANDBY_READY
    ready: threading.Event = field(default_factory=threading.Event)
    #: the router has printed ROUTER_READY
    listening: threading.Event = field(default_factory=threading.Event)
    reported: bool = False
    #: the threads forwarding its stdout and stderr
    pumps: list[threading.Thread] = field(default_factory=list)

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def state(self) -> str:
        rc = self.proc.poll()
        if rc is None:
            return "standby" if self.standby else "running"
        if rc < 0:
            return f"killed by {signal.Signals(-rc).name}"
        return f"exited {rc}"

    def go(self) -> bool:
        """Tell a standby to take over; False if it cannot hear it any more (it died)."""
        try:
            self.proc.stdin.write("go\n")
            self.proc.stdin.close()
        except (BrokenPipeError, ValueError, OSError):
            return False
        self.standby = False
        self.started = time.monotonic()
        return True


def _pump(child: Child, stream: TextIO, out: TextIO, stderr: bool) -> None:
    """Forward ``stream`` (a child's stdout or stderr) to ``out`` line by line, noticing the
    standby's and the router's ready lines and keeping the tail of stderr."""
    with contextlib.suppress(OSError, ValueError):
        for line in stream:
            if stderr:
                child.tail.append(line.rstrip("\n"))
            elif line.startswith(STANDBY_READY):
                child.ready.set()
                continue
            elif line.startswith(ROUTER_READY):
                child.listening.set()
            with contextlib.suppress(OSError, ValueError):
                out.write(line)
                out.flush()
    with contextlib.suppress(OSError):
        stream.close()


def spawn(name: str, instance: str, cmd: list[str], *, standby: bool = False) -> Child:
    """Start the plan command line ``cmd`` (as a standby with ``standby``): its own process
    group, SIGKILL when this process dies, output pumped through this process."""
    argv = standby_command(cmd) if standby else executable(cmd)
    proc = subprocess.Popen(
        argv,
        stdin=subprocess.PIPE if standby else subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        errors="replace",
        process_group=0,
        preexec_fn=_die_with_parent(),
        env=child_env(),
    )
    child = Child(name, instance, cmd, proc, standby=standby)
    for stream, out, is_err in ((proc.stdout, sys.stdout, False), (proc.stderr, sys.stderr, True)):
        pump = threading.Thread(
            target=_pump,
            args=(child, stream, out, is_err),
            name=f"{name}-{instance}-{'err' if is_err else 'out'}",
            daemon=True,
        )
        pump.start()
        child.pumps.append(pump)
    return child


def stop_children(children: list[Child], grace_s: float) -> None:
    """SIGINT to each child's process group, then SIGTERM after ``grace_s`` [s], then SIGKILL
    after as long again; returns once all have ended and their last lines are forwarded."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [c for c in children if c.proc.poll() is None]
        if not alive:
            break
        for c in alive:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(c.pid, sig)
        deadline = time.monotonic() + grace_s
        for c in alive:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
    for c in children:
        c.proc.wait()
        for pump in c.pumps:
            pump.join(timeout=2.0)  # a grandchild may hold the pipe open: not for ever


def table(children: list[Child]) -> str:
    """Name, instance, pid and state of ``children``, as an aligned table."""
    rows = [("NAME", "INSTANCE", "PID", "STATE")]
    rows += [(c.name, c.instance, str(c.pid), c.state) for c in children]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join(
        "  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows
    )


# --------------------------------------------------------------------------------------
# The standby process
# --------------------------------------------------------------------------------------


def deferred_imports(module: Any) -> list[str]:
    """The railgrip modules that ``module`` imports inside its functions (a command imports
    most of what it runs on in ``run``, so that ``--help`` stays fast), in source order:
    what a standby imports ahead besides the module itself."""
    try:
        tree = ast.parse(inspect.getsource(module))
    except (OSError, TypeError, SyntaxError):
        return []
    found: dict[str, None] = {}
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for n in names:
                if n == "railgrip" or n.startswith("railgrip."):
                    found[n] = None
    return list(found)


def standby_main(argv: list[str], cli: Any) -> int:
    """A standby's body: ``argv`` is a railgrip command line without ``railgrip``, ``cli``
    the module :mod:`railgrip.cli` (what ``railgrip`` runs: the standby is one of its
    commands, held back; it is handed in by the standby's command line). Import the
    command's module and what it imports in its functions (:func:`deferred_imports`), call
    its ``preload()`` if it has one (a module-level function that loads what does not depend
    on state or arguments, e.g. compiled kernels), print :data:`STANDBY_READY`, then wait
    for ``go`` on stdin and run the command (``railgrip.cli.main``). End of input, SIGINT or
    SIGTERM before ``go``: exit 0 at once."""

    def leave(*_: Any) -> None:
        os._exit(0)

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, leave)
    name = argv[0] if argv else ""
    modname = next((m for n, m, _ in cli.COMMANDS if n == name), None)
    if modname is not None:
        cli.build_parser([name])  # imports the command's module and builds its options
        module = importlib.import_module(modname)
        try:
            for dep in deferred_imports(module):
                importlib.import_module(dep)
            preload = getattr(module, "preload", None)
            if callable(preload):
                preload()
        except Exception as exc:  # the command does it again when it runs, and reports it
            print(f"railgrip {name} standby: preloading failed: {exc!r}", file=sys.stderr)
    # what is loaded lives as long as the process: out of the collector's sight now, so that
    # the full collection a service makes as it starts has next to nothing to walk
    gc.collect()
    gc.freeze()
    print(STANDBY_READY, flush=True)
    if sys.stdin.readline().strip() != "go":
        return 0
    fd = os.open(os.devnull, os.O_RDONLY)
    os.dup2(fd, 0)
    os.close(fd)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    return cli.main(argv)


# --------------------------------------------------------------------------------------
# The supervisor
# --------------------------------------------------------------------------------------


@dataclass(eq=False)
class Slot:
    """One process of the pipeline for as long as ``up`` runs: its current run, its standby,
    its restarts."""

    name: str
    instance: str
    cmd: list[str]
    router: bool = False
    child: Child | None = None
    spare: Child | None = None
    restarts: int = 0
    backoff: Backoff = field(default_factory=Backoff)
    #: monotonic time a restart is due [s]
    restart_at: float | None = None
    #: why it stays down for good (exited 0, given up on); None while supervised
    done: str | None = None
    #: the standby's readiness as counted in the stats
    spare_counted: bool = False

    @property
    def who(self) -> str:
        return "router" if self.router else f"{self.name} ({self.instance})"

    @property
    def key(self) -> str:
        """The suffix of its counters in the supervisor's stats: ``router``, the service's
        name when it is also the instance's, else ``<name>/<instance>``."""
        if self.router:
            return "router"
        return self.name if self.instance == self.name else f"{self.name}/{self.instance}"


class Supervisor:
    """Start, watch and restart the router and the services of a plan.

    Parameters
    ----------
    slots
        The router's first, then one per service worker.
    router_ready
        ``router_ready(timeout_s)`` returns once the router accepts sessions (ConfigError
        after ``timeout_s`` [s]).
    open_bus
        ``open_bus()``: a context manager giving the supervisor's own Bus (or None), opened
        once the router is ready; its stats and liveliness make ``up`` visible in ``status``.
    fleet
        For the liveliness keys of the services.
    instance
        The instance of the supervisor's own stats and token (``up``; ``up-<host>`` for one
        host of a pipeline with hosts).
    """

    def __init__(
        self,
        slots: list[Slot],
        *,
        router_ready: Callable[[float], Any],
        open_bus: Callable[[], contextlib.AbstractContextManager],
        fleet: str,
        policy: RestartPolicy | None = None,
        standby: bool = True,
        grace_s: float = 5.0,
        router_timeout_s: float = 10.0,
        log: Callable[[str], None] | None = None,
        instance: str = "up",
    ):
        if not slots or not slots[0].router or any(s.router for s in slots[1:]):
            raise ConfigError("a supervisor needs the router's slot first, and only one")
        self.slots = slots
        self.router_slot = slots[0]
        self.services = slots[1:]
        self.router_ready, self.open_bus, self.fleet = router_ready, open_bus, fleet
        self.instance = instance
        self.policy = policy or RestartPolicy()
        self.standby, self.grace_s, self.router_timeout_s = standby, grace_s, router_timeout_s
        self.log = log or (lambda text: print(f"up: {text}", file=sys.stderr, flush=True))
        self.counts: collections.Counter[str] = collections.Counter()
        self._engine: Any = None
        self._alive: set[str] = set()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.failed = False

    # -- counters ------------------------------------------------------------------------

    def count(self, key: str, n: int = 1) -> None:
        self.counts[key] += n
        if self._engine is not None:
            self._engine.count(key, n)

    @contextlib.contextmanager
    def _publishing(self, bus: Any) -> Iterator[None]:
        """Run the supervisor's own Service (``up``) on ``bus`` while the context lasts."""
        from railgrip.io.bus import BusOptions
        from railgrip.services.common import Service

        opts = BusOptions(fleet=self.fleet, instance=self.instance, stats_interval_s=1.0)
        svc = Service("up", opts, tick=lambda st, _now: (st, None), tick_interval_s=1.0)
        svc.start(bus)
        for key, n in self.counts.items():
            svc.engine.count(key, n)
        self._engine = svc.engine
        try:
            yield
        finally:
            self._engine = None
            svc.stop()

    def _watch_liveliness(self, bus: Any) -> Any:
        """Keep :attr:`_alive` (the fleet's live service tokens) up to date."""
        from railgrip.io.keys import liveliness_key

        def on_change(key: str, alive: bool) -> None:
            if alive:
                self._alive.add(key)
            else:
                self._alive.discard(key)

        return bus.watch_tokens(liveliness_key(self.fleet, "*", "*"), on_change)

    def _is_alive(self, slot: Slot) -> bool:
        from railgrip.io.keys import liveliness_key

        return liveliness_key(self.fleet, slot.name, slot.instance) in self._alive

    # -- running -------------------------------------------------------------------------

    def request_stop(self) -> None:
        self._stop.set()
        self._wake.set()

    def wake(self) -> None:
        self._wake.set()

    def _start_router(self, slot: Slot, child: Child | None = None) -> float:
        """Start the router (or tell its standby ``child`` to go) and wait until it accepts
        sessions; the time it took [s]. ConfigError if it does not."""
        t0 = time.monotonic()
        slot.child = child if child is not None else spawn(slot.name, slot.instance, slot.cmd)
        deadline = t0 + self.router_timeout_s
        while not slot.child.listening.wait(0.02):
            if slot.child.proc.poll() is not None or time.monotonic() > deadline:
                raise ConfigError(
                    f"the router ({' '.join(slot.cmd)}) did not start: {slot.child.state} "
                    f"{' / '.join(slot.child.tail)}; is another process using the port? try "
                    "--listen tcp/127.0.0.1:<port>"
                )
        self.router_ready(max(0.1, deadline - time.monotonic()))
        return time.monotonic() - t0

    def run(self) -> int:
        """Start everything, supervise until :meth:`request_stop` (or until nothing is left
        to run), stop everything; the exit status: 0 when the last run of every process ended
        with 0 and none was given up on."""
        try:
            with contextlib.ExitStack() as stack:
                dt = self._start_router(self.router_slot)
                self.log(f"router ready in {dt:.2f} s")
                for slot in self.slots:
                    for what in ("restarts", "standby"):
                        self.count(f"{what}/{slot.key}", 0)
                bus = stack.enter_context(self.open_bus())
                if bus is not None:
                    stack.enter_context(self._publishing(bus))
                    stack.callback(self._watch_liveliness(bus).undeclare)
                for slot in self.services:
                    slot.child = spawn(slot.name, slot.instance, slot.cmd)
                print(table([s.child for s in self.slots]), flush=True)
                self._loop()
                self.log("stopping")
                self._stop_services(self.grace_s)
            self._stop_router(self.grace_s)  # last: up's own session has closed
            print(table([s.child for s in self.slots if s.child is not None]), flush=True)
            last = [s.child.proc.returncode for s in self.slots if s.child is not None]
            return 1 if self.failed or any(rc != 0 for rc in last) else 0
        finally:  # an exception on the way (the router did not start): leave no orphan
            self._stop_services(1.0)
            self._stop_router(1.0)

    def _loop(self) -> None:
        while not self._stop.is_set():
            due = [s.restart_at for s in self.slots if s.restart_at is not None]
            timeout = POLL_S if not due else max(0.0, min(POLL_S, min(due) - time.monotonic()))
            self._wake.wait(timeout)
            self._wake.clear()
            for slot in self.slots:
                self._tend(slot, time.monotonic())
            if self.router_slot.done is not None:
                self.log(f"the router is down for good ({self.router_slot.done}); stopping")
                self.failed = True
                return
            if self.services and all(s.done is not None for s in self.services):
                self.log("every service has ended; stopping")
                return

    def _tend(self, slot: Slot, now: float) -> None:
        c = slot.child
        if c is not None and not c.reported and c.proc.poll() is not None:
            c.reported = True
            self._ended(slot, now)
        spare = slot.spare
        if spare is not None and spare.proc.poll() is not None:
            self.log(
                f"the standby of {slot.who} (pid {spare.pid}) {spare.state}"
                + (f": {spare.tail[-1]}" if spare.tail else "")
            )
            slot.spare = None
        if slot.restart_at is not None and now >= slot.restart_at:
            self._restart(slot)
        self._tend_standby(slot, now)

    def _ended(self, slot: Slot, now: float) -> None:
        c = slot.child
        run_s = now - c.started
        if c.proc.returncode == 0:
            self._retire(slot, "exited 0")
            self.log(f"{slot.who}, pid {c.pid}, exited 0 after {run_s:.1f} s; not restarted")
            return
        self._failed(slot, run_s)

    def _retire(self, slot: Slot, why: str) -> None:
        """``slot`` stays down for good (``why``); its standby is stopped."""
        slot.done = why
        if slot.spare is not None:
            stop_children([slot.spare], 0.5)
            slot.spare = None

    def _failed(self, slot: Slot, run_s: float) -> None:
        """The current run of ``slot`` failed after ``run_s`` [s]: schedule its restart, or
        give up on it."""
        c = slot.child
        delay = slot.backoff.failed(run_s, self.policy)
        if delay is None:
            n = slot.backoff.quick
            tail = "\n    ".join(c.tail) or "(nothing)"
            self._retire(slot, f"given up after {n} quick failures")
            self.failed = True
            self.count(f"gave_up/{slot.key}")
            self.log(
                f"giving up on {slot.who}: it failed {n} times in a row, each within "
                f"{self.policy.quick_s:g} s of its start; the last run (pid {c.pid}) "
                f"{c.state}, its stderr ended with:\n    {tail}"
            )
            return
        slot.restart_at = time.monotonic() + delay
        last = f": {c.tail[-1]}" if (c.proc.returncode or 0) > 0 and c.tail else ""
        when = "now" if delay == 0 else f"in {delay:g} s"
        self.log(
            f"{slot.who}, pid {c.pid}, {c.state} after {run_s:.1f} s{last}; restarting "
            f"{when} (restart {slot.restarts + 1})"
        )

    def _restart(self, slot: Slot) -> None:
        slot.restart_at = None
        spare, slot.spare = slot.spare, None
        if slot.spare_counted:
            slot.spare_counted = False
            self.count(f"standby/{slot.key}", -1)
        took_over = spare is not None and spare.proc.poll() is None and spare.go()
        if spare is not None and not took_over:
            stop_children([spare], 0.5)
        how = "its standby took over" if took_over else "cold start"
        slot.restarts += 1
        self.count(f"restarts/{slot.key}")
        if not slot.router:
            slot.child = spare if took_over else spawn(slot.name, slot.instance, slot.cmd)
            self.log(f"{slot.who} restarted ({how}), pid {slot.child.pid}")
            return
        try:
            dt = self._start_router(slot, spare if took_over else None)
        except ConfigError as exc:
            self.log(f"the router did not come back: {exc}")
            stop_children([slot.child], 0.5)
            slot.child.reported = True
            self._failed(slot, time.monotonic() - slot.child.started)
            return
        self.log(f"router restarted ({how}), pid {slot.child.pid}, ready in {dt:.2f} s")

    def _tend_standby(self, slot: Slot, now: float) -> None:
        spare = slot.spare
        if spare is not None:
            if spare.ready.is_set() and not slot.spare_counted:
                slot.spare_counted = True
                self.count(f"standby/{slot.key}")
            return
        if slot.spare_counted:
            slot.spare_counted = False
            self.count(f"standby/{slot.key}", -1)
        c = slot.child
        if (
            not self.standby
            or self._stop.is_set()
            or slot.done is not None
            or slot.cmd[0] != "railgrip"
            or c is None
            or c.proc.poll() is not None
        ):
            return
        # one standby preloading at a time, once every process runs: a standby's start costs
        # as much as its service's, which it must not slow down
        if any(s.spare is not None and not s.spare.ready.is_set() for s in self.slots):
            return
        if self.router_slot.child is None or not self.router_slot.child.listening.is_set():
            return
        for s in self.services:
            up = s.child
            if s.done is None and up is not None and up.proc.poll() is None:
                if not (self._is_alive(s) or now - up.started >= STANDBY_AFTER_S):
                    return
        slot.spare = spawn(slot.name, slot.instance, slot.cmd, standby=True)

    def _stop_services(self, grace_s: float) -> None:
        """The services and their standbys."""
        stop_children([c for s in self.services for c in (s.child, s.spare) if c], grace_s)

    def _stop_router(self, grace_s: float) -> None:
        """The router and its standby."""
        stop_children([c for c in (self.router_slot.child, self.router_slot.spare) if c], grace_s)


@contextlib.contextmanager
def signals_to(supervisor: Supervisor) -> Iterator[None]:
    """SIGINT and SIGTERM stop ``supervisor``, SIGCHLD wakes it, while the context lasts."""
    previous = {}
    for s in (signal.SIGINT, signal.SIGTERM):
        previous[s] = signal.signal(s, lambda *_: supervisor.request_stop())
    previous[signal.SIGCHLD] = signal.signal(signal.SIGCHLD, lambda *_: supervisor.wake())
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
