"""``railgrip import``: a logged run as CSV or Parquet into a recording (railgrip.io.importer)."""

from __future__ import annotations

import argparse
import csv
import re
import sys
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from railgrip.commands import importer as cmd
from railgrip.io.importer import (
    ImportError_,
    LoggedRun,
    export_csv,
    export_parquet,
    import_csv,
    import_log,
    read_csv,
    read_parquet,
    write_recording,
)
from railgrip.io.recording import RecordingReader
from railgrip.physics.sensors import MemsSensors, channel_truth
from railgrip.reproduce.runs import Case, run_cases
from railgrip.sensorsets import INERTIAL
from railgrip.stages import creep

IDS = {"fleet": "f", "train": "T1", "route": "r"}


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """A simulated inertial run (MEMS errors, 100 Hz) written as a recording."""
    res = run_cases([Case("full", "dry")], duration_s=3.0, rate_hz=500.0)[0].result
    y = MemsSensors().measure(channel_truth(res, INERTIAL), 100.0, np.random.default_rng(4))[0]
    x = 50.0 + 20.0 * res.t_s[::5]
    run = LoggedRun(INERTIAL, 100.0, res.t_s[::5], x, np.full(x.shape, 20.0), y)
    path = tmp_path_factory.mktemp("sim") / "sim.mcap"
    write_recording(run, path, **IDS)
    return path


def frames(path):
    with RecordingReader(path) as r:
        return [m for _, _, m in r.messages()]


def estimates(fs):
    return np.concatenate([creep.step(stage, f)[1].x for stage in [creep.CreepStage()] for f in fs])


def test_export_then_import_gives_the_same_frames_and_estimates(simulated, tmp_path):
    assert export_csv(simulated, tmp_path / "run.csv") == 300
    assert import_csv(tmp_path / "run.csv", tmp_path / "back.mcap", **IDS) == 30
    a, b = frames(simulated), frames(tmp_path / "back.mcap")
    assert a == b and b[0].sensors == "inertial" and b[0].y.shape == (10, 8)
    np.testing.assert_array_equal(estimates(a), estimates(b))


def _rewrite(src, dst, edit):
    with open(src, newline="") as fh:
        rows = list(csv.reader(fh))
    rows = edit(rows)
    with open(dst, "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return dst


def test_iso_timestamps_and_no_speed_column(simulated, tmp_path):
    src = tmp_path / "run.csv"
    export_csv(simulated, src)
    t0 = datetime(2026, 10, 21, 7, 15, tzinfo=UTC)

    def iso(rows):
        out = [["time", "chainage_m", *rows[0][3:]]]
        for r in rows[1:]:
            t = t0 + timedelta(microseconds=round(float(r[0]) * 1e6))
            out.append([t.isoformat().replace("+00:00", "Z"), r[1], *r[3:]])
        return out

    run = read_csv(_rewrite(src, tmp_path / "iso.csv", iso))
    assert run.rate_hz == 100.0 and run.start_time == "2026-10-21T07:15:00Z"
    np.testing.assert_allclose(run.speed_mps, 20.0, rtol=1e-9)  # the chainage's slope
    np.testing.assert_array_equal(run.y, read_csv(src).y)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda rows: [[c for j, c in enumerate(r) if j != 4] for r in rows],
            "missing channel 'a_yFF_R'",
        ),
        (
            lambda rows: [[rows[0][0], *rows[0][1:3], "a_yFF_L [g]", *rows[0][4:]], *rows[1:]],
            "a_yFF_L is in m/s^2, not g",
        ),
        (lambda rows: [rows[0], *rows[1:5], rows[6], rows[5], *rows[7:]], "row 6: time"),
        (lambda rows: [rows[0], *rows[1:50], *rows[53:]], "rows 49-50: a gap of 0.04 s"),
        (
            lambda rows: [rows[0], rows[1], [rows[2][0], "x", *rows[2][2:]], *rows[3:]],
            "row 2, column 'chainage_m'",
        ),
        (
            lambda rows: [[c for j, c in enumerate(r) if j != 0] for r in rows],
            "missing time column",
        ),
        (
            lambda rows: [[c for j, c in enumerate(r) if j != 1] for r in rows],
            "missing position column",
        ),
        (lambda rows: rows[:2], "1 data rows"),
    ],
    ids=["channel", "unit", "order", "gap", "value", "time", "position", "short"],
)
def test_each_malformed_input_is_refused_by_name(simulated, tmp_path, edit, message):
    src = tmp_path / "run.csv"
    export_csv(simulated, src)
    bad = _rewrite(src, tmp_path / "bad.csv", edit)
    with pytest.raises(ImportError_, match=message.replace("(", r"\(").replace("^", r"\^")):
        read_csv(bad)


def test_the_command_reports_a_refusal_on_one_line(simulated, tmp_path, capsys):
    src = tmp_path / "run.csv"
    export_csv(simulated, src)
    bad = _rewrite(src, tmp_path / "bad.csv", lambda rows: [r[:-1] for r in rows])
    args = argparse.Namespace(
        log=bad, out=tmp_path / "x.mcap", sensors="inertial", direction=1, **IDS
    )
    assert cmd.run(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing channel 'g_psiBF'" in err[0]
    args.log = src
    assert cmd.run(args) == 0 and frames(tmp_path / "x.mcap")[0].sensors == "inertial"


# -- Parquet -----------------------------------------------------------------------------------

try:
    import pyarrow as pa
    import pyarrow.parquet as pq
except ImportError:  # the parquet extra is not installed: the tests below are skipped
    pa = pq = None
needs_arrow = pytest.mark.skipif(
    pa is None, reason="the parquet extra: pip install 'railgrip[parquet]'"
)


@needs_arrow
def test_parquet_round_trip_gives_the_csv_import_frames_and_estimates(simulated, tmp_path):
    assert export_parquet(simulated, tmp_path / "run.parquet") == 300
    assert export_csv(simulated, tmp_path / "run.csv") == 300
    assert import_log(tmp_path / "run.parquet", tmp_path / "p.mcap", **IDS) == 30
    assert import_csv(tmp_path / "run.csv", tmp_path / "c.mcap", **IDS) == 30
    a, p, c = frames(simulated), frames(tmp_path / "p.mcap"), frames(tmp_path / "c.mcap")
    assert p == c == a and p[0].sensors == "inertial"
    np.testing.assert_array_equal(estimates(p), estimates(c))


def _table(simulated, tmp_path):
    export_parquet(simulated, tmp_path / "run.parquet")
    return pq.read_table(tmp_path / "run.parquet")


@needs_arrow
def test_parquet_timestamps_integer_columns_and_iso_strings(simulated, tmp_path):
    t = _table(simulated, tmp_path)
    ref = read_parquet(tmp_path / "run.parquet")
    t0 = datetime(2026, 10, 21, 7, 15, tzinfo=UTC)
    us = np.round(t.column("time_s").to_numpy() * 1e6).astype(np.int64)
    stamps = pa.array(np.datetime64("2026-10-21T07:15:00", "us") + us, pa.timestamp("us"))
    iso = [(t0 + timedelta(microseconds=int(u))).isoformat() for u in us]
    chain = pa.array(np.round(t.column("chainage_m").to_numpy()).astype(np.int32))
    for time_col in (stamps, pa.array(iso)):
        u = t.drop(["time_s"]).add_column(0, "time", time_col)
        u = u.set_column(u.column_names.index("chainage_m"), "chainage_m", chain)
        pq.write_table(u, tmp_path / "u.parquet")
        run = read_parquet(tmp_path / "u.parquet")
        assert run.start_time == "2026-10-21T07:15:00Z" and run.rate_hz == ref.rate_hz
        np.testing.assert_allclose(run.t_s, ref.t_s, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(run.chainage_m, np.round(ref.chainage_m))
        np.testing.assert_array_equal(run.y, ref.y)


def _nulled(t, name, k):
    col = t.column(name).to_pylist()
    col[k] = None
    return t.set_column(t.column_names.index(name), name, pa.array(col, pa.float64()))


def _valued(t, name, k, v):
    col = t.column(name).to_numpy().copy()
    col[k] = v
    return t.set_column(t.column_names.index(name), name, pa.array(col))


@needs_arrow
@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.drop(["g_psiBF [rad/s]"]), "missing channel 'g_psiBF' of sensor set"),
        (
            lambda t: t.rename_columns([n.replace("[m/s^2]", "[g]") for n in t.column_names]),
            "column 'a_yFF_L [g]': channel a_yFF_L is in m/s^2, not g",
        ),
        (lambda t: t.drop(["time_s"]), "missing time column: give time_s [s] or time"),
        (lambda t: t.drop(["chainage_m"]), "missing position column"),
        (lambda t: _valued(t, "time_s", 7, 0.0), "row 8: time 0.0 does not increase"),
        (
            lambda t: pa.concat_tables([t.slice(0, 100), t.slice(103)]),
            "rows 100-101: a gap of 0.04 s",
        ),
        (lambda t: _nulled(t, "a_yBF [m/s^2]", 4), "row 5, column 'a_yBF [m/s^2]': no value"),
        (
            lambda t: _valued(t, "chainage_m", 2, np.inf),
            "row 3, column 'chainage_m': inf is not a finite number",
        ),
        (
            lambda t: t.set_column(
                t.column_names.index("speed_mps"),
                "speed_mps",
                pa.array([str(v) for v in t.column("speed_mps").to_pylist()]),
            ),
            "column 'speed_mps': Parquet type string, expected a number",
        ),
        (
            lambda t: t.drop(["time_s"]).add_column(0, "time", pa.array(np.arange(t.num_rows))),
            "column 'time': Parquet type int64, expected a timestamp or ISO 8601",
        ),
        (lambda t: t.slice(0, 1), "1 data rows: a run needs at least 2"),
    ],
)
def test_each_malformed_parquet_is_refused_by_name(simulated, tmp_path, edit, message):
    pq.write_table(edit(_table(simulated, tmp_path)), tmp_path / "bad.parquet")
    with pytest.raises(ImportError_, match=re.escape(message)):
        read_parquet(tmp_path / "bad.parquet")


@needs_arrow
def test_a_file_that_is_not_parquet_and_parquet_without_pyarrow(
    simulated, tmp_path, monkeypatch, capsys
):
    (tmp_path / "x.parquet").write_text("time_s,chainage_m\n0,1\n")
    with pytest.raises(ImportError_, match="x.parquet: not a readable Parquet file"):
        read_parquet(tmp_path / "x.parquet")
    export_parquet(simulated, tmp_path / "run.parquet")
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    args = argparse.Namespace(
        log=tmp_path / "run.parquet",
        out=tmp_path / "x.mcap",
        sensors="inertial",
        direction=1,
        **IDS,
    )
    assert cmd.run(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"railgrip import: {tmp_path / 'run.parquet'}: reading or writing Parquet needs pyarrow: "
        "pip install 'railgrip[parquet]'"
    ]
