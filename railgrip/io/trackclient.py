"""The client side of the track store: d(x) by route and chainage, fetched in cached chunks.

The track store (``railgrip trackstore``, :mod:`railgrip.services.trackstore`) answers zenoh queries
``railgrip/<fleet>/track/<route>?from_m=<m>;to_m=<m>`` with a :class:`TrackChunk` covering
the part of [from_m, to_m] it has data for (at most :data:`MAX_CHUNK_M` per query), or with an
error reply ``<reason>: <what is wrong>``, reason one of:

==============  ===========================================================================
unknown_route   the store has no track data for the route (the text lists the known routes)
out_of_range    the range does not overlap the route's data (the text gives the data range)
bad_range       from_m / to_m missing, not numbers, not finite, from_m > to_m, or longer
                than MAX_CHUNK_M
bad_key         the query's key is not one route (e.g. a wildcard)
==============  ===========================================================================

Interface (the client is a :class:`railgrip.physics.track.TrackLookup`)::

    client = TrackClient(query, fleet="default")      # query: see below
    d = client.lookup("r1", x)                        # d(x) [m] for chainage x [m], x's shape
    d = client("r1", x)                               # the same
    track = client.get("r1", 100.0, 400.0)            # one query -> railgrip.physics.track.Track
    client.fetch("r1", 100.0, 400.0)                  # the chunks holding a range, asked now
    d = client.cached_lookup("r1", x)                 # d(x) from fetched chunks, never asks
    g = client.cached_geometry("r1", x)               # (curvature, cant) likewise, or None
    client.check_version("r1")                        # the store's version asked now
    client.counts()                                   # queries, invalid, conflicts, refreshed

The lsq service fetches, before each creep estimate, the range the estimator may read
(:meth:`railgrip.stages.adhesion.AdhesionStage.track_span`) and hands the estimator
:meth:`TrackClient.cached_lookup`, so the estimator's step never waits on the bus.

``lookup`` raises :class:`railgrip.errors.TrackError` where there is no data: unknown route,
x outside the route's data, no store answering, or a reply that does not decode; the message
carries the store's reason. On a miss it fetches the aligned chunk ``[k C, (k + 1) C]`` with
``C = chunk_m`` (default 2 km) holding x, and keeps up to ``max_chunks`` chunks (least
recently used first out). A failed fetch is remembered for ``retry_s`` (default 5 s): within
that time the same chunk fails at once instead of waiting on the bus again, after it the
store is asked again (a store started late is picked up). Interpolation is
:meth:`Track.d_at` (linear, no extrapolation) on the chunk, which is a slice of the route's
own grid, so values equal the offline lookup on the track file to rounding (~1e-16 relative).

``cached_lookup`` reads the same chunks without asking: a chunk that is not cached raises
the TrackError its last fetch failed with, or one saying it was not fetched.

Replies are checked before they are taken (:func:`implausible`): one on another key or for
another route, whose ``checksum`` is not the checksum of its samples
(:meth:`TrackChunk.content_checksum`), off the range asked for, with an irregularity beyond
:data:`MAX_IRREGULARITY_M` or flat (:data:`FLAT_STD_M`) is refused (``bad_reply``, counted
in ``invalid``, never cached), and when the good replies to one query disagree none is taken
(``track_conflict``): d(x) comes from the track store alone (with ``--secure`` the router
lets only the track store answer, :mod:`railgrip.io.secure`).

Versions. Every chunk carries its route's version in the store (the checksum of the whole
route as the store loaded it). The cached chunks of a route are all of one version: a chunk
fetched with another version replaces the route's cache. Every ``refresh_s``
(:data:`REFRESH_S`) per route, :meth:`TrackClient.fetch` asks the store for the route's
version with one query of a zero-length range (a reply of two samples) instead of fetching
its chunks again; when the version differs, or the store answers that it no longer has the
route (``unknown_route``, ``out_of_range``), the route's chunks are dropped and fetched
again as they are needed (counted in ``refreshed``, once per change). A version check that
gets no answer keeps the cache (a store restarting is not a change of data).

``query(selector, timeout_s) -> iterable of replies`` sends one zenoh get; each reply is a
:class:`Reply` (or a plain ``(key, payload)`` pair for a good reply). On a service,
:func:`track_client` builds the client on the service's bus with error replies visible
(``railgrip.io.bus.Bus.get`` drops them); :func:`railgrip.services.trackstore.local_query`
answers from track files in the same process (tests).

Not thread-safe: one client per worker thread (a service's worker is one thread).
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

import numpy as np

from railgrip.errors import MessageError, TrackError
from railgrip.io.codec import decode
from railgrip.io.keys import track_key
from railgrip.physics.track import Track
from railgrip.records import TrackChunk

__all__ = [
    "DEFAULT_CHUNK_M",
    "MAX_CHUNK_M",
    "Reply",
    "TrackClient",
    "bus_query",
    "chunk_to_track",
    "parse_error",
    "selector",
    "track_client",
]

#: the longest range one track-store query may ask for [m] (5 km at 0.1 m: 400 kB of d_m)
MAX_CHUNK_M = 5000.0
#: the client's chunk length [m]
DEFAULT_CHUNK_M = 2000.0


class Reply(NamedTuple):
    """One reply to a query: ``(key, payload, None)`` or ``(None, None, error text)``."""

    key: str | None
    payload: bytes | None
    error: str | None = None


QueryFn = Callable[[str, float], Iterable[Reply | tuple[str, bytes]]]


def selector(fleet: str, route: str, from_m: float, to_m: float) -> str:
    """``railgrip/<fleet>/track/<route>?from_m=..;to_m=..`` (floats written exactly)."""
    return f"{track_key(fleet, route)}?from_m={float(from_m)!r};to_m={float(to_m)!r}"


def parse_error(text: str) -> tuple[str, str]:
    """Split a store's error reply ``<reason>: <detail>`` -> (reason, detail)."""
    reason, sep, detail = text.partition(": ")
    if not sep or not reason.replace("_", "").isalnum():
        return "error", text
    return reason, detail


#: the largest lateral irregularity a chunk may hold [m]. ASSUMPTION: 100 mm, 3.7 times the
#: double-scale extreme of Table 3 (full scale 13.4 mm, Ward et al. 2012); track beyond it is
#: not in service
MAX_IRREGULARITY_M = 0.1
#: a chunk of at least FLAT_MIN_SAMPLES whose d(x) varies by less than this [m] is flat, not
#: measured track. ASSUMPTION: 10 um, 1/75 of the half-scale std of Table 3 (0.757 mm)
FLAT_STD_M = 1e-5
FLAT_MIN_SAMPLES = 100
#: how often the store's version of a cached route is checked [s]: a store whose data
#: changed is taken up within this (one query of two samples per route per check)
REFRESH_S = 30.0
#: failed fetches remembered (oldest forgotten first): a stream of unknown routes sizes nothing
MAX_FAILED = 1024
#: the store's error reasons that say it no longer has data where the cache has
_GONE = ("unknown_route", "out_of_range")


def implausible(
    chunk: TrackChunk, route: str, from_m: float, to_m: float, key: str | None, fleet: str
) -> str | None:
    """Why a reply to a query for [from_m, to_m] of ``route`` cannot be the track store's
    track data, or None: on another key or route, a checksum that is not its samples', off
    the range asked for, irregularity beyond MAX_IRREGULARITY_M, or flat (FLAT_STD_M)."""
    if chunk.route != route:
        return f"asked for route {route!r}, got {chunk.route!r}"
    if key is not None and key != track_key(fleet, route):
        return f"a reply for route {route!r} came on {key!r}"
    actual = chunk.content_checksum()
    if chunk.checksum != actual:
        return (
            f"checksum mismatch: the chunk says {chunk.checksum[:12]}..., its samples are "
            f"{actual[:12]}..."
        )
    n = chunk.d_m.shape[0]
    x_end = chunk.x0_m + (n - 1) * chunk.dx_m
    if x_end < from_m or chunk.x0_m > to_m:
        return f"asked for {from_m:g}..{to_m:g} m, got {chunk.x0_m:g}..{x_end:g} m"
    peak = float(np.max(np.abs(chunk.d_m)))
    if peak > MAX_IRREGULARITY_M:
        return f"irregularity of {peak:g} m, more than {MAX_IRREGULARITY_M:g} m"
    if n >= FLAT_MIN_SAMPLES and float(np.std(chunk.d_m)) < FLAT_STD_M:
        return f"flat irregularity (std {float(np.std(chunk.d_m)):.2g} m over {n} samples)"
    return None


def _same(a: TrackChunk, b: TrackChunk) -> bool:
    return (a.checksum, a.version) == (b.checksum, b.version)  # checksums verified


def chunk_to_track(chunk: TrackChunk) -> Track:
    """A TrackChunk as a :class:`Track` (TrackError if it has fewer than 2 samples); an
    empty curvature or cant is None (straight, level)."""
    return Track(
        route=chunk.route,
        x0_m=chunk.x0_m,
        dx_m=chunk.dx_m,
        d_m=chunk.d_m,
        meta={"source": chunk.source},
        curvature_per_m=chunk.curvature_per_m if chunk.curvature_per_m.size else None,
        cant_m=chunk.cant_m if chunk.cant_m.size else None,
    )


class TrackClient:
    """d(x) from the track store, fetched by aligned chunks and cached (module docstring).

    Parameters
    ----------
    query
        ``query(selector, timeout_s) -> replies``.
    fleet
        Fleet of the store's keys.
    chunk_m
        Length of a fetched chunk [m], 0 < chunk_m <= MAX_CHUNK_M.
    timeout_s
        How long one query waits for replies [s].
    max_chunks
        Chunks kept in the cache (least recently used dropped first).
    retry_s
        How long a failed fetch is remembered before the store is asked again [s].
    refresh_s
        How often :meth:`fetch` checks the store's version of a cached route [s] (a check
        without an answer keeps the cache; a changed version drops it).
    clock
        Monotonic clock [s] (for retry_s and refresh_s).
    """

    def __init__(
        self,
        query: QueryFn,
        fleet: str = "default",
        *,
        chunk_m: float = DEFAULT_CHUNK_M,
        timeout_s: float = 2.0,
        max_chunks: int = 64,
        retry_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
        refresh_s: float = REFRESH_S,
    ):
        if not callable(query):
            raise TrackError(f"TrackClient needs a query function, got {query!r}")
        if not (isinstance(chunk_m, int | float) and 0 < chunk_m <= MAX_CHUNK_M):
            raise TrackError(f"chunk_m must be in (0, {MAX_CHUNK_M:g}] m, got {chunk_m!r}")
        if not (isinstance(timeout_s, int | float) and timeout_s > 0):
            raise TrackError(f"timeout_s must be > 0 s, got {timeout_s!r}")
        if isinstance(max_chunks, bool) or not isinstance(max_chunks, int) or max_chunks < 1:
            raise TrackError(f"max_chunks must be an integer >= 1, got {max_chunks!r}")
        if not (isinstance(retry_s, int | float) and retry_s >= 0):
            raise TrackError(f"retry_s must be >= 0 s, got {retry_s!r}")
        if not (isinstance(refresh_s, int | float) and refresh_s >= 0):
            raise TrackError(f"refresh_s must be >= 0 s, got {refresh_s!r}")
        self._query, self.fleet = query, fleet
        self.chunk_m, self.timeout_s = float(chunk_m), float(timeout_s)
        self.max_chunks, self.retry_s = max_chunks, float(retry_s)
        self._clock = clock
        self._chunks: collections.OrderedDict[tuple[str, int], Track] = collections.OrderedDict()
        self._failed: dict[tuple[str, int], tuple[float, TrackError]] = {}
        #: the store's version of each cached route, and when it is checked next [clock s]
        self._versions: dict[str, str] = {}
        self._check_at: dict[str, float] = {}
        self.refresh_s = float(refresh_s)
        #: queries sent (cache misses, retries and version checks)
        self.queries = 0
        #: replies refused as implausible (a checksum mismatch among them), queries refused
        #: for disagreeing replies, routes whose cache was dropped for a change of version
        self.invalid = self.conflicts = self.refreshed = 0

    # -- one query ---------------------------------------------------------------------

    def get(self, route: str, from_m: float, to_m: float) -> Track:
        """The store's track of ``route`` covering [from_m, to_m] [m], clipped to its data.

        Raises TrackError with the store's reason, or when no store answers.
        """
        return self._get(route, from_m, to_m)[1]

    def _replies(self, sel: str, route: str, from_m: float, to_m: float):
        """The good chunks of one query and the errors of the others (refused ones counted)."""
        self.queries += 1
        errors: list[str] = []
        good: list[TrackChunk] = []
        for item in self._query(sel, self.timeout_s):
            reply = item if isinstance(item, Reply) else Reply(item[0], item[1])
            if reply.error is not None:
                errors.append(reply.error)
                continue
            try:
                chunk = decode(reply.payload, TrackChunk)
            except MessageError as exc:
                errors.append(f"bad_reply: the reply on {reply.key} does not decode ({exc})")
                continue
            problem = implausible(chunk, route, from_m, to_m, reply.key, self.fleet)
            if problem is not None:
                self.invalid += 1
                errors.append(f"bad_reply: {problem}")
                continue
            good.append(chunk)
        if len(good) > 1 and any(not _same(good[0], c) for c in good[1:]):
            self.conflicts += 1
            raise TrackError(
                f"track store: track_conflict: {len(good)} replies to {sel} disagree; "
                "none taken (with --secure only the track store may answer)"
            )
        return good[0] if good else None, errors

    def _get(self, route: str, from_m: float, to_m: float) -> tuple[TrackChunk, Track]:
        sel = selector(self.fleet, route, from_m, to_m)
        chunk, errors = self._replies(sel, route, from_m, to_m)
        if chunk is not None:
            try:
                return chunk, chunk_to_track(chunk)
            except TrackError as exc:
                errors.insert(0, f"bad_reply: {exc}")
        if errors:
            reason, detail = parse_error(errors[0])
            raise TrackError(f"track store: {reason}: {detail} (query {sel})")
        raise TrackError(
            f"no track store answered {sel} within {self.timeout_s:g} s; start "
            f"`railgrip trackstore --tracks FILE.npz --fleet {self.fleet}` serving route {route!r}"
        )

    def counts(self) -> dict[str, float]:
        """The counters as ServiceStats ``extra`` figures: ``track_queries``,
        ``track_invalid``, ``track_conflicts``, ``track_refreshed`` (the lsq service shows
        them)."""
        return {
            "track_queries": float(self.queries),
            "track_invalid": float(self.invalid),
            "track_conflicts": float(self.conflicts),
            "track_refreshed": float(self.refreshed),
        }

    # -- versions ------------------------------------------------------------------------

    def version(self, route: str) -> str | None:
        """The store's version of ``route`` that the cached chunks are of (None: none cached)."""
        return self._versions.get(route)

    def _drop_route(self, route: str) -> None:
        for key in [k for k in self._chunks if k[0] == route]:
            del self._chunks[key]
        for key in [k for k in self._failed if k[0] == route]:
            del self._failed[key]
        self._versions.pop(route, None)
        self._check_at.pop(route, None)

    def _take(self, route: str, k: int, chunk: TrackChunk, track: Track, now: float) -> None:
        """Cache a fetched chunk; one of another version than the route's cache replaces it."""
        known = self._versions.get(route)
        if known is not None and known != chunk.version:
            self._drop_route(route)
            self.refreshed += 1
        if route not in self._versions:
            self._versions[route] = chunk.version
            self._check_at[route] = now + self.refresh_s
        self._failed.pop((route, k), None)
        self._chunks[(route, k)] = track
        while len(self._chunks) > self.max_chunks:
            gone = self._chunks.popitem(last=False)[0][0]
            if not any(r == gone for r, _ in self._chunks):
                self._versions.pop(gone, None)
                self._check_at.pop(gone, None)

    def check_version(self, route: str) -> bool:
        """Ask the store for the version of ``route`` now (one query of a zero-length range
        at a cached chunk's first sample); drop the route's chunks when it differs or the
        store no longer has them (counted in ``refreshed``). True when they were dropped.
        No answer, or disagreeing answers, keep the cache."""
        known = self._versions.get(route)
        if known is None:
            return False
        self._check_at[route] = self._clock() + self.refresh_s
        x = next(t.x0_m for (r, _), t in reversed(self._chunks.items()) if r == route)
        try:
            chunk, errors = self._replies(selector(self.fleet, route, x, x), route, x, x)
        except TrackError:
            return False  # disagreeing replies (counted in conflicts)
        if chunk is not None:
            changed = chunk.version != known
        else:
            changed = any(parse_error(e)[0] in _GONE for e in errors)
        if changed:
            self._drop_route(route)
            self.refreshed += 1
        return changed

    # -- cached lookup -------------------------------------------------------------------

    def _chunk(self, route: str, k: int, ask: bool = True) -> Track:
        key = (route, k)
        track = self._chunks.get(key)
        if track is not None:
            self._chunks.move_to_end(key)
            return track
        failed = self._failed.get(key)
        now = self._clock()
        if failed is not None and (now < failed[0] or not ask):
            raise failed[1]
        if not ask:
            raise TrackError(
                f"route {route!r}: chunk {k * self.chunk_m:g}..{(k + 1) * self.chunk_m:g} m "
                "was not fetched; fetch the range before a cached lookup"
            )
        try:
            chunk, track = self._get(route, k * self.chunk_m, (k + 1) * self.chunk_m)
        except TrackError as exc:
            self._failed.pop(key, None)
            self._failed[key] = (now + self.retry_s, exc)
            while len(self._failed) > MAX_FAILED:
                del self._failed[next(iter(self._failed))]
            raise
        self._take(route, k, chunk, track, now)
        return track

    def lookup(self, route: str, x) -> np.ndarray:
        """d(x) [m] of ``route`` at chainage ``x`` [m] (any shape; an array of that shape).

        Raises TrackError where there is no data (see the module docstring).
        """
        return self._lookup(route, x, True)

    __call__ = lookup

    def cached_lookup(self, route: str, x) -> np.ndarray:
        """d(x) like :meth:`lookup`, from the cached chunks only: never asks the store.

        A chunk not cached raises the TrackError of its last failed fetch, or one saying it
        was not fetched (:meth:`fetch` it first).
        """
        return self._lookup(route, x, False)

    def cached_geometry(self, route: str, x) -> tuple[np.ndarray, np.ndarray] | None:
        """(curvature [1/m], cant [m]) of ``route`` at chainage ``x`` [m] from the cached
        chunks only (errors as :meth:`cached_lookup`), or None where every chunk read is
        straight and level: a :class:`railgrip.physics.track.GeometryLookup`."""
        xa = np.asarray(x, dtype=np.float64)
        if xa.size == 0:
            return None
        lo, hi = float(xa.min()), float(xa.max())
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise TrackError(f"route {route!r}: chainage requested is not finite: {x!r}")
        k0, k1 = math.floor(lo / self.chunk_m), math.floor(hi / self.chunk_m)
        chunks = {kk: self._chunk(route, kk, False) for kk in range(k0, k1 + 1)}
        if all(t.curvature_per_m is None and t.cant_m is None for t in chunks.values()):
            return None
        k = np.floor(xa / self.chunk_m).astype(np.int64)
        kappa, cant = np.zeros(xa.shape), np.zeros(xa.shape)
        for kk, t in chunks.items():
            sel = k == kk
            if sel.any():
                kappa[sel] = t.curvature_at(xa[sel])
                cant[sel] = t.cant_at(xa[sel])
        return kappa, cant

    def fetch(self, route: str, from_m: float, to_m: float) -> None:
        """Ask for every chunk of ``route`` overlapping [from_m, to_m] [m] that is not cached
        (a failure is remembered for ``retry_s``, as by :meth:`lookup`; nothing is raised),
        after checking the route's version when ``refresh_s`` has passed since the last check
        (:meth:`check_version`)."""
        if not (math.isfinite(from_m) and math.isfinite(to_m)) or from_m > to_m:
            return
        if self._clock() >= self._check_at.get(route, math.inf):
            self.check_version(route)
        for k in range(math.floor(from_m / self.chunk_m), math.floor(to_m / self.chunk_m) + 1):
            try:
                self._chunk(route, k)
            except TrackError:
                pass  # remembered in _failed: a cached lookup there raises it

    def _lookup(self, route: str, x, ask: bool) -> np.ndarray:
        xa = np.asarray(x, dtype=np.float64)
        if xa.size == 0:
            return np.empty(xa.shape)
        lo, hi = float(xa.min()), float(xa.max())  # NaN propagates, inf is not finite
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise TrackError(f"route {route!r}: chainage requested is not finite: {x!r}")
        k0, k1 = math.floor(lo / self.chunk_m), math.floor(hi / self.chunk_m)
        if k0 == k1:
            return np.asarray(self._chunk(route, k0, ask).d_at(xa), dtype=np.float64)
        k = np.floor(xa / self.chunk_m).astype(np.int64)
        out = np.empty(xa.shape)
        for kk in range(k0, k1 + 1):
            sel = k == kk
            if sel.any():
                out[sel] = self._chunk(route, kk, ask).d_at(xa[sel])
        return out

    def clear(self) -> None:
        """Forget every cached chunk and failure."""
        self._chunks.clear()
        self._failed.clear()
        self._versions.clear()
        self._check_at.clear()

    @property
    def cached(self) -> list[tuple[str, float, float]]:
        """``(route, from_m, to_m)`` of the cached chunks, least recently used first."""
        return [(r, t.x0_m, t.x_end_m) for (r, _), t in self._chunks.items()]


def bus_query(bus: Any) -> QueryFn:
    """A TrackClient query function on a :class:`railgrip.io.bus.Bus` or a zenoh Session,
    error replies included (``Bus.get`` keeps only the good ones). Any other object (the
    in-memory fake bus of the tests) is queried with its ``get``: good replies only.

    A Bus is told by its ``session``, a zenoh Session by its ``liveliness`` (zenoh itself is
    imported by :mod:`railgrip.io.bus` only). Every reply is kept (``EVERY_REPLY``: zenoh's
    default would keep one of two answers on one key), so that disagreeing ones are seen."""
    session = getattr(bus, "session", None)
    if session is None and callable(getattr(bus, "liveliness", None)):
        session = bus
    if session is None:
        return lambda sel, timeout_s: [Reply(k, p) for k, p in bus.get(sel, timeout_s)]

    from railgrip.io.bus import EVERY_REPLY

    def query(sel: str, timeout_s: float) -> list[Reply]:
        out = []
        for r in session.get(sel, timeout=timeout_s, consolidation=EVERY_REPLY):
            if r.ok is not None:
                out.append(Reply(str(r.ok.key_expr), r.ok.payload.to_bytes()))
            else:
                out.append(Reply(None, None, r.err.payload.to_bytes().decode("utf-8", "replace")))
        return out

    return query


def track_client(bus: Any, fleet: str, **kwargs) -> TrackClient:
    """A :class:`TrackClient` on ``bus`` (a Bus or a zenoh Session) for ``fleet`` (kwargs:
    chunk_m, timeout_s, max_chunks, retry_s); what the lsq service uses, e.g.
    ``track_client(ctx.bus, ctx.fleet)`` in ``on_start``."""
    return TrackClient(bus_query(bus), fleet, **kwargs)
