"""The service framework: a pure step function plus the one loop every railgrip service runs.

A service is ``step(state, message) -> (state, outputs)`` (DESIGN.md) and this module is the
loop around it. Writing one::

    from railgrip.io.bus import BusOptions, add_bus_arguments
    from railgrip.records import CreepEstimate, SensorFrame
    from railgrip.services.common import Service, add_trains_argument

    def step(state, frame):                    # pure: no I/O, no clock, no zenoh
        state, est = ...                       # may raise MessageError(reason, detail) to reject
        return state, [(creep_key(frame.fleet, frame.train), est)]

    def configure(parser):                     # `railgrip kbf --help`
        add_bus_arguments(parser)              # --connect --zenoh-config --fleet --instance ...
        add_trains_argument(parser)            # --trains T1,T2 (the launcher's shard)

    def run(args) -> int:
        opts = BusOptions.from_args(args)
        return Service("kbf", opts, inputs=[sensors_key(opts.fleet, t) for t in args.trains],
                       step=step, state=State(), expect=SensorFrame).run()

and one line ``("kbf", "railgrip.services.kbf", "...")`` in ``railgrip/cli.py`` COMMANDS.

Outputs are ``(key, message)`` pairs, each encoded with ``codec.encode``; a ``bytes``
message is published as it is. ``None`` means no outputs.

What the loop does
------------------
1. opens a client session (waiting up to 10 s for the router);
2. subscribes to every input key expression; the zenoh callback asks ``admit(key)``, if
   given, whether to take the sample (a sample it leaves is counted in ``extra`` under the
   name it returns, not as ``received``: a shard's ``not_mine``), then only puts
   ``(key, payload, arrival time)`` on a bounded queue (``queue_size``, default 100 000
   messages, and ``queue_bytes``, default 256 MiB) and returns; a full queue counts a
   ``dropped_queue_full`` rejection;
3. one worker thread takes items off the queue in order (with ``gather_s`` > 0, a sample
   that wakes the idle worker waits that long before it is taken further, so that the
   samples arriving meanwhile are processed in one burst: one thread wake-up for them, and
   kbf's batch; it adds at most ``gather_s`` to each sample's latency):
   ``decoder(key, payload)`` (by default
   ``codec.decode(payload, expect)``), the per-key sequence and time check
   (:class:`SeqTracker`: ``duplicate``, ``out_of_order``, ``seq_jump`` and ``time_jump`` are
   rejected, gaps counted, a stream that really jumped goes on after :data:`EPOCH_FRAMES`
   consistent frames), then ``step``, then publishes the outputs (blocking congestion
   control: back-pressure, never loss); a stream idle for ``idle_s`` (or the least recently
   seen beyond ``max_streams``) is forgotten, with its state through ``evict``;
4. queries on each ``queryables`` key expression are answered on the same worker thread,
   ahead of queued samples: ``handler(state, request) -> [(key, message), ...]``;
   :meth:`Service.call_in_order` runs a function there behind the samples already queued
   (a shard handing trains over);
5. ``tick(state, now_ns) -> (state, outputs)``, if given, runs on the worker thread every
   ``tick_interval_s`` [s] (decay, periodic flushes, paced sources such as replay);
6. a ``ServiceStats`` is published on ``railgrip/<fleet>/stats/<name>/<instance>`` every
   ``--stats-interval`` [s], and that key is also a queryable answering the current counters
   (what ``railgrip status`` asks); the liveliness token
   ``railgrip/<fleet>/service/<name>/<instance>`` is declared last, when everything is ready.

Every state change happens on the worker thread, so ``step``, ``tick`` and the query
handlers never race. A MessageError from decode or step rejects the input with
``MessageError.reason``, logged once per reason per 10 s, and the service keeps running; any
other exception from decode, step, tick or a put (any ``BaseException`` but an exit request:
zenoh's ``PanicException`` is one) is counted as ``internal_error`` (``publish_failed`` for a
put) and logged with its traceback (same rate limit). A rejected input leaves the state
unchanged. Every counter saturates at :data:`INT_MAX`, so the stats always encode.

Counters (cumulative since start)
---------------------------------
received   samples zenoh delivered (every one ends processed, rejected or dropped)
published  output messages put on the bus
rejected   by reason: decode reasons (see railgrip.records), ``duplicate``, ``out_of_order``,
           ``seq_jump``, ``time_jump``, ``dropped_queue_full``, ``internal_error``,
           ``output_invalid``, step reasons
gaps       sequence numbers missing on the inputs (sum over keys)
lag_ms     the largest, over one stats interval, of (step done - ``origin_ns``) for inputs
           that carry a non-zero ``origin_ns`` (end-to-end latency since the sensor frame
           was first published); without such inputs, (step done - zenoh arrival). The
           interval is the running one once it has processed an input, else the latest
           completed interval that did: a reader that comes after the interval closed, or
           while the service is idle, still gets the latest figure. None only before the
           first input is processed
extra      ``queue_depth``, ``queue_ms`` (largest arrival-to-step-done in the same interval
           as ``lag_ms``), ``lag_age_s`` (time from the end of that interval to the stats
           message [s]; 0 for the running interval), ``queries``, ``seq_restarts``,
           ``seq_epochs`` (streams that went on after a jump), ``streams`` (input streams
           held), ``evicted`` (streams forgotten), ``publishers`` (declared on the bus),
           ``publish_failed``, ``dropped_on_stop``

Stopping
--------
SIGINT or SIGTERM: undeclare the subscriptions and queryables (stop intake), drain the queue,
run ``on_stop(state, ctx)`` (snapshot, close a file), publish the final stats, undeclare the
token, close the session, exit 0 (1 if ``on_stop`` failed). A second signal abandons the
drain (what is left is counted as ``dropped_on_stop``).

Testing
-------
``step`` is tested on plain messages. :class:`Engine` is the loop without threads or zenoh
(``engine.feed(key, payload)``); ``Service.start(bus)`` runs the real threads on any object
with the methods of :class:`railgrip.io.bus.Bus` (an in-memory fake in the tests).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import gc
import logging
import math
import queue
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from railgrip.errors import ConfigError, MessageError

Output = tuple[str, Any]
Step = Callable[[Any, Any], tuple[Any, Iterable[Output] | None]]
Tick = Callable[[Any, int], tuple[Any, Iterable[Output] | None]]
QueryHandler = Callable[[Any, Any], Iterable[Output] | None]

#: seconds between two log lines about the same rejection reason
LOG_EVERY_S = 10.0
_STOP = object()
_WAKE = object()
_CALL = object()
_MAX_PENDING_QUERIES = 1000


class _Intake:
    """The worker's input queue: a :class:`queue.SimpleQueue` (C; no condition variable and
    no lock allocated per wait, as :class:`queue.Queue` has) bounded by a count of the items
    in it, kept under a lock. ``put_nowait`` raises :class:`queue.Full` at ``maxsize`` items;
    ``put`` retries for up to ``timeout`` [s]; ``get`` raises :class:`queue.Empty`."""

    __slots__ = ("_q", "_n", "_lock", "maxsize")

    def __init__(self, maxsize: int):
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._n = 0
        self._lock = threading.Lock()
        self.maxsize = maxsize

    def qsize(self) -> int:
        return self._n

    def put_nowait(self, item: Any) -> None:
        with self._lock:
            if self._n >= self.maxsize:
                raise queue.Full
            self._n += 1
            self._q.put(item)

    def put(self, item: Any, timeout: float) -> None:
        end = time.monotonic() + timeout
        while True:
            try:
                self.put_nowait(item)
                return
            except queue.Full:
                if time.monotonic() >= end:
                    raise
                time.sleep(0.001)

    def get(self, timeout: float) -> Any:
        item = self._q.get(timeout=timeout)
        with self._lock:
            self._n -= 1
        return item


_NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")
#: the largest counter published (railgrip.records.INT_MAX, a signed 64-bit word): counters
#: saturate there, so the stats always encode
INT_MAX = 2**63 - 1
#: what ends a process on purpose: never counted as an internal error, always let through
_EXIT_REQUESTS = (KeyboardInterrupt, SystemExit, GeneratorExit)
#: bound of a service's input queue in bytes (keys and payloads): 256 MiB, 170 000 sensor
#: frames, or 16 of the largest payload the codec reads
QUEUE_BYTES = 256 * 1024 * 1024
#: the longest ``gather_s`` [s] a service may set (the per-stage latency target is 20 ms)
MAX_GATHER_S = 0.01
#: a stream with no accepted input for this long [s] is forgotten with its state (``evict``):
#: ASSUMPTION, a train out of service (in service it sends 10 frames a second, standing too)
IDLE_S = 300.0


# --------------------------------------------------------------------------------------
# Sequence checking
# --------------------------------------------------------------------------------------


#: the most sequence numbers a stream may skip in one step: more is a ``seq_jump`` (1000
#: frames: 100 s of a train's sensor frames, 500 s of its adhesion estimates)
MAX_SEQ_JUMP = 1000
#: how far a stream's time (``t0_ns`` or ``t_ns``) may run ahead in one step beyond what its
#: seq advance and the receiver's clock allow [s]: more is a ``time_jump``
TIME_SLACK_S = 60.0
#: the fastest a stream's time may run against the receiver's clock [-] (a replay ``--rate``;
#: ``--fast`` steps 0.1 s of stream time a frame, well inside TIME_SLACK_S)
MAX_SPEEDUP = 100.0
#: consistent frames (consecutive seq, time within the bounds) after a rejected jump, or
#: after a run of out_of_order frames, that start a new epoch of the stream: a counter
#: glitch costs this many frames, and no one frame can lock a stream
EPOCH_FRAMES = 3
#: streams (input keys) whose history is kept; beyond, the least recently seen is evicted
MAX_STREAMS = 100_000


@dataclass(frozen=True)
class SeqVerdict:
    """What one sequence number means given the last accepted one on its stream.

    kind: ``first`` (no history), ``ok`` (last + 1), ``gap`` (jumped ahead by at most
    :data:`MAX_SEQ_JUMP`; ``missing`` numbers never came), ``duplicate`` (equal to the last),
    ``out_of_order`` (below the last: a late or replayed message), ``restart`` (0 after a
    higher number: the publisher started again), ``seq_jump`` (further ahead than
    MAX_SEQ_JUMP), ``time_jump`` (its time further ahead than the stream's rate and the
    receiver's clock allow), ``epoch`` (the :data:`EPOCH_FRAMES`-th consistent frame after
    rejected ones: the stream goes on from here). ``first``, ``ok``, ``gap``, ``restart`` and
    ``epoch`` are accepted.
    """

    kind: str
    missing: int = 0

    @property
    def accepted(self) -> bool:
        return self.kind in ("first", "ok", "gap", "restart", "epoch")

    @property
    def reason(self) -> str | None:
        """The rejection reason, or None when accepted."""
        return None if self.accepted else self.kind


def seq_verdict(last: int | None, seq: int, max_jump: int = MAX_SEQ_JUMP) -> SeqVerdict:
    """Judge ``seq`` against ``last``, the last accepted number on the stream (pure)."""
    if last is None:
        return SeqVerdict("first")
    if seq == last + 1:
        return SeqVerdict("ok")
    if seq > last + 1:
        if seq - last - 1 > max_jump:
            return SeqVerdict("seq_jump")
        return SeqVerdict("gap", seq - last - 1)
    if seq == last:
        return SeqVerdict("duplicate")
    if seq == 0:
        return SeqVerdict("restart")
    return SeqVerdict("out_of_order")


class _Stream:
    """One stream's history: the last accepted frame and a candidate new epoch."""

    __slots__ = ("seq", "t_ns", "recv_ns", "cand", "n_cand")

    def __init__(self, seq: int, t_ns: int | None, recv_ns: int):
        self.seq, self.t_ns, self.recv_ns = seq, t_ns, recv_ns
        self.cand: tuple[int, int | None, int] | None = None  # (seq, t_ns, recv_ns)
        self.n_cand = 0


def _time_ok(
    prev_t: int | None, prev_recv: int, prev_seq: int, seq: int, t: int | None, recv: int, dur: int
) -> bool:
    """Whether time ``t`` [ns] at ``seq`` follows ``prev_t`` at ``prev_seq``: ahead by at most
    the seq advance times the frame duration ``dur`` [ns], MAX_SPEEDUP times the receiver's
    clock between them and TIME_SLACK_S."""
    if t is None or prev_t is None:
        return True
    allowed = (
        max(seq - prev_seq, 0) * dur + MAX_SPEEDUP * max(recv - prev_recv, 0) + TIME_SLACK_S * 1e9
    )
    return t - prev_t <= allowed


class SeqTracker:
    """Per-stream sequence and time checking: ``check(key, seq, t_ns, recv_ns, dur_ns)``
    returns a :class:`SeqVerdict` and remembers the frame as the stream's last when it is
    accepted.

    Guards that recover: a frame further ahead than :data:`MAX_SEQ_JUMP` (``seq_jump``), or
    whose time ``t_ns`` runs ahead of what its seq advance (``dur_ns`` a frame), the
    receiver's clock ``recv_ns`` (at most :data:`MAX_SPEEDUP` times as fast) and
    :data:`TIME_SLACK_S` allow (``time_jump``), is rejected; so is an ``out_of_order`` one.
    Each rejected frame begins (or continues) a candidate epoch, and the
    :data:`EPOCH_FRAMES`-th consistent frame of one (consecutive seq, time within the same
    bounds) is accepted as ``epoch``: a stream whose counter or clock really jumped goes on
    after that many frames, a lone forged frame changes nothing. An accepted frame on the
    stream's own line drops the candidate. At most ``max_streams`` streams are remembered
    (the least recently seen forgotten first, :meth:`pop_oldest`).
    """

    def __init__(self, max_streams: int = MAX_STREAMS) -> None:
        self._s: collections.OrderedDict[Any, _Stream] = collections.OrderedDict()
        self.max_streams = max_streams

    def check(
        self,
        key: Any,
        seq: int,
        t_ns: int | None = None,
        recv_ns: int = 0,
        dur_ns: int = 0,
    ) -> SeqVerdict:
        st = self._s.get(key)
        if st is None:
            self._s[key] = _Stream(seq, t_ns, recv_ns)
            return SeqVerdict("first")
        self._s.move_to_end(key)
        verdict = seq_verdict(st.seq, seq)
        if verdict.accepted and verdict.kind != "restart":
            if not _time_ok(st.t_ns, st.recv_ns, st.seq, seq, t_ns, recv_ns, dur_ns):
                verdict = SeqVerdict("time_jump")
        if verdict.accepted:
            st.seq, st.t_ns, st.recv_ns = seq, t_ns, recv_ns
            st.cand, st.n_cand = None, 0
            return verdict
        if verdict.kind == "duplicate":
            return verdict
        c = st.cand
        if (
            c is not None
            and seq == c[0] + 1
            and _time_ok(c[1], c[2], c[0], seq, t_ns, recv_ns, dur_ns)
        ):
            st.n_cand += 1
        else:
            st.n_cand = 1
        st.cand = (seq, t_ns, recv_ns)
        if st.n_cand >= EPOCH_FRAMES:
            st.seq, st.t_ns, st.recv_ns = seq, t_ns, recv_ns
            st.cand, st.n_cand = None, 0
            return SeqVerdict("epoch")
        return verdict

    def last(self, key: Any) -> int | None:
        st = self._s.get(key)
        return None if st is None else st.seq

    def over(self) -> bool:
        """Whether more streams are remembered than ``max_streams``."""
        return len(self._s) > self.max_streams

    def oldest(self) -> tuple[Any, int] | None:
        """(key, receiver time [ns] of its last accepted frame) of the least recently seen
        stream, or None."""
        for key, st in self._s.items():
            return key, st.recv_ns
        return None

    def forget(self, key: Any) -> None:
        self._s.pop(key, None)

    def __len__(self) -> int:
        return len(self._s)


# --------------------------------------------------------------------------------------
# Logging
# --------------------------------------------------------------------------------------


def setup_logging(name: str, instance: str, level: str = "info") -> logging.Logger:
    """One line per event on stderr: ``<time> <name>/<instance> <LEVEL> <message>``."""
    logger = logging.getLogger(f"railgrip.service.{name}")
    logger.setLevel(level.upper())
    logger.propagate = False
    for h in list(logger.handlers):
        logger.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        logging.Formatter(
            f"%(asctime)s.%(msecs)03d {name}/{instance} %(levelname)s %(message)s",
            datefmt="%Y-%m-%dT%H:%M:%S",
        )
    )
    logger.addHandler(handler)
    return logger


class RateLimitedLog:
    """Log an event at once, then at most once per ``every_s`` [s] per reason, with the count
    of those held back in between."""

    def __init__(
        self,
        logger: logging.Logger,
        every_s: float = LOG_EVERY_S,
        clock: Callable[[], float] = time.monotonic,
    ):
        self._log, self._every, self._clock = logger, every_s, clock
        self._next: dict[str, float] = {}
        self._held: collections.Counter[str] = collections.Counter()
        self._lock = threading.Lock()

    def event(self, reason: str, text: str, *, exc_info: Any = None) -> bool:
        """Log ``text`` for ``reason`` unless one was logged less than ``every_s`` ago;
        returns whether it was logged."""
        now = self._clock()
        with self._lock:
            if now < self._next.get(reason, -float("inf")):
                self._held[reason] += 1
                return False
            self._next[reason] = now + self._every
            held = self._held.pop(reason, 0)
        more = f" ({held} more since the last report)" if held else ""
        self._log.warning("%s%s", text, more, exc_info=exc_info)
        return True


# --------------------------------------------------------------------------------------
# Engine: the loop without threads or zenoh
# --------------------------------------------------------------------------------------


def _encode(message: Any) -> bytes:
    if isinstance(message, bytes | bytearray | memoryview):
        return bytes(message)
    from railgrip.io.codec import encode

    return encode(message)


class Engine:
    """decode -> sequence check -> step -> encode -> publish, and the counters.

    Parameters
    ----------
    name, fleet, instance
        Identify the service in its stats and logs.
    step, state
        The pure step function and its initial state.
    publish
        ``publish(key, payload_bytes)``; called for each output, in order.
    decoder
        ``decoder(key, payload) -> message``, raising MessageError to reject.
    track_seq
        Check the ``seq`` attribute of each decoded message per input key.
    tick
        Optional ``tick(state, now_ns) -> (state, outputs)``.
    """

    def __init__(
        self,
        name: str,
        fleet: str,
        instance: str,
        *,
        step: Step,
        state: Any,
        publish: Callable[[str, bytes], None],
        decoder: Callable[[str, bytes], Any],
        track_seq: bool = True,
        tick: Tick | None = None,
        logger: logging.Logger | None = None,
        wall_ns: Callable[[], int] = time.time_ns,
        mono_ns: Callable[[], int] = time.monotonic_ns,
        evict: Callable[[Any, str], None] | None = None,
        max_streams: int = MAX_STREAMS,
        idle_s: float = IDLE_S,
    ):
        self.name, self.fleet, self.instance = name, fleet, instance
        self.state = state
        self._step, self._tick, self._publish, self._decoder = step, tick, publish, decoder
        self.log = logger or logging.getLogger(f"railgrip.service.{name}")
        self._events = RateLimitedLog(self.log)
        self._wall, self._mono = wall_ns, mono_ns
        self._t_start = mono_ns()
        self.seq = SeqTracker(max_streams) if track_seq else None
        self._evict_state, self.idle_s = evict, idle_s
        self._next_housekeep = 0
        self._lock = threading.Lock()
        self.received = 0
        self.published = 0
        self.gaps = 0
        self.rejected: collections.Counter[str] = collections.Counter()
        self.extra: collections.Counter[str] = collections.Counter()
        self._lag_ms: float | None = None  # running interval max, end-to-end (origin_ns)
        self._queue_ms: float | None = None  # running interval max, arrival to step done
        # (lag_ms, queue_ms, end [mono ns]) of the latest completed interval with inputs
        self._last_interval: tuple[float, float, int] | None = None
        self._stats_seq = 0
        self.queue_depth: Callable[[], int] = lambda: 0
        #: more figures of the moment for ``extra`` (the Service adds its bus's publishers)
        self.gauges: Callable[[], dict[str, float]] = dict

    # -- counters (thread-safe) --------------------------------------------------------

    def arrive(self) -> None:
        """Count one sample delivered by zenoh (called on zenoh's thread)."""
        with self._lock:
            self.received += 1

    def reject(self, reason: str, detail: str, *, exc_info: Any = None) -> None:
        with self._lock:
            self.rejected[reason] += 1
        self._events.event(reason, f"rejected ({reason}): {detail}", exc_info=exc_info)

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.extra[name] += n

    # -- processing (worker thread) ----------------------------------------------------

    def feed(self, key: str, payload: bytes) -> None:
        """In-memory convenience: count the arrival and process it now."""
        self.arrive()
        self.process(key, payload, self._mono())

    def process(self, key: str, payload: bytes, t_arrival_ns: int) -> None:
        """Decode, check, step and publish one input; whatever it raises (but an exit
        request) is counted as ``internal_error`` and the service goes on."""
        try:
            self._process(key, payload, t_arrival_ns)
        except BaseException as exc:
            if isinstance(exc, _EXIT_REQUESTS):
                raise
            self.reject("internal_error", f"{key:.200}: {type(exc).__name__}: {exc}", exc_info=True)
        self.housekeep()

    def _process(self, key: str, payload: bytes, t_arrival_ns: int) -> None:
        try:
            msg = self._decoder(key, payload)
        except MessageError as exc:
            self.reject(exc.reason, f"{key:.200}: {exc}")
            return
        seq = getattr(msg, "seq", None)
        if self.seq is not None and type(seq) is int:
            t = getattr(msg, "t0_ns", None)
            if t is None:
                t = getattr(msg, "t_ns", None)
            rate = getattr(msg, "rate_hz", None)
            dur = int(msg.n * 1e9 / rate) if type(rate) is float and rate > 0 else 0
            verdict = self.seq.check(key, seq, t if type(t) is int else None, t_arrival_ns, dur)
            if not verdict.accepted:
                last = self.seq.last(key)
                self.reject(verdict.kind, f"{key:.200}: seq {seq} after {last}")
                return
            if verdict.missing:
                with self._lock:
                    self.gaps = min(self.gaps + verdict.missing, INT_MAX)
            elif verdict.kind == "restart":
                self.count("seq_restarts")
            elif verdict.kind == "epoch":
                self.count("seq_epochs")
            while self.seq.over():
                self._evict(self.seq.oldest()[0])
        if not self._run(self._step, msg, f"{key:.200} seq {seq}"):
            return
        done = self._mono()
        origin = getattr(msg, "origin_ns", 0)
        queue_ms = (done - t_arrival_ns) / 1e6
        lag = (self._wall() - origin) / 1e6 if type(origin) is int and origin > 0 else None
        with self._lock:
            self._queue_ms = queue_ms if self._queue_ms is None else max(self._queue_ms, queue_ms)
            if lag is not None:
                self._lag_ms = lag if self._lag_ms is None else max(self._lag_ms, lag)

    def call(self, fn: Callable[[], Any]) -> None:
        """Run ``fn()`` (worker thread); what it raises (but an exit request) is counted as
        ``internal_error``."""
        try:
            fn()
        except BaseException as exc:
            if isinstance(exc, _EXIT_REQUESTS):
                raise
            name = getattr(fn, "__name__", "call")
            self.reject("internal_error", f"{name}: {type(exc).__name__}: {exc}", exc_info=True)

    def tick(self) -> None:
        """Run the tick function once (worker thread)."""
        if self._tick is not None:
            self._run(self._tick, self._wall(), "tick")

    def housekeep(self) -> None:
        """Evict the streams idle for longer than ``idle_s`` (at most once a second)."""
        if self.seq is None:
            return
        now = self._mono()
        if now < self._next_housekeep:
            return
        self._next_housekeep = now + 1_000_000_000
        limit = now - int(self.idle_s * 1e9)
        while (oldest := self.seq.oldest()) is not None and oldest[1] < limit:
            self._evict(oldest[0])

    def _evict(self, key: str) -> None:
        """Forget an idle or surplus stream, counted as ``evicted`` (:meth:`forget`)."""
        self.count("evicted")
        self.forget(key)

    def forget(self, key: str) -> None:
        """Forget a stream: its sequence history and, through ``evict``, its state (worker
        thread; a stream handed to another worker, :mod:`railgrip.services.shard`)."""
        if self.seq is not None:
            self.seq.forget(key)
        if self._evict_state is not None:
            try:
                self._evict_state(self.state, key)
            except Exception as exc:
                self._events.event("internal_error", f"evicting {key:.200}: {exc}", exc_info=True)

    def _run(self, fn: Callable[[Any, Any], Any], arg: Any, what: str) -> bool:
        """Apply ``fn(state, arg)``; commit the state and publish the outputs. False when the
        input was rejected (state unchanged)."""
        try:
            result = fn(self.state, arg)
            try:
                state, outputs = result
            except (TypeError, ValueError):
                raise TypeError(
                    f"{getattr(fn, '__name__', 'step')} must return (state, outputs), "
                    f"got {type(result).__name__}"
                ) from None
            encoded = self._encode_outputs(outputs)
        except MessageError as exc:
            self.reject(exc.reason, f"{what}: {exc}")
            return False
        except _OutputInvalid as exc:
            self.reject("output_invalid", f"{what}: {exc}", exc_info=exc.__cause__)
            return False
        except BaseException as exc:  # a bug, or a transport's panic: count, never stop
            if isinstance(exc, _EXIT_REQUESTS):
                raise
            self.reject("internal_error", f"{what}: {type(exc).__name__}: {exc}", exc_info=True)
            return False
        self.state = state
        for key, data in encoded:
            try:
                self._publish(key, data)
            except BaseException as exc:  # a closed session, a bad key, zenoh's panic
                if isinstance(exc, _EXIT_REQUESTS):
                    raise
                self.count("publish_failed")
                self._events.event("publish_failed", f"cannot publish on {key:.200}: {exc}")
            else:
                with self._lock:
                    self.published += 1
        return True

    @staticmethod
    def _encode_outputs(outputs: Iterable[Output] | None) -> list[tuple[str, bytes]]:
        if outputs is None:
            return []
        encoded = []
        for item in outputs:
            try:
                key, message = item
                if not isinstance(key, str) or not key:
                    raise TypeError(f"output key must be a non-empty str, got {key!r}")
                encoded.append((key, _encode(message)))
            except Exception as exc:
                raise _OutputInvalid(f"cannot publish output {item!r:.80}: {exc}") from exc
        return encoded

    def answer(self, handler: QueryHandler, request: Any) -> list[tuple[str, bytes]]:
        """Run a query handler on the current state; the encoded replies. Raises MessageError
        (bad request) or _OutputInvalid / any exception of the handler."""
        self.count("queries")
        return self._encode_outputs(handler(self.state, request))

    # -- stats -----------------------------------------------------------------------

    def snapshot(self, *, advance: bool = False):
        """The current ServiceStats; ``advance`` closes the running lag interval and starts a
        new one and a new seq. The latency figures are those of the running interval once
        it has processed an input, else of the latest completed interval that did."""
        from railgrip.records import ServiceStats

        depth = self.queue_depth()
        with self._lock:
            now = self._mono()
            running = None
            if self._queue_ms is not None:  # every processed input sets queue_ms
                lag = self._lag_ms if self._lag_ms is not None else self._queue_ms
                running = (lag, self._queue_ms, now)
            extra = {k: float(v) for k, v in self.extra.items()}
            extra["queue_depth"] = float(depth)
            if self.seq is not None:
                extra["streams"] = float(len(self.seq))
            extra.update(self.gauges())
            lag = None
            if running is not None:
                lag, extra["queue_ms"], extra["lag_age_s"] = running[0], running[1], 0.0
            elif self._last_interval is not None:
                lag, extra["queue_ms"], end = self._last_interval
                extra["lag_age_s"] = (now - end) / 1e9
            stats = ServiceStats(
                fleet=self.fleet,
                service=self.name,
                instance=self.instance,
                seq=self._stats_seq,
                t_ns=self._wall(),
                uptime_s=(now - self._t_start) / 1e9,
                received=min(self.received, INT_MAX),
                published=min(self.published, INT_MAX),
                rejected={k: min(v, INT_MAX) for k, v in self.rejected.items()},
                gaps=min(self.gaps, INT_MAX),
                lag_ms=lag,
                extra=extra,
            )
            if advance:
                self._stats_seq += 1
                if running is not None:
                    self._last_interval = running
                self._lag_ms = self._queue_ms = None
        return stats


class _OutputInvalid(Exception):
    """A step produced an output that cannot be encoded (a bug in the step)."""


# --------------------------------------------------------------------------------------
# Service: the Engine on a bus, with threads, stats, liveliness and signals
# --------------------------------------------------------------------------------------


@dataclass
class ServiceContext:
    """Handed to ``on_start`` / ``on_stop``: who we are, and the bus (None in memory)."""

    name: str
    fleet: str
    instance: str
    bus: Any
    log: logging.Logger

    def query(self, selector: str, timeout_s: float = 2.0, expect: Any = None) -> list:
        """``(key, message)`` replies to a zenoh get; replies that fail to decode are logged
        and skipped."""
        from railgrip.io.codec import decode

        if self.bus is None:
            raise ConfigError(f"{self.name}: no bus to query {selector!r} (running in memory)")
        out = []
        for key, payload in self.bus.get(selector, timeout_s):
            try:
                out.append((key, decode(payload, expect)))
            except MessageError as exc:
                self.log.warning("query %s: reply on %s rejected: %s", selector, key, exc)
        return out


class Service:
    """Run a step function as a railgrip service (see the module docstring).

    Parameters
    ----------
    name
        Service name: the ``<name>`` of its liveliness and stats keys.
    options
        Bus options (fleet, instance, endpoints, stats interval): ``BusOptions.from_args``.
    inputs
        Key expressions to subscribe to (may be empty for a source driven by ``tick``).
    step, state
        ``step(state, message) -> (state, outputs)`` and the initial state.
    expect
        Message class (or tuple) the default decoder accepts; others are ``wrong_type``.
    decoder
        ``decoder(key, payload) -> message`` replacing ``codec.decode`` (e.g. a recorder
        keeping raw bytes). Raise MessageError to reject.
    queryables
        ``{key_expr: handler}``, ``handler(state, request) -> [(key, message), ...]`` with
        ``request`` a :class:`railgrip.io.bus.Request` (key_expr, parameters, payload).
    tick, tick_interval_s
        ``tick(state, now_ns) -> (state, outputs)`` every ``tick_interval_s`` [s].
    on_start, on_stop
        ``on_start(state, ctx) -> state`` before intake starts (load a snapshot, query a
        store); ``on_stop(state, ctx)`` after the queue is drained.
    track_seq
        Reject ``duplicate`` / ``out_of_order`` / ``seq_jump`` / ``time_jump`` and count gaps
        per input key (:class:`SeqTracker`).
    evict, max_streams, idle_s
        ``evict(state, key)`` forgets what the state holds for the stream of input ``key``:
        called (and counted as ``evicted``) when the stream has had no accepted input for
        ``idle_s`` [s] (default :data:`IDLE_S`), or when more than ``max_streams`` are held
        (the least recently seen goes first). ``extra["streams"]`` is how many are held.
    queue_size, queue_bytes
        Bounds of the input queue between zenoh's callback and the worker [messages] and
        [bytes of keys and payloads] (default :data:`QUEUE_BYTES`).
    admit
        ``admit(key) -> None | str``, called on zenoh's thread for every sample before it is
        queued (keep it to a dictionary look-up): None takes the sample, a string leaves it,
        counted in ``extra`` under that name and not as ``received``
        (:mod:`railgrip.services.shard`'s ``not_mine``).
    gather_s
        [s], 0 to :data:`MAX_GATHER_S`: how long a sample that wakes the idle worker waits
        for the samples behind it (module docstring, step 3); 0 takes each at once.
    """

    def __init__(
        self,
        name: str,
        options: Any,
        *,
        inputs: Sequence[str] = (),
        step: Step | None = None,
        state: Any = None,
        expect: Any = None,
        decoder: Callable[[str, bytes], Any] | None = None,
        queryables: Mapping[str, QueryHandler] | None = None,
        tick: Tick | None = None,
        tick_interval_s: float = 1.0,
        on_start: Callable[[Any, ServiceContext], Any] | None = None,
        on_stop: Callable[[Any, ServiceContext], Any] | None = None,
        track_seq: bool = True,
        queue_size: int = 100_000,
        queue_bytes: int = QUEUE_BYTES,
        evict: Callable[[Any, str], None] | None = None,
        max_streams: int = MAX_STREAMS,
        idle_s: float = IDLE_S,
        admit: Callable[[str], str | None] | None = None,
        gather_s: float = 0.0,
    ):
        if not isinstance(name, str) or _NAME_RE.fullmatch(name) is None:
            raise ConfigError(
                f"service name {name!r} must be non-empty and use only letters, digits, "
                "'_', '.', '-'"
            )
        if isinstance(inputs, str):
            inputs = [inputs]
        inputs = tuple(inputs)
        for k in inputs:
            if not isinstance(k, str) or not k:
                raise ConfigError(f"{name}: input key expressions must be non-empty strings")
        if inputs and step is None:
            raise ConfigError(f"{name}: inputs given but no step function")
        if not inputs and tick is None:
            raise ConfigError(f"{name}: a service needs inputs (with a step) or a tick")
        if not tick_interval_s > 0:
            raise ConfigError(f"{name}: tick_interval_s must be > 0, got {tick_interval_s!r}")
        if queue_size < 1:
            raise ConfigError(f"{name}: queue_size must be >= 1, got {queue_size!r}")
        if not 0.0 <= gather_s <= MAX_GATHER_S:
            raise ConfigError(f"{name}: gather_s must be in 0..{MAX_GATHER_S}, got {gather_s!r}")
        self.gather_s = gather_s
        self.name, self.options = name, options
        self.inputs = inputs
        self.queryables = dict(queryables or {})
        self.tick_interval_s = tick_interval_s
        self.on_start, self.on_stop = on_start, on_stop
        self.queue_size, self.queue_bytes = queue_size, queue_bytes
        if decoder is None:
            from railgrip.io.codec import decode

            def decoder(_key: str, payload: bytes) -> Any:
                return decode(payload, expect)

        self._decoder = decoder
        self._step = step or (lambda s, _m: (s, None))
        self._tick, self._track_seq, self._state0 = tick, track_seq, state
        self._evict, self._max_streams, self._idle_s = evict, max_streams, idle_s
        self._admit = admit
        self.log = logging.getLogger(f"railgrip.service.{name}")
        self.engine: Engine | None = None
        self._bus: Any = None
        self._started = False

    # -- keys --------------------------------------------------------------------------

    @property
    def stats_key(self) -> str:
        from railgrip.io.keys import stats_key

        return stats_key(self.options.fleet, self.name, self.options.instance)

    @property
    def token_key(self) -> str:
        from railgrip.io.keys import liveliness_key

        return liveliness_key(self.options.fleet, self.name, self.options.instance)

    # -- lifecycle -----------------------------------------------------------------------

    def start(self, bus: Any) -> Service:
        """Declare everything on ``bus`` and start the worker and stats threads."""
        if self._started:
            raise ConfigError(f"{self.name}: a Service runs once; make a new one")
        self._started = True
        self._bus = bus
        opts = self.options
        self.ctx = ServiceContext(self.name, opts.fleet, opts.instance, bus, self.log)
        self.engine = Engine(
            self.name,
            opts.fleet,
            opts.instance,
            step=self._step,
            state=self._state0,
            publish=lambda key, data: bus.put(key, data, block=True),
            decoder=self._decoder,
            track_seq=self._track_seq,
            tick=self._tick,
            logger=self.log,
            evict=self._evict,
            max_streams=self._max_streams,
            idle_s=self._idle_s,
        )
        self._q = _Intake(self.queue_size)
        self._queued_bytes, self._bytes_lock = 0, threading.Lock()
        self.engine.queue_depth = self._q.qsize
        if hasattr(bus, "_publishers"):  # a railgrip Bus: its declared publishers
            self.engine.gauges = lambda: {"publishers": float(len(bus._publishers))}
        self._queries: collections.deque = collections.deque()
        self._intake = True
        self._abort = False
        if self.on_start is not None:
            self.engine.state = self.on_start(self.engine.state, self.ctx)
        # Everything allocated so far (modules, numba and scipy internals, the loaded state:
        # ~150 000 objects with the lsq chain loaded) lives as long as the process: frozen,
        # out of the cyclic collector's sight, so that a full collection does not walk it
        # (one took 49-53 ms in a process holding the lsq chain, measured, and would stall
        # every frame queued behind it; in steady running they are rare, measured 0 in
        # 10 000 frames).
        gc.collect()
        gc.freeze()
        self._worker = threading.Thread(target=self._work, name=f"{self.name}-worker", daemon=True)
        self._worker.start()
        self._subs = [bus.subscribe(k, self._on_sample) for k in self.inputs]
        self._qables = [
            bus.queryable(k, lambda req, resp, h=h: self._on_query(h, req, resp))
            for k, h in self.queryables.items()
        ]
        self._stats_qable = bus.queryable(self.stats_key, self._on_stats_query)
        self._stats_stop = threading.Event()
        self._stats_thread = threading.Thread(
            target=self._stats_loop, name=f"{self.name}-stats", daemon=True
        )
        self._stats_thread.start()
        self._publish_stats()
        self._token = bus.token(self.token_key)
        self.log.info(
            "started: inputs %s, queryables %s, stats on %s",
            list(self.inputs) or "none",
            list(self.queryables) or "none",
            self.stats_key,
        )
        return self

    def stop(self, *, abort: bool = False) -> int:
        """Stop intake, drain the queue (unless ``abort``), run on_stop, undeclare; exit code."""
        self._intake = False
        for handle in self._subs + self._qables:
            handle.undeclare()
        if abort:
            self._abort = True
        while True:  # the queue may be full: the worker makes room as it drains
            try:
                self._q.put(_STOP, timeout=0.1)
                break
            except queue.Full:
                if not self._worker.is_alive():
                    break
        while self._worker.is_alive():
            self._worker.join(timeout=0.1)
        code = 0
        if self.on_stop is not None:
            try:
                self.on_stop(self.engine.state, self.ctx)
            except Exception:
                self.log.exception("on_stop failed")
                code = 1
        self._stats_stop.set()
        self._stats_thread.join()
        self._publish_stats()
        self._stats_qable.undeclare()
        self._token.undeclare()
        e = self.engine
        self.log.info(
            "stopped: received %d, published %d, rejected %s, gaps %d",
            e.received,
            e.published,
            dict(e.rejected) or "none",
            e.gaps,
        )
        return code

    def abort_drain(self) -> None:
        """Abandon the queue drain of a stop in progress (a second signal)."""
        self._abort = True

    def run(self) -> int:
        """Run until SIGINT/SIGTERM on a real zenoh session; the process exit code."""
        from railgrip.io.bus import Bus

        opts = self.options
        self.log = setup_logging(self.name, opts.instance, opts.log_level)
        stop = threading.Event()
        signals = [0]

        def on_signal(signum: int, _frame: Any) -> None:
            signals[0] += 1
            if signals[0] == 1:
                self.log.info("%s: stopping", signal.Signals(signum).name)
                stop.set()
            else:
                self.log.warning("%s again: abandoning the queue", signal.Signals(signum).name)
                self.abort_drain()

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            with Bus.open(opts) as bus:
                self.start(bus)
                while not stop.wait(0.2):
                    if not self._worker.is_alive():  # cannot happen short of a bug
                        self.log.error("worker thread died; stopping")
                        break
                code = self.stop()
                bus.close()
            return code
        finally:
            for s, h in previous.items():
                signal.signal(s, h)

    # -- threads -------------------------------------------------------------------------

    def _on_sample(self, key: str, payload: bytes) -> None:  # zenoh thread: never block
        if not self._intake:
            self.engine.count("dropped_on_stop")
            return
        if self._admit is not None:
            left = self._admit(key)
            if left is not None:
                self.engine.count(left)
                return
        self.engine.arrive()
        n = len(payload) + len(key)
        with self._bytes_lock:
            full = self._queued_bytes + n > self.queue_bytes
            if not full:
                self._queued_bytes += n
        if full:
            self.engine.reject(
                "dropped_queue_full", f"{key:.200}: input queue full ({self.queue_bytes} bytes)"
            )
            return
        try:
            self._q.put_nowait((key, payload, time.monotonic_ns()))
        except queue.Full:
            with self._bytes_lock:
                self._queued_bytes -= n
            self.engine.reject(
                "dropped_queue_full", f"{key:.200}: input queue full ({self.queue_size})"
            )

    def call_in_order(self, fn: Callable[[], Any]) -> bool:
        """Run ``fn()`` on the worker thread after the samples queued before it (blocking while
        the queue is full); False, and ``fn`` never runs, once the service is stopping. What
        it raises is counted as ``internal_error``."""
        while self._intake:
            try:
                self._q.put((_CALL, fn), timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _on_query(self, handler: QueryHandler, request: Any, responder: Any) -> None:
        if not self._intake or len(self._queries) >= _MAX_PENDING_QUERIES:
            with responder:
                responder.error(f"{self.name}/{self.options.instance} is busy or stopping")
            return
        self._queries.append((handler, request, responder))
        # a full queue means the worker is busy; it serves queries before its next sample
        with contextlib.suppress(queue.Full):
            self._q.put_nowait(_WAKE)

    def _on_stats_query(self, _request: Any, responder: Any) -> None:
        from railgrip.io.codec import encode

        with responder:
            responder.reply(self.stats_key, encode(self.engine.snapshot()))

    def _serve_queries(self) -> None:
        while self._queries:
            handler, request, responder = self._queries.popleft()
            with responder:
                try:
                    replies = self.engine.answer(handler, request)
                except MessageError as exc:
                    responder.error(str(exc))
                    continue
                except BaseException as exc:
                    if isinstance(exc, _EXIT_REQUESTS):
                        raise
                    self.log.exception("query %.200s failed", request.selector)
                    responder.error(f"{type(exc).__name__}: {exc}")
                    continue
                for key, data in replies:
                    responder.reply(key, data)

    def _work(self) -> None:
        engine, q, gather = self.engine, self._q, self.gather_s
        next_tick = time.monotonic() + self.tick_interval_s if self._tick else None
        while True:
            self._serve_queries()
            timeout = 0.5 if next_tick is None else max(0.0, next_tick - time.monotonic())
            idle = q.qsize() == 0
            try:
                item = q.get(timeout=timeout)
            except queue.Empty:
                item = None
            if gather and idle and type(item) is tuple and item[0] is not _CALL:
                # woken by a sample: let the ones arriving meanwhile queue behind it
                time.sleep(gather)
            if self._abort:
                left = q.qsize() + (item is not None and item is not _STOP and item is not _WAKE)
                engine.count("dropped_on_stop", left)
                return
            if item is _STOP:
                self._serve_queries()
                return
            if type(item) is tuple and item[0] is _CALL:
                engine.call(item[1])
            elif item is not None and item is not _WAKE:
                with self._bytes_lock:
                    self._queued_bytes -= len(item[1]) + len(item[0])
                engine.process(*item)
            else:
                engine.housekeep()
            if next_tick is not None and time.monotonic() >= next_tick:
                engine.tick()
                next_tick = max(next_tick + self.tick_interval_s, time.monotonic())

    def _stats_loop(self) -> None:
        while not self._stats_stop.wait(self.options.stats_interval_s):
            self._publish_stats()

    def _publish_stats(self) -> None:
        from railgrip.io.codec import encode

        try:
            self._bus.put(self.stats_key, encode(self.engine.snapshot(advance=True)), block=False)
        except Exception as exc:
            self.log.warning("cannot publish stats: %s", exc)


def number_arg(what: str, *, minimum: float = 0.0, inclusive: bool = False, cast=float):
    """An argparse ``type`` for a finite number (``cast`` of the text) above ``minimum``
    (or at least it, with ``inclusive``); ``what`` names it in the error, e.g. "seconds".

    >>> number_arg("seconds")("2.5")
    2.5
    """

    def parse(text: str):
        try:
            v = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        ok = math.isfinite(v) and (v >= minimum if inclusive else v > minimum)
        if not ok:
            bound = f"{'>=' if inclusive else '>'} {minimum:g}"
            raise argparse.ArgumentTypeError(f"must be a finite number {bound}, got {text!r}")
        return v

    return parse


def parse_trains(text: str) -> list[str]:
    """``--trains`` value -> train-id chunks: comma-separated ids, or ``*`` for all trains.

    >>> parse_trains("T1,T2")
    ['T1', 'T2']
    """
    chunks = [c.strip() for c in text.split(",")]
    if not text.strip() or any(not c for c in chunks):
        raise argparse.ArgumentTypeError(
            f"--trains {text!r}: expected comma-separated train ids (e.g. T1,T2) or '*'"
        )
    return chunks


def add_gather_argument(parser: argparse.ArgumentParser, default_ms: float = 0.0) -> None:
    """``--gather-ms MS``: the Service's ``gather_s`` in milliseconds (0 to
    :data:`MAX_GATHER_S`), ``default_ms`` unless given."""
    parser.add_argument(
        "--gather-ms",
        metavar="MS",
        type=number_arg("milliseconds", inclusive=True),
        default=default_ms,
        help="wait this long when a sample wakes the idle worker, so that the samples "
        f"arriving meanwhile are taken in one burst (0 to {MAX_GATHER_S * 1e3:g} ms; "
        f"default {default_ms:g})",
    )


def add_trains_argument(parser: argparse.ArgumentParser) -> None:
    """``--trains IDS``: the trains this worker serves (the launcher's shard): comma-separated
    train ids, or ``*`` (default: every train). Build the inputs with, e.g.,
    ``[sensors_key(fleet, t) for t in args.trains]``."""
    parser.add_argument(
        "--trains",
        metavar="IDS",
        type=parse_trains,
        default=["*"],
        help="comma-separated train ids this worker serves, or '*' for all",
    )
