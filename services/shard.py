"""Shards by rule: which of a service's workers serves a train, from a stable hash of its id
over the workers alive, and the hand-over of trains when a worker dies or comes back.

``railgrip lsq --shard 1/3`` (and kbf) is worker 1 of 3: it subscribes to every train's key
and keeps the samples of the trains it owns, dropping the others in zenoh's callback before
anything is decoded or queued (the Service's ``admit`` hook; counted in its stats as
``extra["not_mine"]``, not as ``received``). ``workers = N`` in a pipeline file without
``shards`` gives worker ``i`` the option ``--shard i/N`` (:mod:`railgrip.orchestrate.launch`):
no train id is written anywhere.

The rule
--------
Rendezvous (highest random weight) hashing: a train belongs to the live worker whose
``blake2b(worker index, train id)`` is the largest. It depends on nothing but the two strings
(not on Python's per-process ``hash``, not on the order trains appear), so every process
computes the same owner from the same set of live workers; every train has exactly one owner
among them; and when a worker leaves the set only its own trains move, each to the worker
that is second for it, spread evenly over the others (and back when it returns).

Membership and hand-over (liveliness)
-------------------------------------
Each worker declares the liveliness token ``railgrip/<fleet>/shard/<service>/member/<i>/<n>``
(``n`` a random incarnation id of this process) and watches
``railgrip/<fleet>/shard/<service>/**``. The live set is the indices with a member token. A
token goes when its worker stops, and when its process dies: the router drops a dead
session's tokens as soon as its connection closes (a kill), or when its lease runs out (a
host that vanished without closing it; zenoh's lease, 10 s by default).

No train is served by two workers at once:

- a worker that joins serves nothing until every other live worker has *acknowledged* it,
  with the token ``.../ack/<their n>/<its n>``. A worker acknowledges a member once its worker
  thread has applied a view in which that member is live: by then it has released the
  member's trains (their queued samples processed, their state saved) and takes no new
  sample of them. A worker that serves nothing yet acknowledges at once;
- a worker whose membership view changes hands the change to its worker thread
  (:meth:`Service.call_in_order`, behind the samples already queued): trains it no longer
  owns are released (``handover`` saves their state, their streams are forgotten), trains it
  now owns are taken (their streams start afresh, ``handover`` loads their state); only
  then are the released members acknowledged. A sample queued before the change but
  processed after it is rejected on the worker thread as ``shard_moved``;
- trains of a worker that died are taken when its member token goes: it serves nothing any
  more;
- two workers starting together: each declares its token before it reads the tokens alive
  (a liveliness get through the router after its own declaration), so at least one of them
  sees the other and waits for its acknowledgement;
- a second process with the same index waits (not ready) until the first is gone;
- a worker whose session loses its router (it sees every other worker's token go) serves
  nothing from then on; once its session is back it reads the tokens alive again (as at its
  start) and joins, acknowledged afresh: the others took its trains meanwhile. It waits (at
  most :data:`REJOIN_WAIT_S`) until the workers it saw just before are back in its view: a
  router that restarted in a mesh may not have their tokens yet.

What is moved is counted (``extra["trains_taken"]``, ``extra["trains_released"]``) and logged
with the time from the membership change to the hand-over done on the worker thread.

The owner of a sample is read from its key (``railgrip/<fleet>/train/<train>/<stream>``):
the fourth chunk; a key that is not a train key belongs to no shard and is dropped.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import queue
import re
import secrets
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from railgrip.services.common import Service

from railgrip.errors import ConfigError, MessageError
from railgrip.io.keys import shard_key

_SHARD_RE = re.compile(r"(\d+)/(\d+)")
#: keys whose verdict a worker remembers (one per train stream); beyond, it starts afresh
_CACHE_KEYS = 100_000
#: trains whose keys a worker remembers for the hand-over (beyond, the oldest are dropped)
_MAX_TRAINS = 100_000
#: the longest a starting worker waits for the others' acknowledgement before it lets its
#: service start anyway (it serves nothing until acknowledged) [s]
READY_WAIT_S = 20.0
#: how often [s] a worker checks that its session still has a router (besides each token
#: change)
ISOLATION_CHECK_S = 0.5
#: a worker back from an isolation waits up to this long [s] for the workers it saw in the
#: LINGER_S before it (ASSUMPTION: a router that restarted in a mesh has learnt the others'
#: tokens by then), serving nothing meanwhile, before it trusts a smaller set
REJOIN_WAIT_S = 5.0
LINGER_S = 3.0
#: departed incarnations remembered for that wait, beyond which the old ones are dropped
_MAX_LEFT = 1000
_STOP = object()

#: ``handover(state, mine) -> state``: on the worker thread, after the view changed;
#: ``mine(train)`` says whether this worker owns ``train`` now
Handover = Callable[[Any, Callable[[str], bool]], Any]


def weight(worker: int, train: str) -> int:
    """The rendezvous weight of ``train`` for worker ``worker``: 64 bits of blake2b."""
    data = f"{worker}/{train}".encode()
    return int.from_bytes(hashlib.blake2b(data, digest_size=8).digest(), "big")


def owner(train: str, workers: int | Iterable[int]) -> int:
    """The worker (of ``range(workers)``, or of the given worker indices) that serves
    ``train``."""
    pool = range(workers) if isinstance(workers, int) else workers
    best = max(pool, key=lambda w: (weight(w, train), -w), default=None)
    if best is None:
        raise ConfigError(f"no worker to serve train {train!r}")
    return best


@dataclass(frozen=True)
class Shard:
    """Worker ``index`` of ``count``."""

    index: int
    count: int

    def __post_init__(self):
        if not (type(self.count) is int and self.count >= 1):
            raise ConfigError(f"a shard's worker count must be an integer >= 1, got {self.count!r}")
        if not (type(self.index) is int and 0 <= self.index < self.count):
            raise ConfigError(
                f"shard index must be 0..{self.count - 1} for {self.count} workers, "
                f"got {self.index!r}"
            )

    def owns(self, train: str) -> bool:
        """Whether this worker owns ``train`` while all ``count`` workers are alive."""
        return owner(train, self.count) == self.index

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def parse_shard(text: str) -> Shard:
    """``"i/N"`` -> Shard(i, N); argparse's type for ``--shard``."""
    m = _SHARD_RE.fullmatch(text.strip()) if isinstance(text, str) else None
    if m is None:
        raise argparse.ArgumentTypeError(
            f"--shard {text!r}: expected I/N, worker I (from 0) of N, e.g. 0/2"
        )
    try:
        return Shard(int(m.group(1)), int(m.group(2)))
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(f"--shard {text!r}: {exc}") from None


def add_shard_argument(parser: argparse.ArgumentParser) -> None:
    """``--shard I/N``: serve the trains the hash rule gives worker I of N (module
    docstring); instead of ``--trains``."""
    parser.add_argument(
        "--shard",
        type=parse_shard,
        default=None,
        metavar="I/N",
        help="serve the trains a stable hash of their id gives worker I of N (from 0) among "
        "the workers alive, instead of --trains",
    )


def train_inputs(build_key: Any, fleet: str, trains: list[str], shard: Shard | None) -> list[str]:
    """The key expressions of a worker's trains: ``build_key(fleet, t)`` for each of
    ``trains``, or with a shard every train's (``build_key(fleet, "*")``; the filter is the
    shard's). ConfigError for both a shard and a list of trains."""
    if shard is None:
        return [build_key(fleet, t) for t in trains]
    if list(trains) != ["*"]:
        raise ConfigError(
            f"--shard {shard} and --trains {','.join(trains)} both choose the trains: give one"
        )
    return [build_key(fleet, "*")]


def train_of(key: str) -> str | None:
    """The train of a train key (``railgrip/<fleet>/train/<train>/<stream>``), else None."""
    parts = key.split("/")
    return parts[3] if len(parts) == 5 and parts[2] == "train" else None


# --------------------------------------------------------------------------------------
# Membership: what the tokens say (pure)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class View:
    """The live worker indices as one worker sees them, and whether it may serve."""

    live: frozenset[int]
    ready: bool

    def owns(self, me: int, train: str) -> bool:
        return self.ready and owner(train, self.live) == me


class Membership:
    """The member and acknowledgement tokens of one sharded service, seen by worker ``index``
    (incarnation ``nonce``); fed with :meth:`update` per token change."""

    def __init__(self, index: int, nonce: str):
        self.index, self.nonce = index, nonce
        self.members: dict[str, int] = {nonce: index}
        self.acks: set[tuple[str, str]] = set()

    def update(self, key: str, alive: bool) -> None:
        """A token change: ``.../member/<i>/<n>`` or ``.../ack/<from n>/<to n>`` (the last
        three chunks of ``key``); other keys are ignored. This worker's own member token
        never goes while it runs."""
        parts = key.split("/")
        if len(parts) < 3:
            return
        kind, a, b = parts[-3:]
        if kind == "member" and a.isdigit():
            if b == self.nonce:
                return
            if alive:
                self.members[b] = int(a)
            else:
                self.members.pop(b, None)
                self.acks = {x for x in self.acks if b not in x}
        elif kind == "ack":
            if alive:
                self.acks.add((a, b))
            else:
                self.acks.discard((a, b))

    def live(self) -> frozenset[int]:
        return frozenset(self.members.values())

    def others(self) -> set[str]:
        """Incarnations of the other live workers."""
        return {n for n in self.members if n != self.nonce}

    def twin(self) -> bool:
        """Whether another live process has this worker's index."""
        return any(i == self.index for n, i in self.members.items() if n != self.nonce)

    def acknowledged(self) -> bool:
        """Whether every other live worker has acknowledged this one."""
        return all((n, self.nonce) in self.acks for n in self.others())


def moves(trains: Iterable[str], before: View, after: View, me: int) -> tuple[list[str], list[str]]:
    """(taken, released): the trains worker ``me`` owns after but not before, and before but
    not after."""
    taken, released = [], []
    for t in trains:
        a, b = before.owns(me, t), after.owns(me, t)
        if a != b:
            (taken if b else released).append(t)
    return taken, released


# --------------------------------------------------------------------------------------
# A worker of a sharded service
# --------------------------------------------------------------------------------------


class ShardMember:
    """One worker's part in a sharded service (module docstring): the intake filter
    (:meth:`admit`, zenoh's thread), the worker-thread check (:meth:`check`), and a thread
    that follows the tokens and hands trains over through the service's worker thread."""

    def __init__(self, shard: Shard, name: str, fleet: str, handover: Handover | None = None):
        self.shard, self.name, self.fleet = shard, name, fleet
        self.me = shard.index
        self.nonce = secrets.token_hex(8)
        self.handover = handover
        self.members = Membership(self.me, self.nonce)
        none = View(frozenset(), False)
        #: (view, verdicts by key) of the intake filter, replaced together
        self._filter: tuple[View, dict[str, str | None]] = (none, {})
        self._wview, self._wverdicts = none, {}  # the worker thread's
        self._target = none  # the latest view computed from the tokens
        self._pending = 0  # views handed to the worker thread and not applied yet
        self._seeded = False
        self._reseed = False  # isolated since the last reading of the tokens alive
        self._left_at: dict[str, float] = {}  # member incarnation -> when its token went
        self._awaited: set[str] = set()  # those to wait for after an isolation
        self._await_until: float | None = None
        self._gone: set[str] = set()
        self._changed_at = time.monotonic()
        self.trains: dict[str, set[str]] = {}  # train -> keys seen (for the hand-over)
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._ready = threading.Event()
        self._acks: dict[str, Any] = {}
        self._token = self._watch = self._thread = None
        self._warned_twin = False
        self.svc: Service | None = None
        self.log = logging.getLogger(f"railgrip.service.{name}")

    @property
    def prefix(self) -> str:
        return shard_key(self.fleet, self.name)

    # -- zenoh's thread ----------------------------------------------------------------

    def admit(self, key: str) -> str | None:
        """The Service's ``admit``: None for a sample of a train this worker serves, else
        ``"not_mine"``."""
        view, verdicts = self._filter
        v = verdicts.get(key, _STOP)
        if v is _STOP:
            train = train_of(key)
            if train is None:
                v = "not_mine"
            else:
                keys = self.trains.get(train)
                if keys is None:
                    if len(self.trains) >= _MAX_TRAINS:
                        self.trains.pop(next(iter(self.trains)), None)
                    keys = self.trains[train] = set()
                keys.add(key)
                v = None if view.owns(self.me, train) else "not_mine"
            if len(verdicts) >= _CACHE_KEYS:
                verdicts.clear()
            verdicts[key] = v
        return v

    def _on_token(self, key: str, alive: bool) -> None:
        self._events.put(("token", key, alive, time.monotonic()))

    def _isolated(self) -> bool:
        connected = getattr(self.bus, "connected", None)
        return connected is not None and not connected()

    # -- the worker thread -------------------------------------------------------------

    def check(self, key: str) -> None:
        """MessageError ``shard_moved`` for a sample of a train this worker no longer serves
        (queued before a hand-over, processed after it)."""
        mine = self._wverdicts.get(key)
        if mine is None:
            train = train_of(key)
            mine = train is not None and self._wview.owns(self.me, train)
            if len(self._wverdicts) >= _CACHE_KEYS:
                self._wverdicts.clear()
            self._wverdicts[key] = mine
        if not mine:
            raise MessageError("shard_moved", f"{key:.200}: the train was handed to another worker")

    def _apply(self, view: View, changed_at: float) -> None:
        engine = self.svc.engine
        try:
            known = list(self.trains.items())
            taken, released = moves((t for t, _ in known), self._wview, view, self.me)
            keys = dict(known)
            for t in taken:
                for k in list(keys[t]):
                    engine.forget(k)
            if self.handover is not None:
                engine.state = self.handover(engine.state, lambda t: view.owns(self.me, t))
            for t in released:
                for k in list(keys[t]):
                    engine.forget(k)
            self._wview, self._wverdicts = view, {}
            if taken:
                engine.count("trains_taken", len(taken))
            if released:
                engine.count("trains_released", len(released))
            self.log.info(
                "shard %s: workers %s alive%s: took %d train(s), released %d (of %d seen), "
                "%.0f ms after the change",
                self.me,
                sorted(view.live),
                "" if view.ready else " (not acknowledged yet)",
                len(taken),
                len(released),
                len(known),
                (time.monotonic() - changed_at) * 1e3,
            )
        finally:
            self._events.put(("applied", view))

    # -- the membership thread ---------------------------------------------------------

    def _run(self) -> None:
        while True:
            try:
                ev = self._events.get(timeout=ISOLATION_CHECK_S)
            except queue.Empty:
                ev = ("check",)  # the router may have gone without a token event
            if ev is _STOP:
                return
            try:
                self._handle(ev)
            except Exception:
                self.log.exception("shard %s: membership event %r failed", self.me, ev[:2])

    def _handle(self, ev: tuple) -> None:
        kind = ev[0]
        if kind in ("token", "seed"):
            _, key, alive, at = ev
            if kind == "seed" and key in self._gone:
                return  # read alive at the start, gone since
            if not alive and not self._seeded:
                self._gone.add(key)
            before = self.members.others()
            self.members.update(key, alive)
            for n in before - self.members.others():
                self._left_at[n] = at
            if len(self._left_at) > _MAX_LEFT:
                self._left_at = {n: t for n, t in self._left_at.items() if t >= at - LINGER_S}
            self._changed_at = at
        elif kind == "seeded":
            self._seeded = True
        elif kind == "applied":
            self._pending -= 1
        self._reconcile()

    def _reconcile(self) -> None:
        m = self.members
        if m.twin() and not self._warned_twin:
            self._warned_twin = True
            self.log.warning(
                "shard %s: another live worker has index %s; serving nothing until it is gone",
                self.me,
                self.me,
            )
        isolated = self._isolated()
        now = time.monotonic()
        if isolated:
            if not self._reseed:  # the workers seen lately, to wait for when back
                lately = now - LINGER_S
                self._awaited = m.others() | {n for n, t in self._left_at.items() if t >= lately}
                self._await_until = None
                if self._target.ready:
                    self.log.warning(
                        "shard %s: no router; serving nothing until every live worker has "
                        "acknowledged this one again",
                        self.me,
                    )
            self._seeded, self._reseed = False, True
        elif self._reseed:  # back: read the tokens alive again, as at the start
            self._seed()  # (a failure is tried again at the next check)
            self._reseed = False
            self._await_until = now + REJOIN_WAIT_S
        if self._await_until is not None and (
            now >= self._await_until or self._awaited <= m.others()
        ):
            self._await_until = None  # every worker seen before is back, or long enough
        awaiting = self._await_until is not None
        ready = not isolated and (
            self._target.ready
            or (self._seeded and not awaiting and not m.twin() and m.acknowledged())
        )
        target = View(m.live(), ready)
        if target != self._target:
            held = self._target.ready  # the worker thread holds (or will hold) trains
            self._target = target
            if held or target.ready or self._pending:  # keep the views in order
                self._pending += 1
                at = self._changed_at
                if not self.svc.call_in_order(lambda: self._apply(target, at)):
                    return  # stopping
            else:  # nothing held, nothing to take: no hand-over
                self._wview, self._wverdicts = target, {}
            self._filter = (target, {})
            if target.ready:
                self._ready.set()
        if self._pending == 0:
            want = m.others()
            for n in want - self._acks.keys():
                self._acks[n] = self.bus.token(f"{self.prefix}/ack/{self.nonce}/{n}")
            for n in self._acks.keys() - want:
                self._acks.pop(n).undeclare()

    # -- lifecycle ---------------------------------------------------------------------

    def start(self, bus: Any, svc: Service) -> None:
        """Join: watch the tokens, declare this worker's, read those alive, and wait (up to
        :data:`READY_WAIT_S`) for the others' acknowledgement."""
        self.bus, self.svc = bus, svc
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-shard", daemon=True)
        self._thread.start()
        self._watch = bus.watch_tokens(f"{self.prefix}/**", self._on_token)
        self._token = bus.token(f"{self.prefix}/member/{self.me}/{self.nonce}")
        self._seed()
        if not self._ready.wait(READY_WAIT_S):
            self.log.warning(
                "shard %s: not acknowledged by every live worker after %.0f s; starting, "
                "serving nothing until it is",
                self.me,
                READY_WAIT_S,
            )

    def _seed(self) -> None:
        """Read the tokens alive (after this worker's own token is declared: a get through
        the router) and queue them, then ``seeded``; a token seen going before they are
        handled is not taken as alive."""
        self._gone = set()
        now = time.monotonic()
        for key in self.bus.alive(f"{self.prefix}/**"):
            self._events.put(("seed", key, True, now))
        self._events.put(("seeded",))

    def stop(self) -> None:
        """Leave (after the service saved its state): the survivors take the trains."""
        if self._thread is None:
            return
        self._events.put(_STOP)
        self._thread.join()
        self._thread = None
        self._watch.undeclare()
        for tok in self._acks.values():
            tok.undeclare()
        self._acks.clear()
        self._token.undeclare()

    @property
    def ready(self) -> bool:
        """Whether this worker serves its trains (acknowledged, and it has a router)."""
        return self._target.ready


def service(
    shard: Shard | None, *args: Any, handover: Handover | None = None, **kwargs: Any
) -> Service:
    """``Service(*args, **kwargs)``, or with ``shard`` a worker of a sharded service: the
    Service with the shard's intake filter (``admit``), its worker-thread check ahead of the
    decoder, and the membership joined in ``on_start`` and left after ``on_stop``.
    ``handover(state, mine) -> state`` moves the service's per-train state on a change.
    The ShardMember is the Service's ``shard`` attribute."""
    if shard is None:
        return Service(*args, **kwargs)
    name, options = args[0], args[1]
    member = ShardMember(shard, name, options.fleet, handover)
    decoder = kwargs.pop("decoder", None)
    expect = kwargs.pop("expect", None)
    if decoder is None:
        from railgrip.io.codec import decode

        def decoder(_key: str, payload: bytes) -> Any:
            return decode(payload, expect)

    def checked(key: str, payload: bytes) -> Any:
        member.check(key)
        return decoder(key, payload)

    inner_start, inner_stop = kwargs.pop("on_start", None), kwargs.pop("on_stop", None)

    def on_start(state: Any, ctx: Any) -> Any:
        if inner_start is not None:
            state = inner_start(state, ctx)
        member.start(ctx.bus, svc)
        return state

    def on_stop(state: Any, ctx: Any) -> None:
        try:
            if inner_stop is not None:
                inner_stop(state, ctx)
        finally:
            member.stop()

    svc = Service(
        *args,
        decoder=checked,
        admit=member.admit,
        on_start=on_start,
        on_stop=on_stop,
        **kwargs,
    )
    svc.shard = member
    return svc
