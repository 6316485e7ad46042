"""MCAP recordings of railgrip messages: one writer, one reader, and the file tools.

Layout of a railgrip recording (also in ``recordings/README.md``):

- one channel per zenoh key (channel topic = key), message encoding ``msgpack``, the payload
  exactly the bytes of :func:`railgrip.io.codec.encode`;
- one schema per message type: name ``railgrip.<Type>/<version>``, encoding ``jsonschema``,
  data the text of ``schemas/<Type>.json``;
- a metadata record named ``railgrip`` (``dict[str, str]``, e.g. scenario, seed), written
  first so that it survives a killed writer;
- chunked (zstd by default), one rule for every file railgrip writes (:class:`_Chunker`): a
  chunk holds less than :data:`CHUNK_SPAN_NS` (1 s) of log time and ends once it passes
  :data:`CHUNK_BYTES`, so a file cut anywhere loses at most about the last second;
  :meth:`RecordingWriter.flush` ends the open chunk sooner;
- truth channels (keys with a ``truth`` chunk) sit beside the sensor channels.

Functions: :func:`info`, :func:`check`, :func:`recover`, :func:`export_json`,
:func:`convert_json`, used by ``railgrip recording info|check|recover|export|convert``;
:func:`write_geojson_mcap` for ``railgrip picture export --mcap``.

Time base: a simulated recording's log times are a wall clock, stream time 0 at a start time
(:data:`DEFAULT_START` unless ``railgrip simulate --start``) recorded in its metadata as
:data:`TIME_BASE_KEY`; its messages keep stream time. A recorder's log times are the wall
clock when it received each message. :func:`check` calls a recording ok only when
it is complete and verifiable: footer and summary present, at least one message, every
message decodes, the summary's count matches, and (for a recovered file) nothing the source's
index listed was lost. Problems with a file raise
:class:`railgrip.errors.RecordingError` saying what to do.

Requires mcap >= 1.6 (``Writer.flush()``, ``iter_messages(starting_at=...)``).
"""

from __future__ import annotations

import io
import json
import os
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Header, Metadata, Schema, Statistics
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

import railgrip
from railgrip.errors import MessageError, RecordingError
from railgrip.io.codec import decode, encode, schema_json, to_jsonable
from railgrip.io.keys import is_truth_key, parse_train_key
from railgrip.records import OLDER_SCHEMAS, RECORD_TYPES, Record

__all__ = [
    "CHUNK_BYTES",
    "CHUNK_SPAN_NS",
    "DEFAULT_START",
    "DEFAULT_START_NS",
    "METADATA_NAME",
    "RECOVERY_METADATA",
    "TIME_BASE_KEY",
    "CheckReport",
    "RecordingReader",
    "RecordingWriter",
    "check",
    "convert_json",
    "export_json",
    "info",
    "parse_start",
    "recover",
    "write_geojson_mcap",
]

#: name of the metadata record holding the recording's own key-value metadata
METADATA_NAME = "railgrip"
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
LIBRARY = f"railgrip/{railgrip.__version__}"
#: a chunk ends before a message that would make it span this much log time [ns]: about a
#: second of data, what a file cut anywhere loses at most (the recorder also ends its chunk
#: every --flush-interval <= 1 s)
CHUNK_SPAN_NS = 1_000_000_000
#: ... and after the message that takes its messages past this many bytes [bytes]: the
#: backstop for a dense stream (a recorder taking a whole fleet)
CHUNK_BYTES = 1024 * 1024
#: bytes of a Message record besides its payload (opcode, length, channel, sequence, times)
_MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8
#: name of the metadata record that :func:`recover` adds to what it writes
RECOVERY_METADATA = "railgrip.recovery"

_MAGIC = b"\x89MCAP0\r\n"
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
_MAX_PROBLEMS = 200


def _recover_hint(path: Path | str) -> str:
    return (
        f"run `railgrip recording recover {path} --out FIXED.mcap` "
        "to salvage every complete message"
    )


def _class_for_schema(name: str) -> type | None:
    """The record class of a channel's schema: its current version or an older one this
    build reads (:data:`railgrip.records.OLDER_SCHEMAS`; the codec upgrades each message)."""
    base, _, _ = name.partition("/")
    cls = RECORD_TYPES.get(base)
    if cls is not None and cls.SCHEMA == name:
        return cls
    older = OLDER_SCHEMAS.get(name)
    return older[0] if older is not None else None


def _check_time(what: str, t: Any) -> int:
    if type(t) is not int or not 0 <= t < 2**64:
        raise RecordingError(
            f"{what} is {t!r}: expected an int number of nanoseconds in [0, 2**64)"
        )
    return t


# ---------------------------------------------------------------------------------------------
# Writer
# ---------------------------------------------------------------------------------------------


def _open_mcap(path: Path, compression: str) -> tuple[Any, Writer]:
    """Create ``path`` and start an MCAP writer on it (chunk ends are :class:`_Chunker`'s)."""
    try:
        f = open(path, "wb")  # noqa: SIM115 - the caller closes it
    except OSError as exc:
        raise RecordingError(f"cannot create recording {path}: {exc}") from exc
    # mcap's own byte limit is out of reach: the chunk ends are _Chunker's alone
    # enable_data_crcs: the DataEnd record carries the data section's CRC, which check() verifies
    w = Writer(f, chunk_size=2**62, compression=_COMPRESSION[compression], enable_data_crcs=True)
    w.start(profile="", library=LIBRARY)
    return f, w


class _Chunker:
    """The one chunking rule of every MCAP file railgrip writes.

    A chunk ends before a message whose log time would make the chunk span
    :data:`CHUNK_SPAN_NS` or more (earliest to latest log time in it), and after a message
    that takes its payload bytes to :data:`CHUNK_BYTES` or more. Chunks therefore hold about
    a second of data whatever the message rate, and a file cut anywhere (a killed writer, a
    lost tail) loses at most that. Ending a chunk is mcap's ``Writer.flush()``, which also
    pushes the file's buffer to the OS.
    """

    def __init__(self, writer: Writer):
        self.writer = writer
        self.lo: int | None = None  # earliest log time in the open chunk [ns]
        self.hi = 0  # latest log time in the open chunk [ns]
        self.bytes = 0  # message bytes in the open chunk [bytes]

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int
    ) -> None:
        if self.lo is not None and max(self.hi, log_time) - min(self.lo, log_time) >= (
            CHUNK_SPAN_NS
        ):
            self.end_chunk()
        self.writer.add_message(
            channel_id, log_time=log_time, data=data, publish_time=publish_time, sequence=sequence
        )
        if self.lo is None:
            self.lo = self.hi = log_time
        else:
            self.lo, self.hi = min(self.lo, log_time), max(self.hi, log_time)
        self.bytes += len(data) + _MESSAGE_OVERHEAD
        if self.bytes >= CHUNK_BYTES:
            self.end_chunk()

    def end_chunk(self) -> None:
        """Write the open chunk (if it holds a message) and flush the stream."""
        self.writer.flush()
        self.lo, self.hi, self.bytes = None, 0, 0


class RecordingWriter:
    """Write railgrip messages to an MCAP file, in place (a killed writer leaves it recoverable).

    Parameters
    ----------
    path : path of the file to create (overwritten if it exists).
    metadata : ``dict[str, str]`` stored in the ``railgrip`` metadata record.
    compression : ``"zstd"`` (default), ``"lz4"`` or ``"none"``.

    Chunks follow the project's one rule (:class:`_Chunker`: under a second of log time,
    :data:`CHUNK_BYTES` at most); :meth:`flush` ends the open chunk sooner.

    Not thread-safe: call :meth:`write` and :meth:`flush` from one thread.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        metadata: dict[str, str] | None = None,
        compression: str = "zstd",
    ):
        if not hasattr(Writer, "flush"):
            raise RecordingError(
                "railgrip recordings need mcap >= 1.6 (Writer.flush); upgrade mcap"
            )
        meta = dict(metadata or {})
        if not all(type(k) is str and type(v) is str for k, v in meta.items()):
            raise RecordingError(f"recording metadata must be dict[str, str], got {meta!r}")
        if compression not in _COMPRESSION:
            raise RecordingError(
                f"compression {compression!r} is not one of {sorted(_COMPRESSION)}"
            )
        self.path = Path(path)
        self._file, self._writer = _open_mcap(self.path, compression)
        self._chunks = _Chunker(self._writer)
        # Metadata first, outside any chunk, so that it survives a killed writer.
        self._writer.add_metadata(METADATA_NAME, meta)
        self._file.flush()
        self._schema_ids: dict[type, int] = {}
        self._channels: dict[str, tuple[int, type]] = {}
        self._closed = False
        #: messages written so far
        self.n_messages = 0

    def _channel(self, topic: str, cls: type) -> int:
        entry = self._channels.get(topic)
        if entry is not None:
            if entry[1] is not cls:
                raise RecordingError(
                    f"topic {topic!r} already carries {entry[1].SCHEMA}, not {cls.SCHEMA}: "
                    "one message type per topic"
                )
            return entry[0]
        if not isinstance(topic, str) or not topic:
            raise RecordingError(f"topic {topic!r} is not a non-empty str (a zenoh key)")
        schema_id = self._schema_ids.get(cls)
        if schema_id is None:
            data = schema_json(cls).encode("utf-8")
            schema_id = self._writer.register_schema(cls.SCHEMA, SCHEMA_ENCODING, data)
            self._schema_ids[cls] = schema_id
        channel_id = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
        self._channels[topic] = (channel_id, cls)
        return channel_id

    def write(
        self, topic: str, msg: Record, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Append one message on ``topic`` (a zenoh key); times are int nanoseconds.

        ``publish_time_ns`` defaults to ``log_time_ns``. The MCAP sequence field carries
        ``msg.seq`` (mod 2**32) where the type has one.
        """
        payload = encode(msg)
        self.write_encoded(
            topic,
            type(msg),
            payload,
            log_time_ns,
            publish_time_ns,
            sequence=getattr(msg, "seq", 0) % 2**32,
        )

    def write_encoded(
        self,
        topic: str,
        cls: type,
        payload: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        *,
        sequence: int = 0,
    ) -> None:
        """Append a payload that is already ``encode(msg)`` of a valid ``cls`` message.

        For a recorder that decoded (validated) what it received and keeps the original bytes.
        """
        if self._closed:
            raise RecordingError(f"recording {self.path} is closed")
        if _class_for_schema(getattr(cls, "SCHEMA", "")) is not cls:
            raise RecordingError(f"{cls!r} is not a railgrip message class")
        log_time_ns = _check_time("log_time_ns", log_time_ns)
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        publish = _check_time("publish_time_ns", publish)
        channel_id = self._channel(topic, cls)
        self._chunks.add_message(channel_id, log_time_ns, payload, publish, sequence)
        self.n_messages += 1

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add another named metadata record (the ``railgrip`` one is written at open)."""
        if name == METADATA_NAME:
            raise RecordingError(f"metadata {METADATA_NAME!r} is written once, at open")
        self._writer.add_metadata(name, dict(data))

    def flush(self, fsync: bool = False) -> None:
        """End the open chunk and push everything written so far to the file.

        Uses mcap's public ``Writer.flush()`` (mcap >= 1.6), which finishes the chunk in
        progress (with its message indexes) and flushes the stream; after it the file holds
        only complete records. ``fsync=True`` also forces it to the disk (power loss).
        """
        if self._closed:
            return
        self._chunks.end_chunk()
        if fsync:
            os.fsync(self._file.fileno())

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# Reader
# ---------------------------------------------------------------------------------------------


def _open_complete(path: Path):
    """Open a recording for reading, refusing missing, non-MCAP and unfinished files."""
    if not path.is_file():
        raise RecordingError(f"no such recording: {path}")
    try:
        f = open(path, "rb")  # noqa: SIM115 - returned to the caller, which closes it
    except OSError as exc:
        raise RecordingError(f"cannot read recording {path}: {exc}") from exc
    try:
        size = os.fstat(f.fileno()).st_size
        head = f.read(8)
        if head != _MAGIC[: len(head)]:
            raise RecordingError(f"{path} is not an MCAP file (bad magic bytes)")
        if size < 16:
            raise RecordingError(f"{path} is truncated ({size} bytes): {_recover_hint(path)}")
        f.seek(-8, io.SEEK_END)
        if f.read(8) != _MAGIC:
            raise RecordingError(
                f"{path} is truncated or its writer was killed (no MCAP footer): "
                + _recover_hint(path)
            )
        f.seek(0)
    except BaseException:
        f.close()
        raise
    return f


TopicFilter = None | str | Iterable[str] | Callable[[str], bool]


class RecordingReader:
    """Read a finished railgrip recording.

    Raises RecordingError for a missing, truncated (writer killed), corrupt or non-railgrip
    file, saying what to do.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._file = _open_complete(self.path)
        try:
            # the file boundary: any failure of the mcap parser means a corrupt file
            self._reader = SeekingReader(self._file, validate_crcs=True)
            self._header = self._reader.get_header()
            summary = self._reader.get_summary()
        except Exception as exc:
            self._file.close()
            raise RecordingError(
                f"{self.path} is corrupt ({type(exc).__name__}: {exc}): {_recover_hint(self.path)}"
            ) from exc
        if summary is None:
            self._file.close()
            raise RecordingError(
                f"{self.path} has no MCAP summary section (not written by railgrip): "
                + _recover_hint(self.path)
            )
        self._summary = summary
        self._types: dict[int, type] = {}
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            cls = _class_for_schema(schema.name) if schema is not None else None
            if ch.message_encoding != MESSAGE_ENCODING or cls is None:
                self._file.close()
                raise RecordingError(
                    f"{self.path} is not a railgrip msgpack recording: channel {ch.topic!r} has "
                    f"message encoding {ch.message_encoding!r} and schema "
                    f"{schema.name if schema else None!r} (a JSON export cannot be read back)"
                )
            self._types[ch.id] = cls

    # -- queries -------------------------------------------------------------------------------

    def topics(self) -> list[str]:
        """The channel topics (zenoh keys), sorted."""
        return sorted(ch.topic for ch in self._summary.channels.values())

    def topic_types(self) -> dict[str, type]:
        """topic -> message class."""
        return {ch.topic: self._types[ch.id] for ch in self._summary.channels.values()}

    def metadata(self) -> dict[str, str]:
        """The ``railgrip`` metadata record ({} if the file has none)."""
        for rec in self._guard(self._reader.iter_metadata()):
            if rec.name == METADATA_NAME:
                return dict(rec.metadata)
        return {}

    def _select(self, topics: TopicFilter, include_truth: bool) -> list[str]:
        all_topics = self.topics()
        if topics is None:
            chosen = all_topics
        elif isinstance(topics, str):
            chosen = [t for t in all_topics if t == topics]
        elif callable(topics):
            chosen = [t for t in all_topics if topics(t)]
        else:
            wanted = set(topics)
            chosen = [t for t in all_topics if t in wanted]
        if not include_truth:
            chosen = [t for t in chosen if not is_truth_key(t)]
        return chosen

    def messages(
        self,
        topics: TopicFilter = None,
        include_truth: bool = True,
        start_ns: int | None = None,
        decoder: Callable[[bytes, type], Any] = decode,
    ) -> Iterator[tuple[str, int, Record]]:
        """Yield ``(topic, log_time_ns, msg)`` in log-time order across channels.

        Parameters
        ----------
        topics : None (all), a topic, a list of topics, or a predicate ``topic -> bool``.
        include_truth : False leaves out the truth channels (keys with a ``truth`` chunk).
        start_ns : only messages with log time >= start_ns [ns].
        decoder : ``decoder(payload, cls)``, what is yielded for a record of a ``cls``
            channel, raising MessageError (then a RecordingError naming the file, the topic
            and the log time) for one that does not decode. :func:`~railgrip.io.codec.decode`
            by default; :class:`~railgrip.io.codec.Encoded` passes the payloads on with
            their header checked and their arrays unread (``railgrip replay``).
        """
        for channel, record, msg in self._records(topics, include_truth, start_ns, decoder):
            yield channel.topic, record.log_time, msg

    def _records(
        self,
        topics: TopicFilter,
        include_truth: bool,
        start_ns: int | None,
        decoder: Callable[[bytes, type], Any] = decode,
    ) -> Iterator[tuple[Channel, McapMessage, Any]]:
        chosen = self._select(topics, include_truth)
        if not chosen:
            return
        it = self._reader.iter_messages(topics=chosen, starting_at=start_ns, log_time_order=True)
        for _schema, channel, record in self._guard(it):
            try:
                msg = decoder(record.data, self._types[channel.id])
            except MessageError as exc:
                raise RecordingError(
                    f"{self.path}: the message on {channel.topic} at log time {record.log_time} ns "
                    f"does not decode ({exc}); run `railgrip recording check {self.path}`"
                ) from exc
            yield channel, record, msg

    def _guard(self, it: Iterator) -> Iterator:
        """Re-raise mcap parser failures while iterating as RecordingError."""
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except Exception as exc:
                raise RecordingError(
                    f"{self.path} is corrupt ({type(exc).__name__}: {exc}): "
                    + _recover_hint(self.path)
                ) from exc
            yield item

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# Linear, tolerant scan (check, recover)
# ---------------------------------------------------------------------------------------------


class _Scan:
    """Walk an MCAP file record by record, in file order, surviving a torn tail.

    Yields ``(channel, schema, mcap message)``; a record that extends past the end of the file
    ends the scan (the writer was killed there); a corrupt record (bad CRC, undecodable) is
    skipped and noted. ``complete`` says whether the footer and closing magic were found.
    """

    def __init__(self, path: Path, parse_chunks: bool = True, seed: _Scan | None = None):
        self.path = path
        self.parse_chunks = parse_chunks
        self.complete = False
        self.stop: str | None = None  # why the scan ended early, if it did
        self.problems: list[str] = []
        self.metadata: list[tuple[str, dict[str, str]]] = []
        # a seed (a chunk-skipping pre-pass) supplies the schemas and channels repeated in the
        # summary, so that the messages of later chunks survive a corrupt first chunk
        self.schemas: dict[int, Schema] = dict(seed.schemas) if seed else {}
        self.channels: dict[int, Channel] = dict(seed.channels) if seed else {}
        self.statistics: Statistics | None = None
        self.header: Header | None = None
        #: messages that the data section's message indexes list (one index per channel and
        #: complete chunk: a torn last chunk has none)
        self.indexed = 0

    def listed(self) -> int:
        """How many messages the file's index lists: its summary statistics' count if the
        scan reached them, else what the message indexes of its complete chunks list."""
        return self.statistics.message_count if self.statistics is not None else self.indexed

    def __iter__(self) -> Iterator[tuple[Channel, Schema | None, McapMessage]]:
        if not self.path.is_file():
            raise RecordingError(f"no such recording: {self.path}")
        try:
            f = open(self.path, "rb")  # noqa: SIM115 - closed by the with below
        except OSError as exc:
            raise RecordingError(f"cannot read recording {self.path}: {exc}") from exc
        with f:
            size = os.fstat(f.fileno()).st_size
            if f.read(8) != _MAGIC:
                raise RecordingError(f"{self.path} is not an MCAP file (bad magic bytes)")
            pos = 8
            in_summary = False
            # the CRC of everything read so far (the full scan reads every byte)
            crc = zlib.crc32(_MAGIC) if self.parse_chunks else 0
            while True:
                head = f.read(9)
                if len(head) < 9:
                    self.stop = f"the file ends at byte {pos + len(head)} without an MCAP footer"
                    return
                opcode, length = struct.unpack("<BQ", head)
                end = pos + 9 + length
                if end > size:
                    self.stop = (
                        f"the {_opname(opcode)} record at byte {pos} is torn: it needs "
                        f"{9 + length} bytes but the file ends at byte {size}"
                    )
                    return
                if opcode == Opcode.CHUNK and not self.parse_chunks:
                    f.seek(length, io.SEEK_CUR)
                    pos = end
                    continue
                body = f.read(length)
                if opcode == Opcode.FOOTER:
                    tail = f.read(9)  # exactly the 8 magic bytes, then the end of the file
                    self.complete = tail == _MAGIC
                    if not self.complete:
                        self.stop = f"the footer at byte {pos} is not followed by the MCAP magic"
                    elif self.parse_chunks:
                        if not in_summary:
                            self.problems.append(
                                f"the footer at byte {pos} follows no DataEnd record: the "
                                "end of the data section is lost or corrupt"
                            )
                        self._check_summary_crc(f, pos, head + body)
                    return
                if opcode == Opcode.DATA_END:
                    in_summary = True
                    if self.parse_chunks:
                        self._check_data_crc(pos, body, crc)
                if self.parse_chunks:
                    crc = zlib.crc32(head + body, crc)
                try:
                    records = self._parse(opcode, body, in_summary)
                except Exception as exc:  # a corrupt record: skip it, keep scanning
                    self.problems.append(
                        f"the {_opname(opcode)} record at byte {pos} is corrupt "
                        f"({type(exc).__name__}: {exc}); skipped"
                    )
                    records = []
                for rec in records:
                    channel = self.channels.get(rec.channel_id)
                    if channel is None:
                        self.problems.append(
                            f"a message in the record at byte {pos} names unknown channel "
                            f"{rec.channel_id}; skipped"
                        )
                        continue
                    yield channel, self.schemas.get(channel.schema_id), rec
                pos = end

    def _check_data_crc(self, pos: int, body: bytes, crc: int) -> None:
        """Compare the DataEnd record's CRC (0: the writer kept none) with the bytes read."""
        if len(body) < 4:
            self.problems.append(f"the DataEnd record at byte {pos} is corrupt (too short)")
            return
        (stored,) = struct.unpack_from("<I", body)
        if stored not in (0, crc):
            self.problems.append(
                f"the data section's CRC is {stored:#010x} but its bytes give {crc:#010x}: "
                "a record outside the chunks (metadata, schema, channel, message index) is "
                "corrupt"
            )

    def _check_summary_crc(self, f, pos: int, footer: bytes) -> None:
        """Compare the footer's summary CRC (0: none kept) with the summary's bytes."""
        if len(footer) < 9 + 20:
            self.problems.append(f"the Footer record at byte {pos} is corrupt (too short)")
            return
        start, _offsets, stored = struct.unpack_from("<QQI", footer, 9)
        if stored == 0:
            return
        start = start or pos  # 0: the file has no summary section
        if not 0 < start <= pos:
            self.problems.append(
                f"the footer at byte {pos} puts the summary at byte {start}, outside the file"
            )
            return
        f.seek(start)
        crc = zlib.crc32(footer[: 9 + 16], zlib.crc32(f.read(pos - start)))
        if crc != stored:
            self.problems.append(
                f"the summary section's CRC is {stored:#010x} but its bytes give {crc:#010x}: "
                "its index or statistics are corrupt"
            )

    def _parse(self, opcode: int, body: bytes, in_summary: bool) -> list[McapMessage]:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            records = breakup_chunk(chunk, validate_crc=True)
        elif opcode == Opcode.MESSAGE:
            records = [McapMessage.read(stream, len(body))]
        elif opcode == Opcode.SCHEMA:
            records = [Schema.read(stream)]
        elif opcode == Opcode.CHANNEL:
            records = [Channel.read(stream)]
        elif opcode == Opcode.METADATA:
            rec = Metadata.read(stream)
            self.metadata.append((rec.name, dict(rec.metadata)))
            return []
        elif opcode == Opcode.STATISTICS:
            self.statistics = Statistics.read(stream)
            return []
        elif opcode == Opcode.HEADER:
            self.header = Header.read(stream)
            return []
        elif opcode == Opcode.MESSAGE_INDEX and not in_summary:
            _channel_id, length = struct.unpack_from("<HI", body)
            self.indexed += length // 16  # 16 bytes an entry: log time, offset
            return []
        else:
            return []
        out = []
        for rec in records:
            if isinstance(rec, Schema):
                self.schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                self.channels.setdefault(rec.id, rec)
            elif isinstance(rec, McapMessage) and not in_summary:
                out.append(rec)
        return out


def _scan_twice(path: Path) -> tuple[_Scan, _Scan]:
    """A chunk-skipping pre-pass (metadata, summary schemas and channels), and the full scan
    seeded by it (not yet iterated)."""
    pre = _Scan(path, parse_chunks=False)
    for _ in pre:
        pass
    return pre, _Scan(path, seed=pre)


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.title().replace("_", "")
    except ValueError:
        return f"unknown (opcode {opcode:#x})"


# ---------------------------------------------------------------------------------------------
# Tools
# ---------------------------------------------------------------------------------------------


def info(path: str | os.PathLike) -> dict[str, Any]:
    """Summary of a finished recording.

    Returns a dict: ``path``, ``size_bytes``, ``library``, ``message_count``, ``chunk_count``,
    ``start_ns``, ``end_ns`` (log times [ns], None if empty), ``duration_s``, ``channels``
    (list of ``{topic, schema, message_encoding, message_count}`` sorted by topic),
    ``trains`` (sorted train ids found in train-stream topics), ``metadata``.
    """
    with RecordingReader(path) as rec:
        summary = rec._summary
        stats = summary.statistics
        if stats is not None:
            counts = dict(stats.channel_message_counts)
            total = stats.message_count
            start, end = stats.message_start_time, stats.message_end_time
            n_chunks = stats.chunk_count
        else:  # a file without a statistics record: count by reading
            counts, total, start, end = {}, 0, None, None
            for _s, ch, m in rec._guard(rec._reader.iter_messages(log_time_order=False)):
                counts[ch.id] = counts.get(ch.id, 0) + 1
                total += 1
                start = m.log_time if start is None else min(start, m.log_time)
                end = m.log_time if end is None else max(end, m.log_time)
            n_chunks = len(summary.chunk_indexes)
        channels = []
        trains = set()
        for ch in sorted(summary.channels.values(), key=lambda c: c.topic):
            channels.append(
                {
                    "topic": ch.topic,
                    "schema": summary.schemas[ch.schema_id].name,
                    "message_encoding": ch.message_encoding,
                    "message_count": int(counts.get(ch.id, 0)),
                }
            )
            try:
                trains.add(parse_train_key(ch.topic).train)
            except MessageError:
                pass
        if total == 0:
            start = end = None
        return {
            "path": str(rec.path),
            "size_bytes": rec.path.stat().st_size,
            "library": rec._header.library,
            "message_count": int(total),
            "chunk_count": int(n_chunks),
            "start_ns": start,
            "end_ns": end,
            "duration_s": 0.0 if total == 0 else (end - start) / 1e9,
            "channels": channels,
            "trains": sorted(trains),
            "metadata": rec.metadata(),
        }


@dataclass(frozen=True)
class CheckReport:
    """What :func:`check` found. ``ok`` is True when ``problems`` is empty.

    ``str(report)`` is one line (``... complete, ok`` or ``... NOT ok: <first problem>``),
    then the other problems, one a line, then for a recovered file where it came from.
    """

    path: str
    #: footer and closing magic present (the writer closed the file)
    complete: bool
    #: messages read
    messages: int
    #: channels seen
    channels: int
    #: one line per problem: what makes the file as a whole not ok first (incomplete,
    #: corrupt records, unverifiable, empty, messages lost in recovery), then per-message
    #: problems capped at 200 lines plus a count
    problems: tuple[str, ...]
    #: for a file written by :func:`recover`: its source and how the source ended
    recovered_from: str | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def reason(self) -> str | None:
        """The first problem (why the file is not ok), None if it is ok."""
        return self.problems[0] if self.problems else None

    def __str__(self) -> str:
        head = (
            f"{self.path}: {self.messages} messages on {self.channels} channels, "
            f"{'complete' if self.complete else 'INCOMPLETE'}, "
            f"{'ok' if self.ok else f'NOT ok: {self.reason}'}"
        )
        lines = [head, *(f"  - {p}" for p in self.problems[1:])]
        if self.recovered_from is not None:
            lines.append(f"  {self.recovered_from}")
        return "\n".join(lines)


def check(path: str | os.PathLike) -> CheckReport:
    """Check a recording (finished or not).

    Ok only if all of these hold: the file is complete (footer and closing magic) with no
    corrupt record; its summary has a statistics record whose message count equals the
    messages read; it holds at least one message; every message decodes as its channel's
    type, ``seq`` is contiguous per topic and log time non-decreasing per topic (in file
    order); and a file written by :func:`recover` holds every message its source's index
    listed. Raises RecordingError only for a missing, unreadable or non-MCAP file.
    """
    path = Path(path)
    _pre, scan = _scan_twice(path)
    problems: list[str] = []
    extra = 0

    def note(text: str) -> None:
        nonlocal extra
        if len(problems) < _MAX_PROBLEMS:
            problems.append(text)
        else:
            extra += 1

    last_seq: dict[str, int] = {}
    last_time: dict[str, int] = {}
    bad_channels: set[int] = set()
    n = 0
    for channel, schema, record in scan:
        n += 1
        topic = channel.topic
        cls = _class_for_schema(schema.name) if schema is not None else None
        if channel.message_encoding != MESSAGE_ENCODING or cls is None:
            if channel.id not in bad_channels:
                bad_channels.add(channel.id)
                note(
                    f"{topic}: channel has message encoding {channel.message_encoding!r} and "
                    f"schema {schema.name if schema else None!r}, not a railgrip msgpack type"
                )
            continue
        t = record.log_time
        prev_t = last_time.get(topic)
        if prev_t is not None and t < prev_t:
            note(f"{topic}: log time went backwards, {prev_t} -> {t} ns")
        last_time[topic] = t
        try:
            msg = decode(record.data, expect=cls)
        except MessageError as exc:
            note(f"{topic}: the message at log time {t} ns does not decode: {exc}")
            continue
        seq = getattr(msg, "seq", None)
        if seq is not None:
            prev = last_seq.get(topic)
            if prev is not None and seq != prev + 1:
                if seq > prev + 1:
                    note(f"{topic}: seq gap {prev} -> {seq} ({seq - prev - 1} missing)")
                else:
                    note(f"{topic}: seq {prev} -> {seq} (repeated or went backwards)")
            last_seq[topic] = seq
    if extra:
        problems.append(f"... and {extra} more problems")
    recovery = next((m for name, m in scan.metadata if name == RECOVERY_METADATA), None)
    whole = _file_problems(path, scan, n, recovery)
    origin = None
    if recovery is not None:
        origin = f"recovered from {recovery.get('source', '?')}"
        if recovery.get("source_complete") == "false":
            origin += (
                f", which ended early ({recovery.get('source_end', '?')}): "
                "what followed its last complete chunk is lost"
            )
    return CheckReport(str(path), scan.complete, n, len(scan.channels), (*whole, *problems), origin)


def _file_problems(path: Path, scan: _Scan, n: int, recovery: dict[str, str] | None) -> list[str]:
    """What makes the file as a whole not ok, most telling first (``n`` messages read,
    ``recovery`` the file's recovery metadata if :func:`recover` wrote it)."""
    out = []
    if not scan.complete:
        out.append(f"{path} is incomplete: {scan.stop}; {_recover_hint(path)}")
    out += scan.problems
    if scan.complete and scan.statistics is None:
        out.append(
            f"{path} has no summary statistics, so its message count cannot be verified; "
            + _recover_hint(path)
        )
    elif scan.complete and scan.statistics.message_count != n:
        out.append(f"the summary counts {scan.statistics.message_count} messages but {n} were read")
    if n == 0:
        out.append(f"{path} holds no {'complete ' if not scan.complete else ''}messages")
    if recovery is not None and "source_indexed" in recovery:
        try:
            listed = int(recovery["source_indexed"])
        except ValueError:
            out.append(
                f"its {RECOVERY_METADATA} metadata has source_indexed = "
                f"{recovery['source_indexed']!r}, not a count"
            )
        else:
            if n < listed:
                out.append(
                    f"recovered {n} of the {listed} messages the index of its source "
                    f"{recovery.get('source', '?')} lists: {listed - n} lost (corrupt or "
                    "undecodable records)"
                )
    return out


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> int:
    """Salvage every complete message of ``src`` (e.g. a recording whose writer was killed:
    no footer, a torn last chunk) into a new, finished recording ``dst``.

    Payloads are copied byte for byte with their topics, log/publish times and metadata;
    messages that do not decode as their channel's type are left out. Returns the number of
    messages recovered. ``dst`` also gets a ``railgrip.recovery`` metadata record (source,
    recovered, dropped, whether the source was complete, where it ended, and
    ``source_indexed``: how many messages the source's index listed), from which
    :func:`check` of ``dst`` tells whether messages were lost. A torn last chunk has no
    index: its messages are lost without being counted (at most about a second of data,
    :data:`CHUNK_SPAN_NS`).
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise RecordingError(f"recover needs a different output file than {src}")
    # pass 1 reads the metadata (chunks skipped), so that dst can be opened with it
    meta_scan, scan = _scan_twice(src)
    meta = dict(next((m for name, m in meta_scan.metadata if name == METADATA_NAME), {}))
    n = dropped = 0
    with RecordingWriter(dst, metadata=meta) as out:
        for name, data in meta_scan.metadata:
            if name != METADATA_NAME:
                out.add_metadata(name, data)
        for channel, schema, record in scan:
            cls = _class_for_schema(schema.name) if schema is not None else None
            if channel.message_encoding != MESSAGE_ENCODING or cls is None:
                dropped += 1
                continue
            try:
                msg = decode(record.data, expect=cls)
            except MessageError:
                dropped += 1
                continue
            # an older version's message is written as the current one (its channel's schema)
            data = record.data if schema.name == cls.SCHEMA else encode(msg)
            out.write_encoded(
                channel.topic,
                cls,
                data,
                record.log_time,
                record.publish_time,
                sequence=record.sequence,
            )
            n += 1
        out.add_metadata(
            RECOVERY_METADATA,
            {
                "source": str(src),
                "recovered": str(n),
                "dropped": str(dropped),
                "source_complete": str(scan.complete).lower(),
                "source_end": scan.stop or "footer",
                "source_indexed": str(meta_scan.listed()),
            },
        )
    return n


def _json_schema(cls: type) -> bytes:
    """The JSON Schema of the JSON view of a type (:func:`to_jsonable`): arrays as lists."""
    schema = json.loads(schema_json(cls))
    schema.pop("$defs", None)
    schema["description"] = (
        schema.get("description", "").split(" Wire form:")[0]
        + " JSON view (railgrip recording export --json): numeric arrays as nested lists."
    )
    for fname, key, spec in cls._FIELDS:
        if spec.is_array:
            leaf = {"type": "number" if spec.floating else "integer"}
            node = {"type": "array", "items": leaf}
            cols = _fixed_cols(cls, fname, spec)
            if cols is not None:
                node = {"type": "array", "items": {**node, "minItems": cols, "maxItems": cols}}
            node["description"] = schema["properties"][key].get("description", "")
            schema["properties"][key] = node
    return json.dumps(schema, indent=2).encode("utf-8")


def export_json(src: str | os.PathLike, dst: str | os.PathLike) -> int:
    """Write a JSON-encoded copy of a finished recording (for Foxglove): same topics and
    times, message encoding ``json``, each message :func:`to_jsonable` (arrays as nested
    lists), schemas the matching JSON view. Returns the number of messages written.
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise RecordingError(f"export needs a different output file than {src}")
    with RecordingReader(src) as rec:
        meta = rec.metadata()
        types = rec.topic_types()
        f, w = _open_mcap(dst, "zstd")
        chunks = _Chunker(w)
        n = 0
        with f:
            w.add_metadata(METADATA_NAME, meta)
            schema_ids: dict[type, int] = {}
            channel_ids: dict[str, int] = {}
            for topic in sorted(types):
                cls = types[topic]
                if cls not in schema_ids:
                    schema_ids[cls] = w.register_schema(
                        cls.SCHEMA, SCHEMA_ENCODING, _json_schema(cls)
                    )
                channel_ids[topic] = w.register_channel(topic, "json", schema_ids[cls])
            for channel, record, msg in rec._records(None, True, None):
                data = json.dumps(to_jsonable(msg), separators=(",", ":"), allow_nan=False)
                chunks.add_message(
                    channel_ids[channel.topic],
                    record.log_time,
                    data.encode("utf-8"),
                    record.publish_time,
                    record.sequence,
                )
                n += 1
            w.finish()
    return n


# ---------------------------------------------------------------------------------------------
# Time base, per-sample JSON for Foxglove, a GeoJSON message
# ---------------------------------------------------------------------------------------------

#: where a simulated recording's stream time 0 is put on the wall clock unless told otherwise
#: (``railgrip simulate --start``): a fixed date, so that a simulation stays reproducible to
#: the byte, and a plausible one for the data, a weekday morning in the leaf-fall season
DEFAULT_START = "2024-11-04T07:00:00+00:00"
#: metadata key (in the ``railgrip`` record) of a recording's time base [ns, str]: its log
#: times are this plus the messages' stream times
TIME_BASE_KEY = "time_base_ns"
#: log times below this [ns] (2001-09-09) read as stream times, not a wall clock
WALL_CLOCK_FROM_NS = 10**18
#: message encoding of :func:`convert_json`'s output
JSON_ENCODING = "json"


def parse_start(text: str) -> int:
    """An ISO 8601 date and time (``2024-11-04T07:00:00Z``; UTC when it has no offset) ->
    nanoseconds since the Unix epoch; RecordingError for anything else, or a time before
    2001-09-09 (that would read as a stream time) or past 2500."""
    from datetime import UTC, datetime

    try:
        when = datetime.fromisoformat(text.strip())
    except (AttributeError, ValueError):
        raise RecordingError(
            f"start {text!r} is not an ISO 8601 date and time, e.g. 2024-11-04T07:00:00Z"
        ) from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    delta = when - datetime(1970, 1, 1, tzinfo=UTC)
    ns = (delta.days * 86_400 + delta.seconds) * 10**9 + delta.microseconds * 1000
    if not WALL_CLOCK_FROM_NS <= ns < 16_725_225_600 * 10**9:  # 2500-01-01
        raise RecordingError(
            f"start {text!r} is outside 2001-09-09..2500-01-01 (an earlier log time reads as "
            "a stream time, not a date)"
        )
    return ns


#: :data:`DEFAULT_START` [ns since the Unix epoch]
DEFAULT_START_NS = parse_start(DEFAULT_START)


def _fixed_cols(cls: type, fname: str, spec) -> int | None:
    """Columns of an (n, cols) array field for a JSON view, None for (n,): a width the record
    fixes from another field (a SensorFrame's y, by its sensor set) is laid out as the
    default set's (railgrip.sensorsets.DEFAULT_SENSORS, the ideal 14 channels)."""
    from railgrip.records import COLS_BY_RECORD
    from railgrip.sensorsets import DEFAULT_SENSORS, get

    if spec.cols == COLS_BY_RECORD:
        return get(DEFAULT_SENSORS).n
    return spec.cols


def _column_names(cls: type, key: str, cols: int) -> list[str]:
    """Names of the columns of a per-sample (n, cols) array of a train stream, as fields of
    a sample message: the model's output and state names for ``y`` and ``x``, the field and
    the wheelset (``force_y_N_FF``) for the truth's per-wheelset arrays, ``<key>_<j>`` else.
    A prime (rate) is written ``_dot``: ``yFF'`` -> ``yFF_dot``."""
    from railgrip.estimation.kbf import STATE_NAMES
    from railgrip.physics.vehicle import OUTPUT_NAMES, WHEELSETS
    from railgrip.records import CreepEstimate, SensorFrame

    if cls is SensorFrame and key == "y" and cols == len(OUTPUT_NAMES):
        names = list(OUTPUT_NAMES)
    elif cls is CreepEstimate and key == "x" and cols == len(STATE_NAMES):
        names = list(STATE_NAMES)
    elif cols == len(WHEELSETS):
        names = [f"{key}_{w}" for w in WHEELSETS]
    else:
        names = [f"{key}_{j}" for j in range(cols)]
    return [n.replace("'", "_dot") for n in names]


def _is_sampled(cls: type) -> bool:
    """A train stream (sensors, truth, creep): n samples at ``rate_hz`` from ``t0_ns``."""
    from railgrip.records import CreepEstimate, SensorFrame, TruthFrame

    return cls in (SensorFrame, TruthFrame, CreepEstimate)


_TIMESTAMP_SCHEMA = {
    "description": "the message's log time, since the Unix epoch (Foxglove's time type)",
    "type": "object",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}


def _sample_schema(cls: type) -> tuple[str, bytes, list]:
    """(schema name, JSON Schema, layout) of one sample of a train stream's record: its
    scalar fields, ``sample`` and ``t_s``, one field per column of each per-sample array,
    ``timestamp``. The layout lists ``(key, column names or None)`` of the arrays."""
    base = json.loads(schema_json(cls))
    props: dict[str, Any] = {}
    layout = []
    for fname, key, spec in cls._FIELDS:
        node = base["properties"][key]
        text = node.get("description", "")
        if not spec.is_array:
            props[key] = dict(node)
            continue
        leaf = "number" if spec.floating else "integer"
        cols = _fixed_cols(cls, fname, spec)
        if cols is None:
            props[key] = {"description": f"{text} (this sample's)", "type": leaf}
            layout.append((key, None))
        else:
            names = _column_names(cls, key, cols)
            for j, name in enumerate(names):
                props[name] = {"description": f"{text} (column {j})", "type": leaf}
            layout.append((key, names))
    props["sample"] = {"description": "index of the sample in its frame", "type": "integer"}
    props["t_s"] = {"description": "stream time of the sample [s]", "type": "number"}
    props["timestamp"] = _TIMESTAMP_SCHEMA
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"{cls.__name__} sample",
        "description": f"One sample of a {cls.__name__} (railgrip recording convert --to json).",
        "type": "object",
        "properties": props,
    }
    base_name, _, version = cls.SCHEMA.partition("/")
    return f"{base_name}.sample/{version}", json.dumps(schema, indent=2).encode(), layout


def _record_schema(cls: type) -> bytes:
    """The JSON Schema of a whole record's JSON view with its ``timestamp``."""
    schema = json.loads(_json_schema(cls))
    schema["properties"]["timestamp"] = _TIMESTAMP_SCHEMA
    return json.dumps(schema, indent=2).encode()


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def time_base(meta: dict[str, str], first_log_ns: int | None) -> int | None:
    """A recording's time base [ns]: its log times minus its messages' stream times. The
    metadata's ``TIME_BASE_KEY`` when given; 0 when its log times are stream times (before
    2001-09-09: a simulation written without one); None for a wall clock of its own (a
    recorder's receive times)."""
    base = meta.get(TIME_BASE_KEY)
    if base is not None:
        try:
            return int(base)
        except ValueError:
            raise RecordingError(f"metadata {TIME_BASE_KEY} = {base!r} is not an integer") from None
    if first_log_ns is None or first_log_ns < WALL_CLOCK_FROM_NS:
        return 0
    return None


def time_shift(meta: dict[str, str], start_ns: int | None, first_log_ns: int | None) -> int:
    """What :func:`convert_json` adds to a recording's log times [ns] so that they are a
    wall clock: ``start_ns`` minus the file's :func:`time_base` when ``start_ns`` is given;
    else :data:`DEFAULT_START_NS` for a file whose log times are stream times, nothing for
    one with a time base or a wall clock of its own."""
    base = time_base(meta, first_log_ns)
    if start_ns is None:
        return DEFAULT_START_NS if base == 0 and TIME_BASE_KEY not in meta else 0
    if base is None:
        raise RecordingError(
            "the recording's log times are a wall clock already (a recorder's file); --start "
            "moves simulated recordings only: leave it out"
        )
    return start_ns - base


def convert_json(
    src: str | os.PathLike, dst: str | os.PathLike, start_ns: int | None = None
) -> dict[str, Any]:
    """Write ``dst``, an MCAP file Foxglove opens as it is: message encoding ``json``, schema
    encoding ``jsonschema``, the source's topics; each sensor, truth and creep frame split
    into one message per sample, logged at the sample's time, with its scalar fields, one
    field per array column (``yFF``, ``yFF_dot``, ..., ``force_y_N_FF``, ...), ``sample``,
    ``t_s`` and ``timestamp`` (``{sec, nsec}``, the log time); any other record whole, as its
    JSON view with ``timestamp``. Log times are moved onto a wall clock by
    :func:`time_shift` (``start_ns``: where stream time 0 goes).

    Returns ``{"messages", "samples", "records", "shift_ns", "start_ns", "end_ns"}``.
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise RecordingError(f"convert needs a different output file than {src}")
    summary = info(src)
    with RecordingReader(src) as rec:
        meta = rec.metadata()
        types = rec.topic_types()
        shift = time_shift(meta, start_ns, summary["start_ns"])
        out_meta = dict(meta, converted_from=src.name, conversion="railgrip recording convert")
        base = time_base(meta, summary["start_ns"])
        if base is not None:
            out_meta[TIME_BASE_KEY] = str(base + shift)
        f, w = _open_mcap(dst, "zstd")
        chunks = _Chunker(w)
        counts = {"messages": 0, "samples": 0, "records": 0}
        lo = hi = None
        with f:
            w.add_metadata(METADATA_NAME, out_meta)
            schema_ids: dict[type, int] = {}
            layouts: dict[type, list] = {}
            channel_ids: dict[str, int] = {}
            seqs: dict[str, int] = {}
            for topic in sorted(types):
                cls = types[topic]
                if cls not in schema_ids:
                    if _is_sampled(cls):
                        name, data, layouts[cls] = _sample_schema(cls)
                    else:
                        name, data = cls.SCHEMA, _record_schema(cls)
                    schema_ids[cls] = w.register_schema(name, SCHEMA_ENCODING, data)
                channel_ids[topic] = w.register_channel(topic, JSON_ENCODING, schema_ids[cls])
                seqs[topic] = 0
            for channel, record, msg in rec._records(None, True, None):
                cid, topic = channel_ids[channel.topic], channel.topic
                for t_ns, doc in _json_messages(msg, record.log_time, shift, layouts):
                    data = json.dumps(doc, separators=(",", ":"), allow_nan=False)
                    chunks.add_message(cid, t_ns, data.encode("utf-8"), t_ns, seqs[topic] % 2**32)
                    seqs[topic] += 1
                    lo = t_ns if lo is None else min(lo, t_ns)
                    hi = t_ns if hi is None else max(hi, t_ns)
                    counts["messages"] += 1
                    counts["samples" if type(msg) in layouts else "records"] += 1
            w.finish()
    return {**counts, "shift_ns": shift, "start_ns": lo, "end_ns": hi}


def _json_messages(msg: Record, log_ns: int, shift: int, layouts: dict):
    """``(log time, JSON doc)`` of each message :func:`convert_json` writes for ``msg``."""
    layout = layouts.get(type(msg))
    if layout is None:
        t = _check_time("converted log time", log_ns + shift)
        yield t, {**to_jsonable(msg), "timestamp": _stamp(t)}
        return
    period = 1e9 / msg.rate_hz
    n = msg.n
    t_last = msg.t0_ns + round((n - 1) * period)
    head = {}
    for _fname, key, spec in type(msg)._FIELDS:
        if not spec.is_array:
            v = getattr(msg, _fname)
            head[key] = dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v
    arrays = {key: getattr(msg, fname) for fname, key, spec in type(msg)._FIELDS if spec.is_array}
    for k in range(n):
        t_k = msg.t0_ns + round(k * period)
        t = _check_time("converted log time", log_ns - (t_last - t_k) + shift)
        doc = dict(head, sample=k, t_s=t_k / 1e9)
        for key, names in layout:
            row = arrays[key][k]
            if names is None:
                doc[key] = row.item()
            else:
                doc.update(zip(names, row.tolist(), strict=True))
        doc["timestamp"] = _stamp(t)
        yield t, doc


def write_geojson_mcap(path: str | os.PathLike, geojson: str, topic: str, log_time_ns: int) -> None:
    """An MCAP file with one message of Foxglove's ``foxglove.GeoJSON`` schema (``{"geojson":
    TEXT}``, JSON encoded) on ``topic`` at ``log_time_ns``: what Foxglove's Map panel draws."""
    schema = {
        "title": "foxglove.GeoJSON",
        "description": "GeoJSON data for annotating maps",
        "type": "object",
        "properties": {
            "geojson": {"type": "string", "description": "GeoJSON data encoded as a UTF-8 string"}
        },
    }
    t = _check_time("log_time_ns", log_time_ns)
    f, w = _open_mcap(Path(path), "zstd")
    with f:
        w.add_metadata(METADATA_NAME, {"kind": "railgrip picture export"})
        sid = w.register_schema("foxglove.GeoJSON", SCHEMA_ENCODING, json.dumps(schema).encode())
        cid = w.register_channel(topic, JSON_ENCODING, sid)
        w.add_message(
            cid,
            log_time=t,
            data=json.dumps({"geojson": geojson}).encode(),
            publish_time=t,
            sequence=0,
        )
        w.finish()
