"""The one codec of the railgrip records (:mod:`railgrip.records`): msgpack bytes and back,
the JSON view, and the JSON Schemas of the wire form, checked against the record definitions.

Wire form
---------
A msgpack map with string keys: ``schema`` (the record's ``SCHEMA``) plus one key per
dataclass field, in field order (the field name, except where :data:`railgrip.records.WIRE_KEYS`
renames it: ``adhesion_class`` travels as ``class``). Numeric arrays travel as a map of raw
little-endian C-order bytes::

    {"dtype": "<f8", "shape": [n, 14], "data": b"..."}

with dtype ``"<f8"`` (float64), ``"<i8"`` (int64) or ``"<i1"`` (int8), as each field states.
Unknown extra map keys are accepted and ignored (forward compatibility: a newer writer may add
a field without breaking older readers); every known field is required.

Decoding fills the record's slots from the wire map and runs the record's own validation
(``__post_init__``), so a decoded record and a constructed one pass the same checks; the
failure reasons are listed in :mod:`railgrip.records`. Decoding is strict about dtypes
(``"<f4"`` where ``"<f8"`` is specified is ``bad_type``). :class:`Encoded` checks a payload's
header only, for relays that pass messages on.

``schemas/<Type>.json`` is the JSON Schema of each record's wire form and ``schemas/keys.md``
the key-expression layout (builders in :mod:`railgrip.io.keys`); :func:`schema_problems` says
where a schema file and its record disagree.
"""

from __future__ import annotations

import functools
import json
import threading
from typing import Any, NamedTuple

import msgpack
import numpy as np

from railgrip.errors import MessageError, SchemaVersionError
from railgrip.records import (
    ADHESION_CLASSES,
    ALERT_KINDS,
    BY_SCHEMA,
    COLS_BY_RECORD,
    RECORD_TYPES,
    Record,
    _Array,
    _describe,
    _Float,
    _Id,
    _Int,
    _Spec,
    _Str,
    upgrade,
)
from railgrip.resources import folder

__all__ = [
    "SCHEMAS_DIR",
    "Encoded",
    "decode",
    "encode",
    "schema_json",
    "schema_problems",
    "to_jsonable",
]

#: the JSON Schema files, one per record type (``<repo>/schemas``)
SCHEMAS_DIR = folder("schemas")
#: the largest payload decoded [bytes]: a TrackChunk of railgrip.records.MAX_TRACK_SAMPLES
#: floats with room to spare; a SensorFrame is ~1.5 kB. Larger ones are ``too_large``
#: unread (msgpack never sizes anything from them)
MAX_PAYLOAD_BYTES = 16 * 1024 * 1024

_setattr = object.__setattr__


def _fail(reason: str, detail: str) -> MessageError:
    return MessageError(reason, detail)


def _array_from_wire(spec: _Array, owner: str, name: str, v: Any) -> np.ndarray:
    """The read-only array of the wire form ``{dtype, shape, data}`` of field ``owner.name``."""
    if type(v) is not dict:
        raise _fail(
            "bad_type",
            f"{owner}.{name} is {_describe(v)}, expected an array map {{dtype, shape, data}}",
        )
    try:
        dtype, shape, data = v["dtype"], v["shape"], v["data"]
    except KeyError as exc:
        raise _fail(
            "bad_type",
            f"{owner}.{name} array map lacks {exc.args[0]!r} (needs dtype, shape, data)",
        ) from None
    if dtype != spec.dtype:
        raise _fail("bad_type", f"{owner}.{name} has dtype {dtype!r}, expected {spec.dtype!r}")
    count = 1  # math.prod(shape) and the entry check in one pass (1 or 2 entries)
    ok = type(shape) is list
    if ok:
        for s in shape:
            if type(s) is not int or s < 0:
                ok = False
                break
            count *= s
    if not ok:
        raise _fail("bad_type", f"{owner}.{name} shape is {shape!r}, expected a list of ints >= 0")
    if type(data) is not bytes:
        raise _fail("bad_type", f"{owner}.{name} data is {_describe(data)}, expected bytes")
    need = count * spec.itemsize
    if len(data) != need:
        raise _fail(
            "bad_shape",
            f"{owner}.{name} has {len(data)} data bytes, shape {tuple(shape)} "
            f"of {spec.dtype} needs {need}",
        )
    # a view of the immutable bytes: no copy, and the array comes out read-only
    return np.ndarray(shape, spec.np_dtype, data)


class _Wire(NamedTuple):
    """How one record type travels, derived from its field specs."""

    #: (field name, wire key, spec), in field order
    fields: tuple[tuple[str, str, _Spec], ...]
    #: field name -> (wire key, spec)
    by_name: dict[str, tuple[str, _Spec]]
    #: the wire keys in field order
    keys: tuple[str, ...]
    #: (field name, wire key, the array field's wire reader or None), in field order
    from_wire: tuple[tuple[str, str, Any], ...]
    #: (wire key, dtype) of the array fields, for encode
    arrays: tuple[tuple[str, str], ...]
    #: field name -> the value's maker where a wire map may lack the field (``_Spec.absent``)
    absent: dict[str, Any]


def _wire(cls: type) -> _Wire:
    fields = cls._FIELDS
    return _Wire(
        fields=fields,
        by_name=dict(cls._BY_NAME),
        keys=tuple(key for _, key, _ in fields),
        from_wire=tuple(
            (fname, key, functools.partial(_array_from_wire, spec) if spec.is_array else None)
            for fname, key, spec in fields
        ),
        arrays=tuple((key, spec.dtype) for _, key, spec in fields if spec.is_array),
        absent={fname: spec.absent for fname, _, spec in fields if spec.absent is not None},
    )


#: record class -> its wire tables
_WIRE: dict[type, _Wire] = {cls: _wire(cls) for cls in RECORD_TYPES.values()}


# ---------------------------------------------------------------------------------------------
# Codec
# ---------------------------------------------------------------------------------------------


_local = threading.local()


def _pack(d: dict[str, Any]) -> bytes:
    """``msgpack.packb(d, use_bin_type=True)`` with one Packer per thread (packb makes a new
    one per call: 1.6 us against 1.2-1.3 us for the map of a SensorFrame)."""
    try:
        packer = _local.packer
    except AttributeError:
        packer = _local.packer = msgpack.Packer(use_bin_type=True)
    return packer.pack(d)


def encode(msg: Record) -> bytes:
    """The msgpack bytes of a record (already valid: it was checked when constructed)."""
    try:
        w = _WIRE[type(msg)]
    except KeyError:
        raise TypeError(f"encode() takes a railgrip record, not {type(msg).__name__}") from None
    d: dict[str, Any] = {"schema": msg.SCHEMA}
    d.update(zip(w.keys, msg._VALUES(msg), strict=True))
    for key, dtype in w.arrays:  # in place: the map keeps the field order
        a = d[key]
        d[key] = {"dtype": dtype, "shape": a.shape, "data": a.tobytes()}  # tuple: a msgpack array
    for fname, make in w.absent.items():  # optional fields at their absent value stay off
        key = w.by_name[fname][0]
        if d[key] == make():
            del d[key]
    return _pack(d)


def _resolve_schema(schema: Any) -> type:
    if type(schema) is not str:
        raise _fail("bad_type", f"schema is {_describe(schema)}, expected str")
    name, sep, version = schema.partition("/")
    cls = RECORD_TYPES.get(name)
    if cls is None or not sep:
        raise SchemaVersionError(
            "schema_unknown",
            f"schema {schema!r} is not a railgrip message type; known: "
            + ", ".join(c.SCHEMA for c in BY_SCHEMA.values()),
        )
    reads = [cls.SCHEMA, *cls.READS_OLDER]
    raise SchemaVersionError(
        "schema_version",
        f"schema {schema!r}: this build reads {' and '.join(map(repr, reads))} only; "
        "upgrade railgrip to read it",
    )


def _open(payload: bytes, expect: type | tuple[type, ...] | None) -> tuple[type, dict]:
    """The record class and the wire map of a payload: msgpack map, schema, ``expect``."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise _fail(
            "too_large", f"payload of {len(payload)} bytes, expected <= {MAX_PAYLOAD_BYTES}"
        )
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        raise _fail(
            "malformed", f"payload is not one msgpack map ({type(exc).__name__}: {exc})"
        ) from None
    if type(obj) is not dict:
        raise _fail("malformed", f"payload is a msgpack {type(obj).__name__}, expected a map")
    try:
        schema = obj["schema"]
    except KeyError:
        raise _fail("missing_field", "message has no 'schema' field") from None
    cls = BY_SCHEMA.get(schema) if type(schema) is str else None
    if cls is None:  # an older version this build reads becomes the current one's map
        cls = upgrade(obj) or _resolve_schema(schema)
    if expect is not None and cls is not expect and not (type(expect) is tuple and cls in expect):
        names = expect if type(expect) is tuple else (expect,)
        raise _fail(
            "wrong_type",
            f"got a {cls.SCHEMA} message, expected " + " or ".join(c.__name__ for c in names),
        )
    return cls, obj


def _missing(cls: type, fname: str, key: str) -> MessageError:
    wire = f" (wire key {key!r})" if key != fname else ""
    return _fail("missing_field", f"{cls.__name__}.{fname}{wire} is missing")


def _build(cls: type, obj: dict) -> Record:
    """The validated record of a wire map: every field present (or, for a field a map may
    lack, its ``absent`` value) and every array's wire form checked (in field order) while the
    slots are filled, then ``__post_init__``. Each record type runs this as one function
    compiled for it (:data:`_BUILD`, :func:`_compile_build`); this loop is the reference it is
    tested against."""
    return _BUILD[cls](obj)


def _build_loop(cls: type, obj: dict) -> Record:
    """:func:`_build` as a loop over the fields (the reference of :func:`_compile_build`)."""
    owner = cls.__name__
    # not cls(**kwargs): the generated __init__ costs 1-2 us more to store the same slots
    msg = object.__new__(cls)
    w = _WIRE[cls]
    for fname, key, from_wire in w.from_wire:
        try:
            v = obj[key]
        except KeyError:
            make = w.absent.get(fname)
            if make is None:
                raise _missing(cls, fname, key) from None
            v = make()
        _setattr(msg, fname, v if from_wire is None else from_wire(owner, fname, v))
    msg.__post_init__()
    return msg


def _compile_build(cls: type) -> Any:
    """``_build_loop(cls, obj)`` as one function of ``obj``: the same reads in field order
    (a missing field, or an array's wire form, raising the same error), one slot store each
    through its member descriptor, then ``__post_init__``."""
    w = _WIRE[cls]
    ns: dict[str, Any] = {
        "_new": object.__new__,
        "_cls": cls,
        "_missing": _missing,
        "_absent": w.absent,
    }
    lines = ["def build(obj):", "    msg = _new(_cls)", f"    owner = {cls.__name__!r}"]
    for i, (fname, key, from_wire) in enumerate(w.from_wire):
        d = getattr(cls, fname, None)
        ns[f"_s{i}"] = (
            d.__set__
            if type(d).__name__ == "member_descriptor"
            else functools.partial(_setattr_slot, fname)
        )
        lines += ["    try:", f"        v = obj[{key!r}]", "    except KeyError:"]
        if fname in w.absent:
            lines.append(f"        v = _absent[{fname!r}]()")
        else:
            lines.append(f"        raise _missing(_cls, {fname!r}, {key!r}) from None")
        if from_wire is not None:
            ns[f"_w{i}"] = from_wire
            lines.append(f"    v = _w{i}(owner, {fname!r}, v)")
        lines.append(f"    _s{i}(msg, v)")
    lines += ["    msg.__post_init__()", "    return msg"]
    exec(compile("\n".join(lines), f"<build of {cls.__name__}>", "exec"), ns)  # noqa: S102
    return ns["build"]


def _setattr_slot(fname: str, obj: Any, v: Any) -> None:
    _setattr(obj, fname, v)


#: record class -> its compiled :func:`_build`
_BUILD: dict[type, Any] = {cls: _compile_build(cls) for cls in _WIRE}


def decode(payload: bytes, expect: type | tuple[type, ...] | None = None) -> Record:
    """Decode and validate one record.

    Parameters
    ----------
    payload : bytes
        msgpack bytes as produced by :func:`encode`.
    expect : record class, tuple of classes, or None
        If given, a valid record of any other type raises ``MessageError("wrong_type", ...)``.

    Raises
    ------
    MessageError
        with ``reason`` one of the keys in :mod:`railgrip.records`; ``SchemaVersionError`` for
        ``schema_unknown`` and ``schema_version``.

    Measured (one core, idle): 12.1 us for a SensorFrame of 10 x 14 samples, 12.5 us for a
    CreepEstimate of 10 x 18 states, 11.6 us for an AdhesionEstimate with 22 features
    (msgpack's unpack alone takes 2.3 and 3.4 us of that). The compiled checks and build
    (:func:`_compile_build`, ``records._compile_checks``) against the per-field loops, both
    measured in turn at load average ~10: SensorFrame 25 against 34 us, CreepEstimate 25
    against 32 us.
    """
    cls, obj = _open(payload, expect)
    return _build(cls, obj)


class Encoded:
    """A record kept in its wire form: read its header fields, re-encode it with some
    replaced, without building the record and checking its arrays.

    For a relay that passes messages on, such as ``railgrip replay`` re-stamping recorded
    sensor frames (fleet, seq, t0_ns, origin_ns): opening checks what :func:`decode` checks
    of everything but the arrays (msgpack map, schema, ``expect``, every field present but
    an optional one, every non-array field by its spec), with the same reasons and texts;
    the arrays, the shapes and the cross-field rules are carried through unread, for whoever
    decodes the re-encoded payload to validate. Unknown extra keys are kept.

    Measured (one core, a SensorFrame of 10 x 14 samples): opening and ``replace`` of four
    header fields 7.8 us, against 25 us for ``decode``, ``dataclasses.replace`` and
    ``encode`` (35 us before decode and the checks were made cheaper).
    """

    __slots__ = ("cls", "_wire")

    def __init__(self, payload: bytes, expect: type | tuple[type, ...] | None = None):
        cls, obj = _open(payload, expect)
        owner = cls.__name__
        absent = _WIRE[cls].absent
        for fname, key, spec in _WIRE[cls].fields:
            try:
                v = obj[key]
            except KeyError:
                if fname in absent:  # an optional field left off: nothing to check
                    continue
                raise _missing(cls, fname, key) from None
            if not spec.is_array:
                spec.check(owner, fname, v)
        #: the record class
        self.cls = cls
        self._wire = obj

    def _spec(self, name: str) -> tuple[str, _Spec]:
        try:
            key, spec = _WIRE[self.cls].by_name[name]
        except KeyError:
            raise TypeError(f"{self.cls.__name__} has no field {name!r}") from None
        if spec.is_array:
            raise TypeError(
                f"{self.cls.__name__}.{name} is an array, which Encoded does not read or "
                "replace: decode the record for it"
            )
        return key, spec

    def __getitem__(self, name: str) -> Any:
        """The value of the non-array field ``name`` (checked when opened)."""
        key = self._spec(name)[0]
        if key not in self._wire:  # an optional field left off the wire
            return _WIRE[self.cls].absent[name]()
        return self._wire[key]

    def replace(self, **changes: Any) -> bytes:
        """The payload with the given non-array fields replaced, each checked by its spec."""
        owner = self.cls.__name__
        d = dict(self._wire)
        for name, v in changes.items():
            key, spec = self._spec(name)
            d[key] = spec.check(owner, name, v)
        return _pack(d)

    def decode(self) -> Record:
        """The record, validated in full as :func:`decode` validates it."""
        return _build(self.cls, self._wire)


def to_jsonable(msg: Record) -> dict[str, Any]:
    """The wire map of a record as plain JSON types: arrays become nested lists (the record's
    own ``to_jsonable``, the one JSON view of the records).

    Used by ``railgrip recording export --json``, the aggregator's history and the golden
    files.
    """
    if type(msg) not in _WIRE:
        raise TypeError(f"to_jsonable() takes a railgrip record, not {type(msg).__name__}")
    return msg.to_jsonable()


@functools.cache
def schema_json(cls: type) -> str:
    """The text of the JSON Schema (draft 2020-12) of a record type, ``schemas/<Type>.json``."""
    if cls not in _WIRE:
        raise TypeError(f"schema_json() takes a railgrip record class, not {cls!r}")
    path = SCHEMAS_DIR / f"{cls.__name__}.json"
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SchemaVersionError(
            "schema_unknown",
            f"schema file {path} is missing: railgrip reads its schemas from the repository's "
            "schemas/ directory; run from a source checkout (pip install -e .)",
        ) from None


#: the vocabulary each enum of the schemas must list, by the field spec's choices
_VOCABULARIES = {"class": ADHESION_CLASSES, "kind": ALERT_KINDS}


def schema_problems(cls: type) -> list[str]:
    """Where ``schemas/<Type>.json`` and the record definition of ``cls`` disagree (empty
    when they agree): the keys and their order, each property's type, enum, dtype and shape
    against the field's spec, and the vocabularies of :mod:`railgrip.records`."""
    schema = json.loads(schema_json(cls))
    name = cls.__name__
    out = []

    def want(what: str, got: Any, expected: Any) -> None:
        if got != expected:
            out.append(f"{name}: {what} is {got!r}, the record says {expected!r}")

    want("$schema", schema.get("$schema"), "https://json-schema.org/draft/2020-12/schema")
    want("$id", schema.get("$id"), cls.SCHEMA)
    want("type", schema.get("type"), "object")
    fields = _WIRE[cls].fields
    wire_keys = ["schema", *(key for _, key, _ in fields)]
    absent = _WIRE[cls].absent
    required = ["schema", *(key for fname, key, _ in fields if fname not in absent)]
    want("required", schema.get("required"), required)
    props = schema.get("properties", {})
    want("properties", list(props), wire_keys)
    want("properties.schema.const", props.get("schema", {}).get("const"), cls.SCHEMA)
    for fname, key, spec in fields:
        prop = props.get(key, {})
        where = f"properties.{key}"
        if not prop.get("description"):
            out.append(f"{name}: {where} has no description (field {fname})")
        if spec.is_array:
            want(f"{where}.$ref", prop.get("$ref"), "#/$defs/ndarray")
            sub = prop.get("properties", {})
            want(f"{where} dtype", sub.get("dtype", {}).get("const"), spec.dtype)
            items = sub.get("shape", {}).get("prefixItems", [])
            want(f"{where} shape rank", len(items), 1 if spec.cols is None else 2)
            if spec.cols == COLS_BY_RECORD and len(items) == 2:  # the record's check fixes it
                want(f"{where} shape[1]", items[1], {"type": "integer", "minimum": 1})
            elif spec.cols is not None and len(items) == 2:
                want(f"{where} shape[1]", items[1].get("const"), spec.cols)
        elif isinstance(spec, (_Str, _Id)):
            want(f"{where}.type", prop.get("type"), "string")
            choices = getattr(spec, "choices", None)
            if choices:
                want(f"{where}.enum", prop.get("enum"), list(choices))
                if key in _VOCABULARIES:
                    want(f"{where}.enum", prop.get("enum"), list(_VOCABULARIES[key]))
        elif isinstance(spec, _Int):
            want(f"{where}.type", prop.get("type"), "integer")
            if spec.choices:
                want(f"{where}.enum", prop.get("enum"), list(spec.choices))
        elif isinstance(spec, _Float):
            want(
                f"{where}.type", prop.get("type"), ["number", "null"] if spec.optional else "number"
            )
    return out
