"""The track store's query handler and reload tick, and the TrackClient (chunks, cache, errors),
in memory; the store as a threaded Service on the fake bus."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import pytest
from railgrip.services import trackstore
from railgrip.services.common import Service

from railgrip.errors import ConfigError, MessageError, TrackError
from railgrip.io.bus import BusOptions, Request
from railgrip.io.codec import decode
from railgrip.io.keys import track_key
from railgrip.io.trackclient import (
    MAX_CHUNK_M,
    Reply,
    TrackClient,
    parse_error,
    selector,
    track_client,
)
from railgrip.physics.track import Track, checksum, load, save
from railgrip.records import TrackChunk, track_checksum
from tests.conftest import wait_until

REC = Path(__file__).resolve().parents[2] / "recordings"


def long_track(route="long", n=20001, dx=0.5, x0=-100.0, seed=7) -> Track:
    rng = np.random.default_rng(seed)
    return Track(route=route, x0_m=x0, dx_m=dx, d_m=rng.normal(0, 1.5e-3, n), meta={"seed": seed})


@pytest.fixture
def store(tmp_path) -> trackstore.StoreState:
    path = tmp_path / "tracks.npz"
    save([long_track(), long_track("short", n=101, dx=0.1, x0=0.0, seed=8)], path)
    return trackstore.StoreState.load([path])


def req(route, fleet="f", **params) -> Request:
    return Request(track_key(fleet, route), {k: str(v) for k, v in params.items()})


# --------------------------------------------------------------------------------------
# answer
# --------------------------------------------------------------------------------------


def test_answer_is_the_slice_of_the_route_on_its_own_grid(store):
    ((key, chunk),) = trackstore.answer(store, req("long", from_m=1000.2, to_m=1500.0))
    assert key == "railgrip/f/track/long"
    ref = store.tracks["long"].slice(1000.2, 1500.0)
    assert isinstance(chunk, TrackChunk) and chunk.route == "long"
    assert (chunk.x0_m, chunk.dx_m) == (ref.x0_m, ref.dx_m) == (1000.0, 0.5)
    assert np.array_equal(chunk.d_m, ref.d_m) and chunk.d_m.size == 1001
    assert chunk.source.startswith("tracks.npz: ")


def test_answer_clips_to_the_data(store):
    ((_, chunk),) = trackstore.answer(store, req("long", from_m=-1000, to_m=0))
    assert chunk.x0_m == -100.0 and chunk.x0_m + (chunk.d_m.size - 1) * chunk.dx_m == 0.0
    ((_, chunk),) = trackstore.answer(store, req("short", from_m=5, to_m=4000))
    assert chunk.x0_m == pytest.approx(5.0) and chunk.d_m.size == 51  # 5.0 .. 10.0 m


@pytest.mark.parametrize(
    "request_, reason, text",
    [
        (req("nowhere", from_m=0, to_m=10), "unknown_route", "known routes: long, short"),
        (req("short", from_m=20, to_m=30), "out_of_range", "data on 0..10 m"),
        (req("long", from_m=0, to_m=MAX_CHUNK_M + 1), "bad_range", "at most 5000 m"),
        (req("long", from_m=10, to_m=0), "bad_range", "from_m 10 > to_m 0"),
        (req("long", from_m=0), "bad_range", "to_m is missing"),
        (req("long", from_m="x", to_m=1), "bad_range", "is not a number"),
        (req("long", from_m="nan", to_m=1), "bad_range", "not a finite number"),
        (req("*", from_m=0, to_m=1), "bad_key", "not one route"),
        (Request("railgrip/f/track/a/b", {}), "bad_key", "not one route"),
    ],
)
def test_bad_queries_are_errors_with_a_reason(store, request_, reason, text):
    with pytest.raises(MessageError) as info:
        trackstore.answer(store, request_)
    assert info.value.reason == reason
    assert text in str(info.value)


def test_routes_in_several_files_must_agree(tmp_path):
    a, b, c = tmp_path / "a.npz", tmp_path / "b.npz", tmp_path / "c.npz"
    save(long_track(), a)
    save(long_track(), b)
    save(long_track(seed=9), c)
    st = trackstore.StoreState.load([a, b])
    assert st.routes == ["long"] and st.sources["long"].startswith("a.npz")
    with pytest.raises(ConfigError, match="route 'long' is in a.npz and c.npz with different"):
        trackstore.StoreState.load([a, c])
    with pytest.raises(ConfigError, match="no track files"):
        trackstore.StoreState.load([])


def test_the_reference_tracks_are_the_default_and_agree():
    files = trackstore.default_tracks()
    assert [f.name for f in files] == [
        "dry_full.track.npz",
        "step_full.track.npz",
        "vlow_full.track.npz",
    ]
    st = trackstore.StoreState.load(files)
    assert st.routes == ["ref"]
    assert np.array_equal(st.tracks["ref"].d_m, load(REC / "dry_full.track.npz")["ref"].d_m)


def test_tick_reloads_changed_files_and_keeps_the_data_when_a_file_breaks(tmp_path):
    path = tmp_path / "t.npz"
    save(long_track(), path)
    st = trackstore.StoreState.load([path])
    st, out = trackstore.tick(st, 0)
    assert out is None and st.reloads == 0  # unchanged
    save(long_track(seed=11), path)
    os.utime(path, ns=(1, 10**18))  # a different mtime, whatever the clock resolution
    st, _ = trackstore.tick(st, 0)
    assert st.reloads == 1
    assert np.array_equal(st.tracks["long"].d_m, long_track(seed=11).d_m)
    path.write_bytes(b"not a zip")
    with pytest.raises(MessageError) as info:
        trackstore.tick(st, 0)
    assert info.value.reason == "reload_failed" and "previous data" in str(info.value)
    assert np.array_equal(st.tracks["long"].d_m, long_track(seed=11).d_m)
    st, _ = trackstore.tick(st, 0)  # reported once, not on every tick
    assert st.reloads == 1


# --------------------------------------------------------------------------------------
# TrackClient
# --------------------------------------------------------------------------------------


def test_lookup_equals_the_offline_track_and_fetches_aligned_chunks(store):
    client = TrackClient(trackstore.local_query(store), "f")
    track = store.tracks["long"]
    rng = np.random.default_rng(1)
    x = rng.uniform(-100.0, 9900.0, 5000)
    d = client.lookup("long", x)
    ref = track.d_at(x)
    assert d.shape == x.shape
    assert np.max(np.abs(d - ref)) <= 1e-15 * np.max(np.abs(ref))
    # chunks [-2 km, 0], [0, 2 km], ... [8 km, 10 km]: six queries, each once
    assert client.queries == 6
    assert [c[0] for c in client.cached] == ["long"] * 6
    assert client.cached[0][1:] == (-100.0, 0.0)
    client.lookup("long", x[:100])
    assert client.queries == 6  # all cached
    assert client("long", np.array([[0.25, 1999.9], [2000.0, 2000.1]])).shape == (2, 2)
    assert float(client.lookup("long", 0.25)) == pytest.approx(track.d_at(0.25), abs=0, rel=1e-15)


def test_lookup_where_there_is_no_data_raises_track_error_with_the_reason(store):
    client = TrackClient(trackstore.local_query(store), "f")
    with pytest.raises(TrackError, match="unknown_route: no track data for route 'x'"):
        client.lookup("x", np.array([1.0]))
    with pytest.raises(TrackError, match="outside the track data"):
        client.lookup("short", np.array([5.0, 11.0]))  # the route ends at 10 m
    with pytest.raises(TrackError, match="not finite"):
        client.lookup("short", np.array([np.nan]))
    assert client.lookup("short", np.array([])).shape == (0,)


def test_failed_fetches_are_remembered_for_retry_s(store):
    now = [0.0]
    calls = []

    def query(sel, t):
        calls.append(sel)
        return trackstore.local_query(store)(sel, t)

    client = TrackClient(query, "f", retry_s=5.0, clock=lambda: now[0])
    for _ in range(3):
        with pytest.raises(TrackError, match="unknown_route"):
            client.lookup("later", np.array([1.0]))
    assert len(calls) == 1  # remembered, not asked again
    store.tracks["later"] = long_track("later")
    store.sources["later"] = "added"
    now[0] = 5.1
    assert client.lookup("later", np.array([1.0])).shape == (1,)
    assert len(calls) == 2


def test_cached_lookup_reads_fetched_chunks_only(store):
    now = [0.0]
    client = TrackClient(trackstore.local_query(store), "f", chunk_m=1000.0, clock=lambda: now[0])
    x = np.array([950.0, 1000.0, 2999.5])
    with pytest.raises(TrackError, match="was not fetched"):
        client.cached_lookup("long", x)
    assert client.queries == 0  # never asks
    client.fetch("long", 900.0, 3000.0)  # chunks 0..1, 1..2, 2..3 and 3..4 km
    assert client.queries == 4 and [c[1] for c in client.cached] == [0.0, 1000.0, 2000.0, 3000.0]
    ref = store.tracks["long"].d_at(x)
    assert np.max(np.abs(client.cached_lookup("long", x) - ref)) <= 1e-15 * np.max(np.abs(ref))
    client.fetch("long", 1500.0, 2500.0)
    assert client.queries == 4  # cached already
    # a fetch that fails raises nothing; a cached lookup there raises what it failed with
    client.fetch("nowhere", 0.0, 10.0)
    with pytest.raises(TrackError, match="unknown_route"):
        client.cached_lookup("nowhere", np.array([1.0]))
    client.fetch("nowhere", 0.0, 10.0)
    assert client.queries == 5  # remembered for retry_s
    now[0] = 5.1
    client.fetch("nowhere", 0.0, 10.0)
    assert client.queries == 6


def test_cache_keeps_max_chunks_least_recently_used_first_out(store):
    client = TrackClient(trackstore.local_query(store), "f", chunk_m=1000.0, max_chunks=2)
    for x in (100.0, 1100.0, 100.0, 2100.0):
        client.lookup("long", np.array([x]))
    assert [c[1] for c in client.cached] == [0.0, 2000.0]  # 1000..2000 was dropped
    assert client.queries == 3


def test_no_store_and_bad_replies(store):
    silent = TrackClient(lambda s, t: [], "f", timeout_s=0.5)
    with pytest.raises(TrackError, match="no track store answered railgrip/f/track/r1"):
        silent.get("r1", 0, 10)
    garbage = TrackClient(lambda s, t: [("railgrip/f/track/r1", b"\x93")], "f")
    with pytest.raises(TrackError, match="bad_reply: the reply on railgrip/f/track/r1 does not"):
        garbage.get("r1", 0, 10)
    good = trackstore.local_query(store)(selector("f", "short", 0, 5), 1.0)
    wrong = TrackClient(lambda s, t: good, "f")
    with pytest.raises(TrackError, match="asked for route 'long', got 'short'"):
        wrong.get("long", 0, 5)
    # plain (key, payload) pairs are good replies
    pairs = TrackClient(lambda s, t: [(r.key, r.payload) for r in good], "f")
    assert pairs.get("short", 0, 5).x_end_m == pytest.approx(5.0)


def test_selector_and_error_parsing():
    assert selector("f", "r1", 100, 400.5) == "railgrip/f/track/r1?from_m=100.0;to_m=400.5"
    assert parse_error("unknown_route: no track") == ("unknown_route", "no track")
    assert parse_error("something odd") == ("error", "something odd")
    assert Reply("k", b"p") == ("k", b"p", None)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"chunk_m": 0}, "chunk_m"),
        ({"chunk_m": MAX_CHUNK_M + 1}, "chunk_m"),
        ({"timeout_s": 0}, "timeout_s"),
        ({"max_chunks": 0}, "max_chunks"),
        ({"retry_s": -1}, "retry_s"),
        ({"refresh_s": -1}, "refresh_s"),
    ],
)
def test_client_options_are_validated(kw, match):
    with pytest.raises(TrackError, match=match):
        TrackClient(lambda s, t: [], "f", **kw)


# --------------------------------------------------------------------------------------
# The service on the fake bus
# --------------------------------------------------------------------------------------


def test_service_answers_queries_and_counts_bad_ones(store, fake_bus):
    svc: Service | None = None

    def on_query(st, request):
        try:
            return trackstore.answer(st, request)
        except MessageError as exc:
            svc.engine.reject(exc.reason, str(exc))
            raise

    svc = Service(
        "trackstore",
        BusOptions(fleet="f", instance="t"),
        queryables={track_key("f", "*"): on_query},
        tick=trackstore.tick,
        tick_interval_s=5.0,
        state=store,
    ).start(fake_bus)
    try:
        client = track_client(fake_bus, "f")
        d = client.lookup("short", np.array([1.0, 2.0]))
        assert np.allclose(d, store.tracks["short"].d_at([1.0, 2.0]), rtol=1e-15, atol=0)
        # the fake bus drops error replies like Bus.get: the client says nobody answered
        with pytest.raises(TrackError, match="no track store answered"):
            client.lookup("nowhere", np.array([1.0]))
        (reply,) = fake_bus.get("railgrip/f/track/long?from_m=0;to_m=10")
        assert decode(reply[1], TrackChunk).x0_m == 0.0
        wait_until(lambda: svc.engine.rejected.get("unknown_route") == 1, 5, "a counted rejection")
    finally:
        assert svc.stop() == 0
    snap = svc.engine.snapshot()
    assert snap.rejected == {"unknown_route": 1}
    assert snap.extra["queries"] == 3


def test_cli_options():
    p = argparse.ArgumentParser()
    trackstore.configure(p)
    a = p.parse_args(["--tracks", "a.npz", "--tracks", "b.npz", "--fleet", "demo"])
    assert a.tracks == [Path("a.npz"), Path("b.npz")] and a.fleet == "demo"
    assert p.parse_args([]).tracks is None


# --------------------------------------------------------------------------------------
# Versions and checksums
# --------------------------------------------------------------------------------------


def test_every_chunk_carries_the_route_version_and_its_own_checksum(tmp_path, store):
    ((_, chunk),) = trackstore.answer(store, req("long", from_m=1000.0, to_m=1500.0))
    whole = store.tracks["long"]
    # the version is the checksum of the whole route, the one in the track file's index
    assert chunk.version == checksum(whole) == store.version("long")
    with np.load(tmp_path / "tracks.npz") as z:
        index = json.loads(str(z["index"][()]))
    assert [r["sha256"] for r in index["routes"]] == [checksum(whole), store.version("short")]
    # the chunk's checksum is over its own samples: recomputed from the route's grid
    ref = whole.slice(1000.0, 1500.0)
    assert chunk.checksum == track_checksum("long", ref.x0_m, ref.dx_m, ref.d_m)
    assert chunk.checksum == chunk.content_checksum() != chunk.version
    # the version check: a zero-length range answers two samples with the same version
    ((_, small),) = trackstore.answer(store, req("long", from_m=1000.0, to_m=1000.0))
    assert small.d_m.size == 2 and small.version == chunk.version


def test_a_store_restarted_with_a_changed_file_is_taken_up_at_the_next_version_check(tmp_path):
    path = tmp_path / "t.npz"
    old, new = long_track(seed=7), long_track(seed=12)
    save(old, path)
    serving = [trackstore.local_query(trackstore.StoreState.load([path]))]
    now = [0.0]
    client = TrackClient(
        lambda s, t: serving[0](s, t), "f", chunk_m=1000.0, clock=lambda: now[0], refresh_s=30.0
    )
    x = np.array([10.0, 1500.0])
    client.fetch("long", 0.0, 1600.0)
    assert np.array_equal(client.cached_lookup("long", x), old.d_at(x))
    assert client.queries == 2 and client.version("long") == checksum(old)
    # the store is killed; its file changes; a version check without an answer keeps the data
    serving[0] = lambda s, t: []
    save(new, path)
    now[0] = 31.0
    client.fetch("long", 0.0, 1600.0)
    assert np.array_equal(client.cached_lookup("long", x), old.d_at(x))
    assert client.queries == 3 and client.refreshed == 0
    # the store starts again on the changed file: up to the next check the cache serves
    serving[0] = trackstore.local_query(trackstore.StoreState.load([path]))
    now[0] = 60.0
    client.fetch("long", 0.0, 1600.0)
    assert np.array_equal(client.cached_lookup("long", x), old.d_at(x)) and client.queries == 3
    # the next check sees the new version: the route is dropped and its chunks fetched again
    now[0] = 61.5
    client.fetch("long", 0.0, 1600.0)
    assert np.array_equal(client.cached_lookup("long", x), new.d_at(x))
    assert client.refreshed == 1 and client.queries == 6 and client.version("long") == checksum(new)


def test_a_chunk_of_a_new_version_replaces_the_route_cache_at_once(tmp_path):
    path = tmp_path / "t.npz"
    save(long_track(seed=7), path)
    st = trackstore.StoreState.load([path])
    client = TrackClient(trackstore.local_query(st), "f", chunk_m=1000.0, clock=lambda: 0.0)
    client.fetch("long", 0.0, 10.0)
    save(long_track(seed=12), path)
    os.utime(path, ns=(1, 10**18))
    st, _ = trackstore.tick(st, 0)  # the store reloads its file
    client.fetch("long", 1500.0, 1600.0)  # a chunk not cached: it comes with the new version
    assert client.refreshed == 1 and [c[1] for c in client.cached] == [1000.0]
    x = np.array([10.0, 1500.0])
    client.fetch("long", 0.0, 1600.0)  # the first chunk again, of the new version
    assert np.array_equal(client.cached_lookup("long", x), long_track(seed=12).d_at(x))


def _rewrite_member(src: Path, dst: Path, name: str, value: np.ndarray) -> None:
    with np.load(src) as z:
        members = dict(z.items())
    members[name] = value
    with open(dst, "wb") as f:
        np.savez(f, **members)


def test_a_corrupt_or_truncated_track_file_stops_the_store_with_a_one_line_error(tmp_path, capsys):
    from railgrip.cli import main

    good = tmp_path / "good.npz"
    save(long_track(), good)
    data = good.read_bytes()
    truncated, flipped, edited = (tmp_path / f"{n}.npz" for n in ("cut", "flip", "edit"))
    truncated.write_bytes(data[: len(data) // 2])
    i = data.index(long_track().d_m[5000].tobytes())  # a sample of d_0, inside the zip
    flipped.write_bytes(data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1 :])
    d = long_track().d_m.copy()
    d[5000] += 1e-4  # one sample changed, the zip rewritten around it (its CRC-32 is right)
    _rewrite_member(good, edited, "d_0", d)
    for path, text in (
        (truncated, "is corrupt or not a .npz track file"),
        (flipped, "Bad CRC-32 for file 'd_0.npy'"),
        (edited, "route 'long' fails its checksum"),
    ):
        assert main(["trackstore", "--tracks", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(path) in err and text in err, err
        assert err.startswith("railgrip trackstore: error: track file ")
