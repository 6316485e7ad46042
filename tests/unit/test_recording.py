"""MCAP recordings (railgrip/io/recording.py) and `railgrip recording`."""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

from railgrip.cli import main as cli_main
from railgrip.errors import RecordingError
from railgrip.io import recording as rec
from railgrip.io.keys import sensors_key, truth_key
from railgrip.io.messages import Encoded, SensorFrame, TruthFrame, encode, to_jsonable
from railgrip.io.recording import RecordingReader, RecordingWriter
from tests.unit.golden import make_golden

GOLDEN = Path(__file__).parent / "golden"
N = 5


def frame(seq: int, train: str = "t1") -> SensorFrame:
    rng = np.random.default_rng(seq)
    return SensorFrame(
        fleet="demo",
        train=train,
        seq=seq,
        t0_ns=seq * 50_000_000,
        rate_hz=100.0,
        route="r1",
        direction=1,
        chainage_m=seq * 2.5 + 0.5 * np.arange(N),
        speed_mps=np.full(N, 50.0),
        y=rng.normal(size=(N, 14)),
        vehicle="mk3",
    )


def truth(seq: int, train: str = "t1") -> TruthFrame:
    f = frame(seq, train)
    return TruthFrame(
        fleet="demo",
        train=train,
        seq=seq,
        t0_ns=f.t0_ns,
        rate_hz=100.0,
        route="r1",
        direction=1,
        chainage_m=f.chainage_m,
        speed_mps=f.speed_mps,
        chainage_true_m=f.chainage_m + 0.1,
        force_y_N=np.ones((N, 4)),
        moment_z_Nm=np.zeros((N, 4)),
        level=np.zeros((N, 4), dtype=np.int8),
        mu=np.full((N, 4), 0.3),
        d_m=np.zeros((N, 4)),
    )


def write_sample(path: Path, n: int = 12, flush_every: int = 3, seqs=None) -> list:
    """Two trains' sensors + one truth channel; returns the (topic, t, msg) written."""
    written = []
    seqs = list(range(n)) if seqs is None else seqs
    with RecordingWriter(path, metadata={"scenario": "unit", "seed": "1"}) as w:
        for i, s in enumerate(seqs):
            t = s * 50_000_000
            for topic, msg, dt in (
                (sensors_key("demo", "t1"), frame(s, "t1"), 0),
                (sensors_key("demo", "t2"), frame(s, "t2"), 7),
                (truth_key("demo", "t1"), truth(s, "t1"), 3),
            ):
                w.write(topic, msg, t + dt)
                written.append((topic, t + dt, msg))
            if (i + 1) % flush_every == 0:
                w.flush()
    return written


# -- golden ------------------------------------------------------------------------------------


def decoded(path: Path) -> dict:
    with RecordingReader(path) as r:
        return {
            "metadata": r.metadata(),
            "topics": r.topics(),
            "messages": [
                {"topic": topic, "log_time_ns": t, "message": to_jsonable(msg)}
                for topic, t, msg in r.messages()
            ],
        }


def test_golden_recording_decodes_to_its_json():
    expected = json.loads((GOLDEN / "golden.json").read_text())
    assert len(expected["messages"]) == 6
    assert decoded(GOLDEN / "golden.mcap") == expected


def test_writer_reproduces_golden_content(tmp_path):
    path = tmp_path / "g.mcap"
    make_golden.write_mcap(path)
    assert decoded(path) == json.loads((GOLDEN / "golden.json").read_text())
    assert rec.check(path).ok


def test_golden_layout_is_as_designed():
    with open(GOLDEN / "golden.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {"railgrip.SensorFrame/1", "railgrip.TruthFrame/1"}
    assert all(s.encoding == "jsonschema" for s in schemas.values())
    assert json.loads(schemas["railgrip.TruthFrame/1"].data)["$id"] == "railgrip.TruthFrame/1"
    assert {c.message_encoding for c in summary.channels.values()} == {"msgpack"}
    assert len(summary.chunk_indexes) == 3  # one per flush


# -- writer / reader ---------------------------------------------------------------------------


def test_messages_in_log_time_order_with_filters(tmp_path):
    path = tmp_path / "r.mcap"
    written = write_sample(path)
    with RecordingReader(path) as r:
        got = list(r.messages())
        assert [(t, topic) for topic, t, _ in got] == sorted((t, tp) for tp, t, _ in written)
        by_key = {(tp, t): msg for tp, t, msg in written}
        assert all(by_key[(topic, t)] == msg for topic, t, msg in got)
        no_truth = list(r.messages(include_truth=False))
        assert len(no_truth) == 24 and all("/truth" not in tp for tp, _, _ in no_truth)
        t2 = list(r.messages(topics=[sensors_key("demo", "t2")]))
        assert [m.seq for _, _, m in t2] == list(range(12))
        pred = list(r.messages(topics=lambda k: k.endswith("/truth")))
        assert len(pred) == 12 and all(isinstance(m, TruthFrame) for _, _, m in pred)
        late = list(r.messages(start_ns=500_000_000))
        assert min(t for _, t, _ in late) == 500_000_000 and len(late) == 3 * 2
        assert r.metadata() == {"scenario": "unit", "seed": "1"}
        assert r.topics() == sorted(
            [sensors_key("demo", "t1"), sensors_key("demo", "t2"), truth_key("demo", "t1")]
        )


def test_flush_makes_a_live_file_recoverable(tmp_path):
    path = tmp_path / "live.mcap"
    w = RecordingWriter(path, metadata={"k": "v"})
    for s in range(4):
        w.write(sensors_key("demo", "t1"), frame(s), s * 50_000_000)
    w.flush()
    w.write(sensors_key("demo", "t1"), frame(4), 4 * 50_000_000)  # still in the open chunk
    # the writer is alive (as if killed now): only the flushed chunk is on disk
    with pytest.raises(RecordingError, match="railgrip recording recover"):
        RecordingReader(path)
    out = tmp_path / "fixed.mcap"
    assert rec.recover(path, out) == 4
    with RecordingReader(out) as r:
        assert [m.seq for _, _, m in r.messages()] == [0, 1, 2, 3]
        assert r.metadata() == {"k": "v"}
    w.close()
    with RecordingReader(path) as r:
        assert len(list(r.messages())) == 5


def test_one_type_per_topic(tmp_path):
    with RecordingWriter(tmp_path / "x.mcap") as w:
        w.write("railgrip/demo/train/t1/sensors", frame(0), 0)
        with pytest.raises(RecordingError, match="one message type per topic"):
            w.write("railgrip/demo/train/t1/sensors", truth(0), 1)
        with pytest.raises(RecordingError, match="nanoseconds"):
            w.write("railgrip/demo/train/t1/sensors", frame(1), 1.5)


def test_reader_errors(tmp_path):
    with pytest.raises(RecordingError, match="no such recording"):
        RecordingReader(tmp_path / "missing.mcap")
    with pytest.raises(RecordingError, match="no such recording"):
        rec.check(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, not an mcap file at all")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        RecordingReader(junk)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        rec.check(junk)
    good = tmp_path / "good.mcap"
    write_sample(good, n=3)
    exported = tmp_path / "json.mcap"
    rec.export_json(good, exported)
    with pytest.raises(RecordingError, match="not a railgrip msgpack recording"):
        RecordingReader(exported)


# -- recover -----------------------------------------------------------------------------------


def chunk_spans(path: Path) -> list[tuple[int, int]]:
    """(start, end) byte offsets of the chunks of a finished file, in file order."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return sorted(
        (ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length)
        for ci in summary.chunk_indexes
    )


def test_recover_truncated_at_many_offsets_loses_only_the_tail(tmp_path):
    full = tmp_path / "full.mcap"
    written = write_sample(full, n=12, flush_every=3)  # 4 chunks of 9 messages, in file order
    spans = chunk_spans(full)
    assert len(spans) == 4
    data = full.read_bytes()
    (s0, e0), (s1, e1), (s2, e2), (s3, e3) = spans
    cuts = [
        s0 - 3,  # inside the metadata record: nothing recoverable
        s0 + 10,  # inside the first chunk
        e0 - 1,  # last byte of the first chunk missing
        e0,  # the first chunk complete, its message index missing
        e0 + 5,  # inside the first chunk's message index
        (s1 + e1) // 2,
        s2,
        e2 + 1,
        e3 - 3,
        e3,
        len(data) - 10,  # inside the summary / footer: every chunk is complete
    ]
    for cut in cuts:
        src = tmp_path / f"cut{cut}.mcap"
        src.write_bytes(data[:cut])
        want = 9 * sum(1 for _, end in spans if end <= cut)
        out = tmp_path / f"fixed{cut}.mcap"
        if want == 0:
            assert rec.recover(src, out) == 0
            continue
        assert rec.recover(src, out) == want, cut
        with RecordingReader(out) as r:
            got = [(topic, t, msg) for topic, t, msg in r.messages()]
            assert r.metadata() == {"scenario": "unit", "seed": "1"}
        assert sorted((t, tp) for tp, t, _ in got) == sorted((t, tp) for tp, t, _ in written[:want])
        by_key = {(tp, t): msg for tp, t, msg in written}
        assert all(by_key[(tp, t)] == msg for tp, t, msg in got)
        assert rec.check(out).ok
        report = rec.check(src)
        assert not report.ok and not report.complete
        assert report.messages == want
        assert "recover" in report.problems[-1]


def test_recover_of_a_complete_file_copies_everything(tmp_path):
    full = tmp_path / "full.mcap"
    write_sample(full, n=4)
    assert rec.recover(full, tmp_path / "copy.mcap") == 12
    with pytest.raises(RecordingError, match="different output"):
        rec.recover(full, full)


def test_recover_skips_a_corrupt_chunk_and_keeps_the_rest(tmp_path):
    full = tmp_path / "full.mcap"
    write_sample(full, n=6, flush_every=3)  # 2 chunks of 9
    with open(full, "rb") as f:
        summary = make_reader(f).get_summary()
    first = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = bytearray(full.read_bytes())
    data[first.chunk_start_offset + first.chunk_length - 20] ^= 0xFF  # inside its compressed data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    report = rec.check(bad)
    assert any("corrupt" in p for p in report.problems)
    assert rec.recover(bad, tmp_path / "out.mcap") == 9


# -- check -------------------------------------------------------------------------------------


def test_check_reports_a_seq_gap(tmp_path):
    path = tmp_path / "gap.mcap"
    write_sample(path, seqs=[0, 1, 2, 5, 6])
    report = rec.check(path)
    assert not report.ok and report.complete and report.messages == 15
    gaps = [p for p in report.problems if "seq gap" in p]
    assert len(gaps) == 3  # every channel jumps 2 -> 5
    assert f"{sensors_key('demo', 't1')}: seq gap 2 -> 5 (2 missing)" in gaps


def test_check_reports_time_going_backwards_and_bad_payloads(tmp_path):
    path = tmp_path / "bad.mcap"
    topic = sensors_key("demo", "t1")
    with RecordingWriter(path) as w:
        w.write(topic, frame(0), 100)
        w.write(topic, frame(1), 50)
        bad = msgpack.unpackb(encode(frame(2)), raw=False)
        bad["direction"] = 0
        w.write_encoded(topic, SensorFrame, msgpack.packb(bad, use_bin_type=True), 200)
        w.write(topic, frame(3), 300)
    report = rec.check(path)
    assert f"{topic}: log time went backwards, 100 -> 50 ns" in report.problems
    assert any(
        "does not decode: bad_value: SensorFrame.direction is 0" in p for p in report.problems
    )
    # the undecodable message is not counted in seq: 1 -> 3 is a gap
    assert f"{topic}: seq gap 1 -> 3 (1 missing)" in report.problems
    with RecordingReader(path) as r, pytest.raises(RecordingError, match="does not decode"):
        list(r.messages())
    assert rec.recover(path, tmp_path / "out.mcap") == 3


def test_messages_with_another_decoder(tmp_path):
    """``decoder=Encoded`` yields the payloads with their header checked (replay); a record
    whose header is bad is still a RecordingError naming the file, topic and log time."""
    path = tmp_path / "enc.mcap"
    topic = sensors_key("demo", "t1")
    with RecordingWriter(path) as w:
        w.write(topic, frame(0), 100)
        w.write(truth_key("demo", "t1"), truth(0), 100)
        bad = msgpack.unpackb(encode(frame(1)), raw=False)
        del bad["vehicle"]
        w.write_encoded(topic, SensorFrame, msgpack.packb(bad, use_bin_type=True), 200)
    with RecordingReader(path) as r:
        it = r.messages(decoder=Encoded)
        got = [next(it), next(it)]
        assert {(t, m.cls) for t, _, m in got} == {
            (topic, SensorFrame),
            (truth_key("demo", "t1"), TruthFrame),
        }
        assert [m.decode() for _, _, m in got if m.cls is SensorFrame] == [frame(0)]
        with pytest.raises(RecordingError) as info:
            next(it)
    text = str(info.value)
    assert f"{path}: the message on {topic} at log time 200 ns does not decode" in text
    assert "missing_field: SensorFrame.vehicle is missing" in text


def test_check_of_a_good_file(tmp_path):
    path = tmp_path / "ok.mcap"
    write_sample(path, n=5)
    report = rec.check(path)
    assert report.ok and report.complete and report.messages == 15 and report.channels == 3
    assert str(report).endswith("complete, ok")


# -- export, info ------------------------------------------------------------------------------


def test_export_json_is_readable_by_mcap(tmp_path):
    src = tmp_path / "src.mcap"
    written = write_sample(src, n=4)
    dst = tmp_path / "json.mcap"
    assert rec.export_json(src, dst) == 12
    with open(dst, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        assert {c.topic for c in summary.channels.values()} == {tp for tp, _, _ in written}
        got = [(c.topic, m.log_time, json.loads(m.data)) for _, c, m in reader.iter_messages()]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["railgrip"] == {"scenario": "unit", "seed": "1"}
    want = sorted(((tp, t, to_jsonable(msg)) for tp, t, msg in written), key=lambda x: x[1])
    assert got == want
    y = got[0][2]["y"]
    assert len(y) == N and len(y[0]) == 14 and isinstance(y[0][0], float)
    schema = json.loads(summary.schemas[summary.channels[1].schema_id].data)
    assert schema["properties"]["y"]["type"] == "array"
    assert schema["properties"]["y"]["items"]["maxItems"] == 14


def test_info(tmp_path):
    path = tmp_path / "i.mcap"
    write_sample(path, n=10, flush_every=5)
    d = rec.info(path)
    assert d["message_count"] == 30 and d["chunk_count"] == 2
    assert d["start_ns"] == 0 and d["end_ns"] == 9 * 50_000_000 + 7
    assert d["duration_s"] == pytest.approx(0.450000007)
    assert d["trains"] == ["t1", "t2"]
    assert d["metadata"] == {"scenario": "unit", "seed": "1"}
    assert [c["topic"] for c in d["channels"]] == sorted(
        [sensors_key("demo", "t1"), sensors_key("demo", "t2"), truth_key("demo", "t1")]
    )
    assert {c["message_count"] for c in d["channels"]} == {10}
    schemas = {c["topic"]: c["schema"] for c in d["channels"]}
    assert schemas[truth_key("demo", "t1")] == "railgrip.TruthFrame/1"
    assert schemas[sensors_key("demo", "t2")] == "railgrip.SensorFrame/1"
    assert d["library"].startswith("railgrip/")
    json.dumps(d)  # JSON-ready


# -- CLI -----------------------------------------------------------------------------------------


def test_cli_exit_codes(tmp_path, capsys):
    good = tmp_path / "good.mcap"
    write_sample(good, n=3)
    gap = tmp_path / "gap.mcap"
    write_sample(gap, seqs=[0, 2])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[:-40])

    assert cli_main(["recording", "info", str(good)]) == 0
    assert "railgrip/demo/train/t2/sensors" in capsys.readouterr().out
    assert cli_main(["recording", "info", "--json", str(good)]) == 0
    assert json.loads(capsys.readouterr().out)["message_count"] == 9
    assert cli_main(["recording", "check", str(good)]) == 0
    assert cli_main(["recording", "check", str(gap)]) == 1
    assert "seq gap 0 -> 2" in capsys.readouterr().out
    assert cli_main(["recording", "check", str(cut)]) == 1
    assert cli_main(["recording", "info", str(cut)]) == 2
    assert "railgrip recording recover" in capsys.readouterr().err
    assert cli_main(["recording", "info", str(tmp_path / "nope.mcap")]) == 2
    assert cli_main(["recording", "recover", str(cut), "--out", str(tmp_path / "f.mcap")]) == 0
    assert "recovered 9 messages" in capsys.readouterr().out
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(good.read_bytes()[:60])
    assert cli_main(["recording", "recover", str(empty), "--out", str(tmp_path / "e.mcap")]) == 1
    out1, out2 = tmp_path / "j1.mcap", tmp_path / "j2.mcap"
    assert cli_main(["recording", "export", "--json", str(out1), str(good)]) == 0
    assert cli_main(["recording", "export", str(good), "--json", str(out2)]) == 0
    assert out1.read_bytes() == out2.read_bytes()
