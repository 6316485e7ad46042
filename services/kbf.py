"""``railgrip kbf``: the Kalman-Bucy creep-force filter as a service, SensorFrame -> CreepEstimate.

One process serves any number of trains: it subscribes to
``railgrip/<fleet>/train/<train>/sensors`` of its trains (``--trains T1,T2``, default every
train, or ``--key KEYEXPR`` for a key-expression shard), runs the creep stage
(:mod:`railgrip.stages.creep`: the operational Kalman-Bucy filter per train, warm starts,
restarts and rate changes) and publishes one :class:`CreepEstimate` per frame on
``railgrip/<fleet>/train/<train>/creep``: ``x`` (n, 18) the filter's estimates of the
frame's samples, the frame's header, position tags and ``origin_ns`` unchanged,
``sensor_seq`` the frame's ``seq`` and ``seq`` the creep stream's own, contiguous from 0 per
train for the life of this process.

A gap (frames missing) is counted by the framework (``gaps``); the filter continues with the
next frame. (``railgrip replay --loop`` continues ``seq`` across loops, so a loop is not a
restart.) A restarted kbf process starts fresh: every train warm-starts on its next frame
and its creep ``seq`` restarts at 0, which consumers read as a publisher restart.

Bad input (counted in ServiceStats ``rejected`` by reason, the service keeps running, the
train's state is unchanged): anything :func:`railgrip.io.codec.decode` refuses
(``malformed``, ``schema_version``, ``missing_field``, ``non_finite`` for NaN/inf samples, ...),
``wrong_type``, ``key_mismatch`` (a frame whose fleet/train is not the one of its key: a train
publishes only under its own key), and from the framework ``duplicate``, ``out_of_order``,
``seq_jump`` and ``time_jump`` (a stream that really jumped goes on after
``common.EPOCH_FRAMES`` frames). A train idle for ``common.IDLE_S``, or the least recently
seen beyond :data:`MAX_TRAINS`, is forgotten (``evicted``): its next frame warm-starts.

Batching
--------
The framework hands ``step`` one message at a time, so kbf batches adaptively: a frame
that arrives while more input is queued behind it (``waiting() > 0``, the framework's queue
depth) is held; the frame that finds the queue empty, or fills the batch (``--batch N``,
default 64), filters the whole batch with the batched kernel
(:func:`railgrip.stages.creep.filter_frames`: trains sharing a filter and a frame length in
one ``kbf_step`` over (N, n, 14)). A frame that wakes the idle worker first waits
``--gather-ms`` (default :data:`GATHER_MS`, 5 ms) for the frames arriving behind it (the
framework's ``gather_s``), so that at real time the frames of many trains are filtered in one
batch instead of one by one, for at most that much added latency; with ``--gather-ms 0`` and
the queue empty every frame is its own batch. A 10 ms tick flushes frames left pending when
the input behind them was rejected before reaching ``step``. ``--batch 1`` is frame-by-frame
stepping.
The framework's ``lag_ms`` of a held frame is taken when it joins the batch, so it
understates by at most one batch's processing time.

Batching lets a kbf that fell behind (the machine busy elsewhere) catch up in a few large
batches instead of frame by frame, and the gathering makes batches at real time too (one
worker at 100 trains: 0.75 of the CPU per train-second without it, docs/NOTES.md);
the per-frame costs and the latency over the router are measured by ``make bench``
(bench/results.json ``kbf`` and ``pipeline``; docs/NOTES.md). Scale out with several kbf
workers: ``--shard I/N`` (the trains a stable hash of their id gives worker I of N,
:mod:`railgrip.services.shard`; ``railgrip up`` ``workers = N``) or ``--trains`` lists
(``shards``).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field

from railgrip.errors import MessageError
from railgrip.io.codec import decode
from railgrip.io.keys import creep_key, parse_train_key, sensors_key
from railgrip.records import SensorFrame
from railgrip.stages.creep import CreepStage, filter_frames

NAME = "kbf"

#: default bound of a batch [frames] (``--batch``): what one flush may hold back
DEFAULT_BATCH = 64
#: seconds between two flushes of frames left pending (see "Batching")
FLUSH_S = 0.01
#: default ``--gather-ms`` [ms]: a frame that wakes the idle worker waits this long for the
#: frames behind it, which then join its batch (see "Batching")
GATHER_MS = 5.0


def _nothing_waiting() -> int:
    return 0


@dataclass
class KbfState:
    """The creep stage (per-train filters) and the frames of the batch being built.

    ``waiting()`` is how many inputs are queued behind the current one (the service sets it
    to the framework's queue depth; 0 in memory, which makes every frame its own batch);
    ``reject(reason, detail)`` counts a rejection of a frame that was held in a batch (the
    service sets it to the engine's; None raises instead); a rejected frame leaves its train
    as it was.
    """

    stage: CreepStage = field(default_factory=CreepStage)
    pending: list[SensorFrame] = field(default_factory=list)
    max_batch: int = DEFAULT_BATCH
    waiting: Callable[[], int] = _nothing_waiting
    reject: Callable[[str, str], None] | None = None

    @classmethod
    def empty(cls, max_batch: int = DEFAULT_BATCH) -> KbfState:
        return cls(max_batch=max_batch)


def flush(state: KbfState, current: SensorFrame | None = None):
    """Filter the pending frames (and ``current``) -> ``(state, outputs)``."""
    frames = state.pending + ([current] if current is not None else [])
    state.pending = []
    if not frames:
        return state, None
    errors: list[tuple[int, MessageError]] = []
    estimates = filter_frames(state.stage, frames, lambda i, exc: errors.append((i, exc)))
    outputs = [(creep_key(e.fleet, e.train), e) for e in estimates]
    for i, exc in errors:
        if state.reject is None or len(frames) == 1:
            raise exc  # the framework rejects the frame in hand with the reason
        fr = frames[i]
        state.reject(exc.reason, f"{sensors_key(fr.fleet, fr.train)} seq {fr.seq}: {exc}")
    return state, outputs


def step(state: KbfState, frame: SensorFrame):
    """One frame in -> ``(state, creep estimates)``: the frame joins the batch, which is
    filtered now unless more input is queued behind it and the batch is not full."""
    if state.waiting() > 0 and len(state.pending) + 1 < state.max_batch:
        state.pending.append(frame)
        return state, None
    return flush(state, frame)


def tick(state: KbfState, _now_ns: int):
    """Flush frames left pending (the input behind them was rejected before ``step``)."""
    return flush(state)


#: trains one kbf process keeps a filter state for (18 floats and its bookkeeping each; the
#: filters themselves are shared, one per rate); beyond, the least recently seen is dropped
#: (counted as ``evicted``, as is a train idle for ``common.IDLE_S``)
MAX_TRAINS = 10_000


def evict(state: KbfState, key: str) -> None:
    """Forget the train of sensor key ``key`` (the framework's ``evict``)."""
    tk = parse_train_key(key)
    state.stage.forget(tk.fleet, tk.train)


def decode_frame(key: str, payload: bytes) -> SensorFrame:
    """Decode a SensorFrame and check that it belongs to its key (``key_mismatch``)."""
    frame = decode(payload, SensorFrame)
    tk = parse_train_key(key)
    if (tk.fleet, tk.train) != (frame.fleet, frame.train):
        raise MessageError(
            "key_mismatch",
            f"frame of fleet {frame.fleet!r} train {frame.train!r} arrived on {key}; "
            "a train publishes only under its own key",
        )
    return frame


def inputs(fleet: str, trains: list[str], keys: list[str] | None) -> list[str]:
    """The key expressions to subscribe to: ``keys`` if given, else the trains' sensor keys."""
    if keys:
        return list(keys)
    return [sensors_key(fleet, t) for t in trains]


def configure(parser: argparse.ArgumentParser) -> None:
    from railgrip.services.common import add_gather_argument, add_trains_argument, number_arg
    from railgrip.services.shard import add_shard_argument

    from railgrip.io.bus import add_bus_arguments

    add_bus_arguments(parser)
    add_trains_argument(parser)
    add_shard_argument(parser)
    add_gather_argument(parser, GATHER_MS)
    parser.add_argument(
        "--key",
        metavar="KEYEXPR",
        action="append",
        default=None,
        help="subscribe to this sensor key expression instead of --trains (repeatable), "
        "e.g. 'railgrip/default/train/A$*/sensors' for a shard of train ids starting with A",
    )
    parser.add_argument(
        "--batch",
        type=number_arg("a number of frames", minimum=1, inclusive=True, cast=int),
        default=DEFAULT_BATCH,
        metavar="N",
        help="most frames filtered in one batch while input is queued (1: frame by frame)",
    )


def run(args: argparse.Namespace) -> int:
    from railgrip.services import shard
    from railgrip.services.common import Service

    from railgrip.io.bus import BusOptions
    from railgrip.io.codec import encode

    opts = BusOptions.from_args(args)
    svc: Service | None = None

    def on_start(state: KbfState, _ctx) -> KbfState:
        state.waiting = svc.engine.queue_depth
        state.reject = svc.engine.reject
        return state

    def on_stop(state: KbfState, ctx) -> None:
        _, outputs = flush(state)  # normally nothing is left: the drain ends with a flush
        for key, est in outputs or []:
            ctx.bus.put(key, encode(est), block=True)

    keys = args.key or shard.train_inputs(sensors_key, opts.fleet, args.trains, args.shard)
    svc = shard.service(
        args.shard,
        NAME,
        opts,
        inputs=inputs(opts.fleet, args.trains, keys),
        step=step,
        state=KbfState.empty(args.batch),
        decoder=decode_frame,
        tick=tick,
        tick_interval_s=FLUSH_S,
        evict=evict,
        max_streams=MAX_TRAINS,
        on_start=on_start,
        on_stop=on_stop,
        gather_s=args.gather_ms / 1e3,
    )
    return svc.run()
