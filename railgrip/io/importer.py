"""Logged runs in and out as CSV or Parquet: ``railgrip import`` (-> MCAP) and its export peers.

The format
----------
CSV: one header row, then one row per sample, comma separated, ``.`` as the decimal point.
Parquet: one column per header below, one row per sample; numeric columns of any integer or
floating type, ``time`` a timestamp column (without a zone: UTC) or ISO 8601 strings. The
columns, their names and units are the same for both:

=====================  =======================================================================
column                 meaning
=====================  =======================================================================
``time_s``             sample time [s] (any origin), or instead
``time``               an ISO 8601 timestamp (``2026-10-21T07:15:00.010Z``; without a zone:
                       UTC); exactly one of the two
``chainage_m``         odometry chainage along the route [m], or instead ``gnss_chainage_m``
                       (chainage from GNSS map matching [m]); exactly one of the two
``speed_mps``          odometry speed [m/s], > 0 when running; optional: without it the
                       speed is the chainage's slope times the direction of travel
``<channel> [<unit>]`` one column per channel of the sensor set (:mod:`railgrip.sensorsets`),
                       named as declared with its SI unit in brackets, e.g.
                       ``a_yFF_L [m/s^2]``, ``g_psiFF [rad/s]``; ``ideal``: ``yFF [m]``,
                       ``yFF' [m/s]``, ...
=====================  =======================================================================

Columns may come in any order; other columns are ignored. Samples must be evenly spaced (the
rate is the median interval; every interval within 1 % of it), strictly increasing in time,
with no gap, and every value a finite number. Each refusal is a :class:`ImportError_` naming
the column or row (1-based data row) and what is wrong: a missing channel, a channel in
another unit, a time that does not increase, a gap (an interval over 1.01 times the rate's),
an unreadable or non-finite value, too few rows; in Parquet also a column that is not
numeric, a missing value (null) and a file that is not Parquet. Parquet needs pyarrow, the
``parquet`` extra (``pip install 'railgrip[parquet]'``); without it :func:`read_parquet`
refuses in one line that names the extra.

The recording gets one :class:`railgrip.records.SensorFrame` per ``frame_len`` samples on the
train's sensor key, stream time from the first sample (its wall time, for ``time``, in the
metadata ``start_time``), as ``railgrip simulate`` writes them; ``railgrip replay`` plays it.
"""

from __future__ import annotations

import csv
import math
import os
import re
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from railgrip.errors import RailgripError
from railgrip.io.keys import sensors_key
from railgrip.io.recording import RecordingReader, RecordingWriter
from railgrip.records import SensorFrame
from railgrip.sensorsets import SensorSet, get

__all__ = [
    "ImportError_",
    "LoggedRun",
    "export_csv",
    "export_parquet",
    "import_csv",
    "import_log",
    "import_parquet",
    "read_csv",
    "read_log",
    "read_parquet",
    "write_recording",
]

#: file suffixes read as Parquet by :func:`read_log` (anything else is CSV)
PARQUET_SUFFIXES = (".parquet", ".pq")

#: the largest interval between two samples, as a multiple of the rate's
GAP_FACTOR = 1.01
_HEADER_RE = re.compile(r"^\s*(?P<name>[^\[\]]+?)\s*\[(?P<unit>[^\]]*)\]\s*$")


class ImportError_(RailgripError, ValueError):
    """A logged run that cannot be imported; the text names the column or row."""


@dataclass(frozen=True)
class LoggedRun:
    """A logged run: evenly spaced samples of one sensor set with position tags."""

    sensors: SensorSet
    rate_hz: float
    t_s: np.ndarray  # (T,) [s] from the first sample
    chainage_m: np.ndarray  # (T,)
    speed_mps: np.ndarray  # (T,)
    y: np.ndarray  # (T, n) the channels in the set's order [SI units]
    start_time: str = ""  # ISO 8601 wall time of the first sample, when the log gave one


def _float(text: str, row: int, col: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ImportError_(f"row {row}, column {col!r}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ImportError_(f"row {row}, column {col!r}: {text!r} is not a finite number")
    return v


def _iso(text: str, row: int) -> datetime:
    """An ISO 8601 timestamp (UTC when it has no zone)."""
    try:
        t = datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        raise ImportError_(
            f"row {row}, column 'time': {text!r} is not an ISO 8601 timestamp"
        ) from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=UTC)
    return t


def _pick(names: dict[str, int], one_of: tuple[str, ...], what: str) -> str | None:
    got = [n for n in one_of if n in names]
    if len(got) > 1:
        raise ImportError_(f"columns {' and '.join(got)}: give one {what}, not both")
    return got[0] if got else None


@dataclass(frozen=True)
class _Columns:
    """Where the columns of a logged run are in its header (by index)."""

    time: str  # "time_s" or "time"
    time_i: int
    pos: str  # "chainage_m" or "gnss_chainage_m"
    pos_i: int
    speed_i: int | None
    channels: list[int]  # in the set's order
    header: list[str]


def _columns(header: list[str], sset: SensorSet) -> _Columns:
    """The columns of the format in ``header`` (module docstring), or ImportError_."""
    plain: dict[str, int] = {}
    units: dict[str, tuple[str, int]] = {}
    for i, h in enumerate(header):
        m = _HEADER_RE.match(h)
        if m:
            units[m["name"]] = (m["unit"].strip(), i)
        else:
            plain[h] = i
    tcol = _pick(plain, ("time_s", "time"), "time column (time_s or time)")
    if tcol is None:
        raise ImportError_("missing time column: give time_s [s] or time (ISO 8601)")
    xcol = _pick(plain, ("chainage_m", "gnss_chainage_m"), "position column")
    if xcol is None:
        raise ImportError_("missing position column: give chainage_m or gnss_chainage_m")
    cols = []
    for ch in sset.channels:
        if ch.name not in units:
            hint = " (without a unit)" if ch.name in plain else ""
            raise ImportError_(
                f"missing channel {ch.name!r}{hint} of sensor set {sset.name!r}: expected a "
                f"column '{ch.name} [{ch.unit}]'"
            )
        unit, i = units[ch.name]
        if unit != ch.unit:
            raise ImportError_(
                f"column {header[i]!r}: channel {ch.name} is in {ch.unit}, not {unit or 'no unit'}"
            )
        cols.append(i)
    return _Columns(
        tcol, plain[tcol], xcol, plain[xcol], plain.get("speed_mps"), cols, list(header)
    )


def _check_args(sensors: str, direction: int) -> SensorSet:
    sset = get(sensors)
    if direction not in (1, -1):
        raise ImportError_(f"direction must be +1 or -1, got {direction!r}")
    return sset


def _rows_needed(T: int) -> None:
    if T < 2:
        raise ImportError_(f"{T} data rows: a run needs at least 2")


def _run(sset, direction, t, x, v, y, first: datetime | None) -> LoggedRun:
    """The checked run of the columns read (times from the first sample [s]; ``first`` the
    wall time of the first sample where the log gave one)."""
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0])
        raise ImportError_(
            f"row {k + 2}: time {float(t[k + 1])!r} does not increase "
            f"(row {k + 1}: {float(t[k])!r})"
        )
    period = float(np.median(dt))
    gaps = np.flatnonzero(dt > GAP_FACTOR * period)
    if gaps.size:
        k = int(gaps[0])
        raise ImportError_(
            f"rows {k + 1}-{k + 2}: a gap of {dt[k]:.6g} s in samples every {period:.6g} s "
            f"({len(gaps)} gap(s) in all); import each stretch on its own"
        )
    uneven = np.flatnonzero(dt < period / GAP_FACTOR)
    if uneven.size:
        k = int(uneven[0])
        raise ImportError_(
            f"rows {k + 1}-{k + 2}: an interval of {dt[k]:.6g} s in samples every "
            f"{period:.6g} s: the samples are not evenly spaced"
        )
    if v is None:
        v = direction * np.gradient(x, t)
    start = first.astimezone(UTC).isoformat().replace("+00:00", "Z") if first else ""
    # the rate to a micro-hertz: a log's rounded times must not make 100 Hz a 99.9999999 Hz
    return LoggedRun(sset, round(1.0 / period, 6), t - t[0], x, v, y, start)


def read_csv(path: str | os.PathLike, sensors: str = "inertial", direction: int = 1) -> LoggedRun:
    """Read and check a logged run (module docstring); ImportError_ on any refusal."""
    sset = _check_args(sensors, direction)
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ImportError_(f"{path}: empty file, expected a header row")
    header = [h.strip() for h in rows[0]]
    c = _columns(header, sset)
    data = rows[1:]
    _rows_needed(len(data))
    T = len(data)
    t = np.empty(T)
    x = np.empty(T)
    v = np.empty(T) if c.speed_i is not None else None
    y = np.empty((T, sset.n))
    need = max([c.time_i, c.pos_i, *c.channels, c.speed_i or 0])
    stamps = []
    for k, r in enumerate(data):
        row = k + 1
        if len(r) <= need:
            raise ImportError_(f"row {row}: {len(r)} fields, the header has {len(header)}")
        if c.time == "time":  # whole microseconds from the first: exact, unlike epoch floats
            stamps.append(_iso(r[c.time_i], row))
            t[k] = (stamps[-1] - stamps[0]) // timedelta(microseconds=1) * 1e-6
        else:
            t[k] = _float(r[c.time_i], row, c.time)
        x[k] = _float(r[c.pos_i], row, c.pos)
        if v is not None:
            v[k] = _float(r[c.speed_i], row, "speed_mps")
        for j, i in enumerate(c.channels):
            y[k, j] = _float(r[i], row, header[i])
    return _run(sset, direction, t, x, v, y, stamps[0] if stamps else None)


def _pyarrow():
    """(pyarrow, pyarrow.parquet), or a one-line ImportError_ naming the extra."""
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        raise ImportError_(
            "reading or writing Parquet needs pyarrow: pip install 'railgrip[parquet]'"
        ) from None
    return pyarrow, pyarrow.parquet


def _pq_numbers(table, i: int, name: str) -> np.ndarray:
    """Column ``i`` of a Parquet table as float64, refusing a non-numeric type, a null and a
    non-finite value by column and (1-based data) row."""
    pa, _ = _pyarrow()
    col = table.column(i)
    if not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type)):
        raise ImportError_(f"column {name!r}: Parquet type {col.type}, expected a number")
    if col.null_count:
        k = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
        raise ImportError_(f"row {k + 1}, column {name!r}: no value (null)")
    a = col.to_numpy().astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        k = int(bad[0])
        raise ImportError_(f"row {k + 1}, column {name!r}: {float(a[k])!r} is not a finite number")
    return a


def _pq_times(table, i: int) -> tuple[np.ndarray, datetime]:
    """The ``time`` column of a Parquet table: (seconds from the first sample, the first
    sample's wall time), from a timestamp column or ISO 8601 strings."""
    pa, _ = _pyarrow()
    col = table.column(i)
    if col.null_count:
        k = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
        raise ImportError_(f"row {k + 1}, column 'time': no value (null)")
    if pa.types.is_timestamp(col.type):
        # whole microseconds from the first sample, as for ISO text
        us = col.cast(pa.timestamp("us", tz=col.type.tz)).to_numpy().astype("datetime64[us]")
        us = us.astype(np.int64)
        first = datetime(1970, 1, 1, tzinfo=UTC) + timedelta(microseconds=int(us[0]))
        return (us - us[0]) * 1e-6, first
    if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
        stamps = [_iso(v, k + 1) for k, v in enumerate(col.to_pylist())]
        t = np.array([(s - stamps[0]) // timedelta(microseconds=1) * 1e-6 for s in stamps])
        return t, stamps[0]
    raise ImportError_(
        f"column 'time': Parquet type {col.type}, expected a timestamp or ISO 8601 strings"
    )


def read_parquet(
    path: str | os.PathLike, sensors: str = "inertial", direction: int = 1
) -> LoggedRun:
    """Read and check a logged run from a Parquet file (module docstring): the same columns,
    units and checks as :func:`read_csv`; ImportError_ on any refusal."""
    sset = _check_args(sensors, direction)
    pa, pq = _pyarrow()
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise ImportError_(f"{path}: not a readable Parquet file ({exc})") from None
    header = [str(n).strip() for n in table.column_names]
    c = _columns(header, sset)
    _rows_needed(table.num_rows)
    first = None
    if c.time == "time":
        t, first = _pq_times(table, c.time_i)
    else:
        t = _pq_numbers(table, c.time_i, c.time)
    x = _pq_numbers(table, c.pos_i, c.pos)
    v = None if c.speed_i is None else _pq_numbers(table, c.speed_i, "speed_mps")
    y = np.column_stack([_pq_numbers(table, i, header[i]) for i in c.channels])
    return _run(sset, direction, t, x, v, y, first)


def read_log(path: str | os.PathLike, sensors: str = "inertial", direction: int = 1) -> LoggedRun:
    """:func:`read_parquet` for a file ending in one of :data:`PARQUET_SUFFIXES`, else
    :func:`read_csv`."""
    if Path(path).suffix.lower() in PARQUET_SUFFIXES:
        return read_parquet(path, sensors, direction)
    return read_csv(path, sensors, direction)


def write_recording(
    run: LoggedRun,
    out: str | os.PathLike,
    *,
    fleet: str,
    train: str,
    route: str,
    direction: int = 1,
    frame_len: int = 10,
) -> int:
    """Write ``run`` as SensorFrames of ``frame_len`` samples; returns the frames written."""
    period_ns = 1e9 / run.rate_hz
    meta = {"source": "railgrip import", "sensors": run.sensors.name}
    if run.start_time:
        meta["start_time"] = run.start_time
    T = run.y.shape[0]
    key = sensors_key(fleet, train)
    n = 0
    with RecordingWriter(out, metadata=meta) as w:
        for seq, i0 in enumerate(range(0, T, frame_len)):
            sl = slice(i0, min(i0 + frame_len, T))
            t0_ns = round(i0 * period_ns)
            frame = SensorFrame(
                fleet=fleet,
                train=train,
                seq=seq,
                t0_ns=t0_ns,
                rate_hz=run.rate_hz,
                route=route,
                direction=direction,
                chainage_m=run.chainage_m[sl],
                speed_mps=run.speed_mps[sl],
                y=run.y[sl],
                vehicle=run.sensors.vehicle,
                sensors=run.sensors.name,
            )
            w.write(key, frame, t0_ns + round((sl.stop - sl.start - 1) * period_ns))
            n += 1
    return n


def import_csv(src, dst, *, sensors="inertial", fleet, train, route, direction=1) -> int:
    """:func:`read_csv` then :func:`write_recording`; returns the frames written."""
    run = read_csv(src, sensors, direction)
    return write_recording(run, dst, fleet=fleet, train=train, route=route, direction=direction)


def import_parquet(src, dst, *, sensors="inertial", fleet, train, route, direction=1) -> int:
    """:func:`read_parquet` then :func:`write_recording`; returns the frames written."""
    run = read_parquet(src, sensors, direction)
    return write_recording(run, dst, fleet=fleet, train=train, route=route, direction=direction)


def import_log(src, dst, *, sensors="inertial", fleet, train, route, direction=1) -> int:
    """:func:`read_log` (CSV or Parquet by the suffix) then :func:`write_recording`."""
    run = read_log(src, sensors, direction)
    return write_recording(run, dst, fleet=fleet, train=train, route=route, direction=direction)


def _export_rows(src, train: str | None) -> tuple[list[str], np.ndarray]:
    """(the import format's header, one row of floats per sample) of one train's frames."""
    rows = []
    sset = None
    with RecordingReader(src) as reader:
        for _topic, _log, msg in reader.messages(include_truth=False):
            if not isinstance(msg, SensorFrame) or (train is not None and msg.train != train):
                continue
            if sset is None:
                sset, train = get(msg.sensors), msg.train
            for k in range(msg.n):
                t = (msg.t0_ns + k * 1e9 / msg.rate_hz) / 1e9
                rows.append([t, msg.chainage_m[k], msg.speed_mps[k], *msg.y[k]])
    if sset is None:
        raise ImportError_(f"{src} has no sensor frames{'' if train is None else ' of ' + train}")
    header = ["time_s", "chainage_m", "speed_mps", *(f"{c.name} [{c.unit}]" for c in sset.channels)]
    return header, np.array(rows, dtype=np.float64)


def export_csv(src: str | os.PathLike, dst: str | os.PathLike, train: str | None = None) -> int:
    """Write the sensor frames of one train of a recording (``train``, default the first
    train's) as CSV in the import format (``time_s``, ``chainage_m``, ``speed_mps``, the
    channels; floats exact to the bit). Returns the rows written."""
    header, rows = _export_rows(src, train)
    with open(Path(dst), "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows([[repr(float(v)) for v in r] for r in rows])
    return len(rows)


def export_parquet(src: str | os.PathLike, dst: str | os.PathLike, train: str | None = None) -> int:
    """:func:`export_csv`'s columns as a Parquet file of float64 columns (exact). Returns the
    rows written."""
    pa, pq = _pyarrow()
    header, rows = _export_rows(src, train)
    pq.write_table(pa.table({h: rows[:, j] for j, h in enumerate(header)}), Path(dst))
    return len(rows)
