"""``railgrip lsq``: per-train post-processing as a service, CreepEstimate -> AdhesionEstimate.

::

    railgrip lsq                                   # every train; d(x) from the track store
    railgrip lsq --trains T1,T2 --state lsq.json   # a shard, keeping its sync across restarts
    railgrip lsq --shard 0/2                       # worker 0 of 2: the trains a hash gives it
    railgrip lsq --shard 0/2 --state-dir sync/     # ... taking over a dead worker's trains
    railgrip lsq --tracks out/demo/tracks.npz      # d(x) from a track file, no store needed
    railgrip lsq --no-track                        # AR(2) features only (no d(x) at all)

It subscribes to ``railgrip/<fleet>/train/<train>/creep`` of its trains (``--trains``,
default every train) and runs the adhesion stage (:mod:`railgrip.stages.adhesion`: one
:func:`railgrip.estimation.chain.make_estimator` per train with the shipped classifier,
:func:`chain.load_classifier` ``"with_track"``, or ``"without_track"`` with ``--no-track``;
gaps marked, track failures counted), exactly the offline library: the same creep estimates
give the same results (``tests/services/test_lsq.py``). An answer comes every
``chain.REPORT_EVERY_S`` (0.5 s: one adhesion estimate per five 10-sample creep estimates at
100 Hz), published as an :class:`AdhesionEstimate` on
``railgrip/<fleet>/train/<train>/adhesion``: ``seq`` contiguous from 0 per train for the life
of this process (a restarted lsq starts again at 0, which consumers read as a publisher
restart), ``t_ns`` the time of the window's newest sample, ``from_m``/``to_m`` the chainage
span of the front wheelset over the window (synchronised when locked), and ``origin_ns`` of
the creep estimate it came from (the sensor frame's first publication: the end-to-end
latency).

Track data
----------
By default d(x), with the route's curvature and cant (known inputs: the curve's steady forces
are not read as adhesion, :class:`railgrip.estimation.adhesion.CurvingBias`), comes from the
track store (:func:`railgrip.io.trackclient.track_client`:
queries ``railgrip/<fleet>/track/<route>`` by 2 km chunks, cached). Before each creep
estimate the service fetches the chunks of the range the estimator may read
(:meth:`railgrip.stages.adhesion.AdhesionStage.track_span`), then steps the stage with a
lookup on the fetched chunks only, so the step never waits on the bus. ``--tracks FILE.npz``
(repeatable) reads d(x) from track files instead. A lookup without data (unknown route,
chainage outside the data, no store answering) is counted in ServiceStats
``extra["track_unavailable"]`` (one per failed lookup) and the estimator carries on: without
d(x) it publishes AR(2)-only results (``class`` "unknown" from the with-track classifier
until d(x) is back). The track client's counters are in ``extra`` too
(:meth:`railgrip.io.trackclient.TrackClient.counts`: ``track_queries``, ``track_invalid``
for refused replies, ``track_conflicts``, ``track_refreshed`` for routes dropped on a new
version).

Synchronisation across restarts (``--state FILE``)
--------------------------------------------------
Each train's synchronisation (:meth:`AdhesionEstimator.sync_state`: the odometry offset
model) is written to FILE as JSON, atomically (temporary file, fsync, rename), every
``--state-interval`` seconds (default 2) and on stop, and read back on start: a train seen
again continues locked, so after a kill and restart its first result (once the 5 s window
has filled again) already has the track features. Without it the coarse acquisition needs
another ``sync_window_m`` (150 m) of running first. A state file that does not read is
logged and ignored (synchronisation is re-acquired).

Workers of a sharded lsq (``--shard I/N --state-dir DIR``) share one folder: worker ``I``
writes its trains' synchronisation to ``DIR/<I>.json`` the same way (each entry stamped with
the time it was taken from a live estimator), and writes it at once when it releases trains
to a worker that joined. When trains move to a worker (their owner died or released them,
:mod:`railgrip.services.shard`), it reads every file of the folder and restores each of its
trains from the freshest entry, so the trains of a worker killed mid-run continue
synchronised on the survivor (at most ``--state-interval`` old), and those of a worker that
comes back return to it with what the survivor learnt meanwhile. Files on a shared folder
suit workers on one machine (or a shared mount); the file outlives a killed process, which
a query to it would not. What a train's windows held is not carried: the new owner's first
answer comes once its 5 s window has filled.

Below the minimum speed (``EstimatorConfig.min_speed_mps``, 5 m/s: a train standing at a
station, starting or stopping) a train's answers say "not estimating"
(``AdhesionEstimate.estimating`` False, class "unknown"), and its windows fill afresh once it
runs faster again.

Bad input (counted in ServiceStats ``rejected`` by reason; the service keeps running and the
train's state is unchanged): anything :func:`railgrip.io.codec.decode` refuses
(``malformed``, ``schema_version``, ``missing_field``, ``non_finite``, ``bad_value``, ...),
``wrong_type``, ``key_mismatch`` (a creep estimate whose fleet/train is not its key's), and
from the framework ``duplicate``, ``out_of_order``, ``seq_jump`` and ``time_jump``; gaps are
counted in ``gaps`` (and the ones the estimator saw in ``extra["gaps_marked"]``). A train idle
for ``common.IDLE_S``, or the least recently seen beyond :data:`MAX_TRAINS`, is forgotten
(``evicted``): its next estimate starts a fresh estimator.

Cost: the estimator's per-frame CPU time is dominated by the fine registration and the
friction fit, once a second per train; decode and encode come on top. ``make bench``
measures both in memory and over the bus (bench/results.json ``lsq`` and ``pipeline``;
docs/NOTES.md).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from railgrip.services.common import IDLE_S
from railgrip.services.statefile import write_json_atomic

from railgrip.errors import ConfigError, MessageError, ParameterError
from railgrip.estimation import chain
from railgrip.estimation.adhesion import AdhesionEstimator
from railgrip.estimation.classify import AdhesionClassifier
from railgrip.io.codec import decode
from railgrip.io.keys import adhesion_key, creep_key, parse_train_key
from railgrip.physics.track import TrackLookup
from railgrip.records import CreepEstimate
from railgrip.stages import adhesion

NAME = "lsq"
#: format tag of the --state file
STATE_FORMAT = "railgrip.LsqSync/1"


@dataclass
class LsqState:
    """The adhesion stage, and how to fetch the track data a step may read.

    ``fetch(route, from_m, to_m)``, when set, is called with the creep estimate's
    :meth:`~railgrip.stages.adhesion.AdhesionStage.track_span` before each step (the track
    store's chunks; None when the lookup needs no fetching).
    """

    stage: adhesion.AdhesionStage
    fetch: Callable[[str, float, float], None] | None = None


def new_state(
    classifier: AdhesionClassifier | None = None, lookup: TrackLookup | None = None
) -> LsqState:
    """An empty state whose estimators use ``classifier`` and ``lookup`` (None: AR(2) only)."""
    return LsqState(adhesion.AdhesionStage.of(classifier, lookup))


def step(state: LsqState, est: CreepEstimate):
    """Post-process one creep estimate -> ``(state, [(adhesion key, AdhesionEstimate)])``
    (no output until the train's window has filled)."""
    if state.fetch is not None:
        span = state.stage.track_span(est)
        if span is not None:
            state.fetch(est.route, *span)
    _, answer = adhesion.step(state.stage, est)
    if answer is None:
        return state, None
    return state, [(adhesion_key(answer.fleet, answer.train), answer)]


#: trains one lsq process keeps an estimator for; beyond, the least recently seen is dropped
#: (counted as ``evicted``, as is a train idle for ``common.IDLE_S``). One train's estimator
#: holds its windows and fits: docs/NOTES.md has its measured size
MAX_TRAINS = 1000


def evict(state: LsqState, key: str) -> None:
    """Forget the train of creep key ``key`` (the framework's ``evict``)."""
    tk = parse_train_key(key)
    state.stage.forget(tk.fleet, tk.train)


def decode_estimate(key: str, payload: bytes) -> CreepEstimate:
    """Decode a CreepEstimate and check that it belongs to its key (``key_mismatch``)."""
    msg = decode(payload, CreepEstimate)
    tk = parse_train_key(key)
    if (tk.fleet, tk.train) != (msg.fleet, msg.train):
        raise MessageError(
            "key_mismatch",
            f"creep estimate of fleet {msg.fleet!r} train {msg.train!r} arrived on {key}; "
            "a train's estimates travel only under its own key",
        )
    return msg


# --------------------------------------------------------------------------------------
# The state file
# --------------------------------------------------------------------------------------


def save_sync(state: LsqState, path: Path) -> int:
    """Write every train's synchronisation to ``path``; the number of trains written."""
    states = state.stage.sync_states()
    doc = {
        "format": STATE_FORMAT,
        "trains": [{"fleet": f, "train": t, "sync": s} for (f, t), s in sorted(states.items())],
    }
    write_json_atomic(path, doc)
    return len(states)


def load_sync(path: Path) -> dict[tuple[str, str], dict]:
    """Read a state file -> ``{(fleet, train): sync state}``; ConfigError if it is not one."""
    return {k: sync for k, (_, sync) in load_sync_stamped(path).items()}


def load_sync_stamped(path: Path) -> dict[tuple[str, str], tuple[int, dict]]:
    """Read a state file -> ``{(fleet, train): (t_ns, sync state)}`` (``t_ns`` 0 for an entry
    without a stamp); ConfigError if it is not one."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"lsq state file {path} does not read: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != STATE_FORMAT:
        raise ConfigError(f"{path} is not an lsq state file (format {STATE_FORMAT!r})")
    out = {}
    probe = AdhesionEstimator()  # validates each entry
    try:
        for row in doc["trains"]:
            probe.restore_sync(row["sync"])
            t_ns = row.get("t_ns", 0)
            if type(t_ns) is not int:
                raise TypeError(f"t_ns {t_ns!r} is not an integer")
            out[(str(row["fleet"]), str(row["train"]))] = (t_ns, row["sync"])
    except (KeyError, TypeError, AttributeError, ParameterError) as exc:
        raise ConfigError(f"lsq state file {path} is damaged: {exc}") from None
    return out


class SyncDir:
    """The synchronisation files of a sharded lsq's workers, ``<folder>/<index>.json`` (module
    docstring): this worker's writes, and the hand-over when its trains change."""

    def __init__(self, folder: Path, index: int, fleet: str):
        self.folder, self.index, self.fleet = Path(folder), index, fleet
        self.path = self.folder / f"{index}.json"
        #: released trains: (stamp [ns], sync) kept in the file for whoever takes them, for
        #: IDLE_S after their release (``_released_at``, wall clock [ns])
        self.released: dict[tuple[str, str], tuple[int, dict]] = {}
        self._released_at: dict[tuple[str, str], int] = {}
        #: stamps of restored entries whose train has not come yet
        self.stamps: dict[tuple[str, str], int] = {}

    def save(self, state: LsqState, now_ns: int | None = None) -> int:
        """Write this worker's file; the number of trains written."""
        now = time.time_ns() if now_ns is None else now_ns
        stage = state.stage
        rows = {}
        for key, sync in stage.sync_states().items():
            waiting = key in stage.restore and key not in stage.trains
            rows[key] = (self.stamps.get(key, now) if waiting else now, sync)
        limit = now - int(IDLE_S * 1e9)
        for key in [k for k, at in self._released_at.items() if at < limit]:
            self.released.pop(key, None)
            self._released_at.pop(key)
        for key, entry in self.released.items():
            rows.setdefault(key, entry)
        doc = {
            "format": STATE_FORMAT,
            "trains": [
                {"fleet": f, "train": t, "t_ns": ts, "sync": s}
                for (f, t), (ts, s) in sorted(rows.items())
            ],
        }
        write_json_atomic(self.path, doc)
        return len(rows)

    def freshest(self, log=None) -> dict[tuple[str, str], tuple[int, dict]]:
        """The newest entry of each train over every file of the folder (a file that does not
        read is logged and skipped)."""
        best: dict[tuple[str, str], tuple[int, dict]] = dict(self.released)
        for path in sorted(self.folder.glob("*.json")):
            try:
                entries = load_sync_stamped(path)
            except ConfigError as exc:
                if log is not None:
                    log.warning("%s; its trains re-acquire their synchronisation", exc)
                continue
            for key, entry in entries.items():
                if key not in best or entry[0] > best[key][0]:
                    best[key] = entry
        return best

    def handover(self, state: LsqState, mine: Callable[[str], bool], log=None) -> LsqState:
        """Release the trains this worker no longer owns (kept in its file, written now) and
        restore those it owns from the freshest entry of the folder."""
        stage = state.stage
        now = time.time_ns()
        states = stage.sync_states()
        gone = [k for k in {*stage.trains, *stage.restore} if not mine(k[1])]
        for key in gone:
            if key in states:
                waiting = key in stage.restore and key not in stage.trains
                self.released[key] = (self.stamps.get(key, now) if waiting else now, states[key])
                self._released_at[key] = now
            stage.forget(*key)
            self.stamps.pop(key, None)
        for key, (stamp, sync) in self.freshest(log).items():
            if key[0] != self.fleet or not mine(key[1]) or key in stage.trains:
                continue
            if key in stage.restore and self.stamps.get(key, 0) >= stamp:
                continue
            stage.restore[key] = sync
            self.stamps[key] = stamp
            self.released.pop(key, None)
            self._released_at.pop(key, None)
        if gone:
            self.save(state, now)
        return state


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def configure(parser: argparse.ArgumentParser) -> None:
    from railgrip.services.common import add_gather_argument, add_trains_argument, number_arg
    from railgrip.services.shard import add_shard_argument

    from railgrip.io.bus import add_bus_arguments

    add_trains_argument(parser)
    add_shard_argument(parser)
    add_gather_argument(parser)
    g = parser.add_mutually_exclusive_group()
    g.add_argument(
        "--tracks",
        metavar="FILE",
        type=Path,
        action="append",
        default=None,
        help="read d(x) from this track file (.npz) instead of asking the track store "
        "(repeatable: one file per set of routes)",
    )
    g.add_argument(
        "--no-track",
        action="store_true",
        help="no track data: AR(2) features and the without-track classifier only",
    )
    parser.add_argument(
        "--calibration",
        metavar="FILE",
        type=Path,
        default=None,
        help="classifier calibration from `railgrip calibrate` (default: the shipped one)",
    )
    sg = parser.add_mutually_exclusive_group()
    sg.add_argument(
        "--state",
        metavar="FILE",
        type=Path,
        default=None,
        help="keep each train's synchronisation in this JSON file across restarts",
    )
    sg.add_argument(
        "--state-dir",
        metavar="DIR",
        type=Path,
        default=None,
        help="with --shard: the folder the workers share for their trains' synchronisation "
        "(DIR/<I>.json, made if missing), read by the worker that takes a train over",
    )
    parser.add_argument(
        "--state-interval",
        metavar="S",
        type=number_arg("a number of seconds"),
        default=2.0,
        help="seconds between two writes of the --state file (or --state-dir's)",
    )
    add_bus_arguments(parser)


def preload() -> None:
    """What a standby lsq of ``railgrip up`` does before it is needed
    (:mod:`railgrip.orchestrate.supervise`): load the estimator's compiled kernels, the
    longest part of a start after the imports, which depends on no state."""
    chain.warm_up()


def run(args: argparse.Namespace) -> int:
    return build(args).run()


def build(args: argparse.Namespace):
    """The lsq Service of parsed arguments (``Service.start(bus)`` runs it on any bus)."""
    from railgrip.services import shard
    from railgrip.services.common import Service

    from railgrip.io.bus import BusOptions
    from railgrip.physics.track import TrackSet, load_tracks

    opts = BusOptions.from_args(args)
    classifier = chain.load_classifier(
        "without_track" if args.no_track else "with_track", args.calibration
    )
    lookup: TrackLookup | None = None
    if args.tracks is not None:
        lookup = TrackSet(load_tracks(args.tracks)[0])
    state = new_state(classifier, lookup)
    use_store = not args.no_track and args.tracks is None
    state_path: Path | None = args.state
    if state_path is not None and not state_path.parent.is_dir():
        raise ConfigError(f"--state {state_path}: directory {state_path.parent} does not exist")
    sync_dir: SyncDir | None = None
    if args.state_dir is not None:
        if args.shard is None:
            raise ConfigError("--state-dir is the folder the workers of --shard I/N share")
        if not args.state_dir.parent.is_dir():
            raise ConfigError(
                f"--state-dir {args.state_dir}: directory {args.state_dir.parent} does not exist"
            )
        args.state_dir.mkdir(exist_ok=True)
        sync_dir = SyncDir(args.state_dir, args.shard.index, opts.fleet)
    svc: Service

    def on_start(st: LsqState, ctx) -> LsqState:
        st.stage.count = svc.engine.count
        # load the estimator's compiled kernels now: their first calls (the friction fit's
        # ~160 ms, measured) would otherwise stall every estimate queued behind them
        chain.warm_up()
        if use_store:
            from railgrip.io.trackclient import track_client

            client = track_client(ctx.bus, ctx.fleet)
            gauges = svc.engine.gauges  # the track client's counters in the stats too
            svc.engine.gauges = lambda: {**gauges(), **client.counts()}
            st.stage.make = lambda: chain.make_estimator(
                classifier, client.cached_lookup, geometry=client.cached_geometry
            )
            st.fetch = client.fetch
        if state_path is not None and state_path.exists():
            try:
                st.stage.restore = load_sync(state_path)
            except ConfigError as exc:
                ctx.log.warning("%s; starting without it (synchronisation re-acquired)", exc)
            else:
                n = len(st.stage.restore)
                ctx.log.info("restored the synchronisation of %d train(s)", n)
        if use_store:
            where = "the track store"
        elif args.tracks:
            where = ", ".join(str(t) for t in args.tracks)
        else:
            where = "none (--no-track)"
        ctx.log.info("track data: %s", where)
        return st

    def tick(st: LsqState, _now_ns: int):
        if state_path is not None:
            save_sync(st, state_path)
        if sync_dir is not None:
            sync_dir.save(st)
        return st, None

    def on_stop(st: LsqState, ctx) -> None:
        if state_path is not None:
            n = save_sync(st, state_path)
            ctx.log.info("wrote the synchronisation of %d train(s) to %s", n, state_path)
        if sync_dir is not None:
            n = sync_dir.save(st)
            ctx.log.info("wrote the synchronisation of %d train(s) to %s", n, sync_dir.path)

    def handover(st: LsqState, mine: Callable[[str], bool]) -> LsqState:
        return sync_dir.handover(st, mine, svc.log) if sync_dir is not None else st

    svc = shard.service(
        args.shard,
        NAME,
        opts,
        inputs=shard.train_inputs(creep_key, opts.fleet, args.trains, args.shard),
        step=step,
        state=state,
        decoder=decode_estimate,
        evict=evict,
        max_streams=MAX_TRAINS,
        tick=tick if state_path is not None or sync_dir is not None else None,
        tick_interval_s=args.state_interval,
        on_start=on_start,
        on_stop=on_stop,
        gather_s=args.gather_ms / 1e3,
        **({"handover": handover} if args.shard is not None else {}),
    )
    return svc
