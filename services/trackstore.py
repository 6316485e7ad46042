"""``railgrip trackstore --tracks FILE.npz``: serve track irregularity d(x) by route and chainage.

::

    railgrip trackstore --tracks out/demo/tracks.npz --fleet demo
    railgrip trackstore                  # the reference tracks, recordings/*.track.npz

A queryable on ``railgrip/<fleet>/track/*`` (one key per route). A query
``railgrip/<fleet>/track/<route>?from_m=<m>;to_m=<m>`` is answered with one
:class:`TrackChunk` on ``railgrip/<fleet>/track/<route>``: the route's samples on its own
grid covering the part of [from_m, to_m] that has data (clipped at the ends of the route;
``Track.slice``: from the last grid point <= from_m to the first >= to_m), with the route's
curvature and cant on the same grid where the track file has them (empty where the piece
is straight and level), the route's version and the chunk's checksum
(:func:`railgrip.records.track_checksum`: the version is the checksum of the whole route as
loaded, :func:`railgrip.physics.track.checksum`, so it changes exactly when the route's data
change). A query for a zero-length range (``from_m=x;to_m=x``) is answered with the grid's
two samples around x: the client's cheap version check. One query asks
for at most :data:`railgrip.io.trackclient.MAX_CHUNK_M` = 5 km (50 000 samples at 0.1 m,
400 kB); ask for longer ranges in pieces.

Anything else gets a zenoh error reply ``<reason>: <what is wrong>`` (``query.reply_err``),
counted in ServiceStats ``rejected`` under that reason and logged; the store keeps serving:
``unknown_route`` (with the known routes), ``out_of_range`` (no overlap with the data, with
the data range), ``bad_range`` (from_m / to_m missing, not finite numbers, from_m > to_m, or
longer than 5 km), ``bad_key`` (not one route, e.g. ``track/*``). The client
(:class:`railgrip.io.trackclient.TrackClient`, built on a service's bus by
:func:`railgrip.io.trackclient.track_client`) turns these into
:class:`railgrip.errors.TrackError` with the reason.

Track files (``railgrip.physics.track`` .npz, any number of routes each) are read at start
(:func:`railgrip.physics.track.load_tracks`); ``--tracks`` is repeatable, and a route found
in several files must hold the same grid and samples (the reference recordings each carry a
copy of route ``ref``) or the store refuses to start. Every 5 s (the service's tick) the
files' modification times are checked and changed files are read again; a file that no
longer reads is rejected as ``reload_failed`` and the previous data stay in service. A file
that does not read at start (missing, truncated, damaged: the zip's CRC-32 or a route's
``sha256``, :mod:`railgrip.physics.track`) stops the store with a one-line error.
"""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from railgrip.errors import ConfigError, MessageError, TrackError
from railgrip.io.keys import track_key
from railgrip.io.trackclient import MAX_CHUNK_M, Reply
from railgrip.physics.track import Track, checksum, load_tracks
from railgrip.records import TrackChunk
from railgrip.resources import default_tracks

NAME = "trackstore"
#: what ``railgrip trackstore`` serves without --tracks (the quick start's tracks)
DEFAULT_TRACKS_GLOB = "recordings/*.track.npz"
#: seconds between two checks of the track files for changes
RELOAD_S = 5.0


def _mtimes(paths: tuple[Path, ...]) -> dict[Path, int]:
    out = {}
    for p in paths:
        try:
            out[p] = os.stat(p).st_mtime_ns
        except OSError:
            out[p] = -1
    return out


@dataclass
class StoreState:
    """The routes served, and the files they came from."""

    files: tuple[Path, ...]
    tracks: dict[str, Track]
    sources: dict[str, str]
    mtimes: dict[Path, int] = field(default_factory=dict)
    reloads: int = 0
    #: route -> (the Track, its version), computed when first asked for
    _versions: dict[str, tuple[Track, str]] = field(default_factory=dict, repr=False)

    def version(self, route: str) -> str:
        """The version of ``route``'s data: :func:`railgrip.physics.track.checksum` of the
        route as loaded (KeyError for a route not served)."""
        track = self.tracks[route]
        known = self._versions.get(route)
        if known is None or known[0] is not track:
            known = self._versions[route] = (track, checksum(track))
        return known[1]

    @classmethod
    def load(cls, paths: list[Path] | tuple[Path, ...]) -> StoreState:
        paths = tuple(Path(p) for p in paths)
        if not paths:
            raise ConfigError(
                f"no track files: pass --tracks FILE.npz (none found at {DEFAULT_TRACKS_GLOB})"
            )
        tracks, sources = load_tracks(list(paths))
        return cls(paths, tracks, sources, _mtimes(paths))

    @property
    def routes(self) -> list[str]:
        return sorted(self.tracks)


def _param(request: Any, name: str) -> float:
    text = request.parameters.get(name)
    if text is None:
        raise MessageError(
            "bad_range",
            f"selector parameter {name} is missing: ask "
            f"{request.key_expr}?from_m=<m>;to_m=<m> (chainage [m])",
        )
    try:
        value = float(text)
    except ValueError:
        raise MessageError("bad_range", f"{name}={text!r} is not a number [m]") from None
    if not math.isfinite(value):
        raise MessageError("bad_range", f"{name}={text!r} is not a finite number [m]")
    return value


def answer(state: StoreState, request: Any) -> list[tuple[str, TrackChunk]]:
    """The reply to one track query, or MessageError(reason, detail) (module docstring)."""
    parts = request.key_expr.split("/")
    if len(parts) != 4 or parts[2] != "track" or any(c in parts[3] for c in "*$"):
        raise MessageError(
            "bad_key",
            f"{request.key_expr} is not one route's key railgrip/<fleet>/track/<route>",
        )
    fleet, route = parts[1], parts[3]
    from_m, to_m = _param(request, "from_m"), _param(request, "to_m")
    if from_m > to_m:
        raise MessageError("bad_range", f"from_m {from_m:g} > to_m {to_m:g}")
    if to_m - from_m > MAX_CHUNK_M:
        raise MessageError(
            "bad_range",
            f"{from_m:g}..{to_m:g} m is {to_m - from_m:g} m long; one query asks for at most "
            f"{MAX_CHUNK_M:g} m, ask in pieces",
        )
    track = state.tracks.get(route)
    if track is None:
        raise MessageError(
            "unknown_route",
            f"no track data for route {route!r}; known routes: {', '.join(state.routes) or '-'}",
        )
    lo, hi = max(from_m, track.x0_m), min(to_m, track.x_end_m)
    if lo > hi:
        raise MessageError(
            "out_of_range",
            f"route {route!r} has data on {track.x0_m:g}..{track.x_end_m:g} m, "
            f"nothing in {from_m:g}..{to_m:g} m",
        )
    piece = track.slice(lo, hi)
    geometry = {  # each only where the piece has it (a straight, level piece sends neither)
        name: v
        for name in ("curvature_per_m", "cant_m")
        if (v := getattr(piece, name)) is not None and np.any(v != 0.0)
    }
    chunk = TrackChunk.sealed(
        route=route,
        x0_m=piece.x0_m,
        dx_m=piece.dx_m,
        d_m=piece.d_m,
        source=state.sources[route],
        version=state.version(route),
        **geometry,
    )
    return [(track_key(fleet, route), chunk)]


def tick(state: StoreState, _now_ns: int):
    """Read the track files again if any changed on disk (the previous data stay on error)."""
    now = _mtimes(state.files)
    if now == state.mtimes:
        return state, None
    try:
        tracks, sources = load_tracks(list(state.files))
    except (TrackError, ConfigError) as exc:
        state.mtimes = now  # report a broken file once, not every 5 s
        raise MessageError("reload_failed", f"{exc}; still serving the previous data") from None
    state.tracks, state.sources, state.mtimes = tracks, sources, now
    state.reloads += 1
    return state, None


# --------------------------------------------------------------------------------------
# In the same process: a TrackClient query answered here
# --------------------------------------------------------------------------------------


def local_query(state: StoreState):
    """A TrackClient query function answered by :func:`answer` in this process (no bus):
    ``TrackClient(local_query(StoreState.load([path])), fleet)``."""
    from railgrip.io.bus import Request

    def query(sel: str, _timeout_s: float) -> list[Reply]:
        key_expr, _, params = sel.partition("?")
        parameters = dict(p.split("=", 1) for p in params.split(";") if "=" in p)
        try:
            replies = answer(state, Request(key_expr, parameters))
        except MessageError as exc:
            return [Reply(None, None, str(exc))]
        from railgrip.io.codec import encode

        return [Reply(k, encode(m)) for k, m in replies]

    return query


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def configure(parser: argparse.ArgumentParser) -> None:
    from railgrip.io.bus import add_bus_arguments

    parser.add_argument(
        "--tracks",
        metavar="FILE",
        type=Path,
        action="append",
        default=None,
        help=f"track file (.npz), repeatable (default: {DEFAULT_TRACKS_GLOB})",
    )
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from railgrip.services.common import Service

    from railgrip.io.bus import BusOptions

    opts = BusOptions.from_args(args)
    state = StoreState.load(args.tracks or default_tracks())
    svc: Service | None = None

    def on_query(st: StoreState, request: Any):
        try:
            return answer(st, request)
        except MessageError as exc:  # counted and logged, then the error reply
            svc.engine.reject(exc.reason, f"{request.selector}: {exc}")
            raise

    def on_start(st: StoreState, ctx: Any) -> StoreState:
        for route in st.routes:
            t = st.tracks[route]
            ctx.log.info(
                "route %s: %g..%g m every %g m (%s), version %s",
                route,
                t.x0_m,
                t.x_end_m,
                t.dx_m,
                st.sources[route],
                st.version(route)[:12],
            )
        return st

    svc = Service(
        NAME,
        opts,
        queryables={track_key(opts.fleet, "*"): on_query},
        tick=tick,
        tick_interval_s=RELOAD_S,
        state=state,
        on_start=on_start,
    )
    return svc.run()
