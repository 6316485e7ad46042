"""The railgrip records: every message on the bus, in a recording and between the stages.

Each record is a frozen dataclass below, validated once in ``__post_init__``, and this module
is the one owner of the vocabularies they use (:data:`LEVELS`, :data:`ADHESION_CLASSES`,
:data:`ALERT_KINDS`). It imports numpy and nothing of the I/O: the numerics take and return
these records, and :mod:`railgrip.io.codec` turns them into msgpack bytes and back
(``schemas/<Type>.json`` is the JSON Schema of that wire form, checked against the field
specs here).

Each record carries a ``SCHEMA`` class variable, ``"railgrip.<Type>/<version>"``, which also
travels on the wire as the map key ``schema``. A field travels under its own name, except
``adhesion_class``, which travels as ``class`` (:data:`WIRE_KEYS`).

Validation
----------
Constructing a record directly and decoding one from bytes run the same checks (the codec
fills the slots from the wire map, then runs ``__post_init__``). A failure raises
:class:`railgrip.errors.MessageError` whose ``reason`` is a short counter key and whose text
names the field and the problem:

===============  ==========================================================================
reason           meaning
===============  ==========================================================================
malformed        not msgpack, not a map, or trailing bytes after the map (codec)
too_large        a payload above ``codec.MAX_PAYLOAD_BYTES``, refused unread (codec)
schema_unknown   ``schema`` names no railgrip record type (:class:`SchemaVersionError`)
schema_version   a known type at a version this build does not read (:class:`SchemaVersionError`)
wrong_type       a valid record of a type the caller did not ``expect`` (codec)
missing_field    a field is absent from the wire map (codec)
bad_type         a field has the wrong type (e.g. a float seq, an array of the wrong dtype)
bad_shape        an array has the wrong shape, or its byte count does not match its shape
bad_value        out of range: direction not +-1, negative seq, unknown class, ...
non_finite       NaN or inf in any float field or array
===============  ==========================================================================

Direct construction is friendlier than decoding: array fields accept any numeric array-like
(converted to the field's dtype and copied; integer fields refuse floats), numpy scalars are
turned into Python ``int``/``float``, and ``int`` is accepted for float fields. In the
records arrays are read-only numpy arrays of the dtype each field states: ``"<f8"``
(float64), ``"<i8"`` (int64) or ``"<i1"`` (int8).

Identifiers that become key-expression chunks (``fleet``, ``train``, ``route``, ``service``,
``instance``) are 1 to :data:`ID_MAX_LEN` characters of ``A-Z a-z 0-9 _ . : + -``
(:data:`ID_RE`, the one rule the key builders of :mod:`railgrip.io.keys` apply too).

Bounds (what a message may size)
--------------------------------
Every size a message can state is bounded, so that no message makes its receiver allocate
more than its own bytes suggest: integers fit a signed 64-bit word (``bad_value`` above
:data:`INT_MAX`); a train stream's ``rate_hz`` lies in :data:`RATE_HZ_RANGE` and its frame
holds at most :data:`MAX_FRAME_SAMPLES` samples; a TrackChunk at most
:data:`MAX_TRACK_SAMPLES`; strings at most :data:`MAX_TEXT_LEN` characters, maps and lists
at most :data:`MAX_ITEMS` entries (``bad_shape`` beyond); the codec refuses a payload above
``codec.MAX_PAYLOAD_BYTES`` before unpacking it (``too_large``).
"""

from __future__ import annotations

import abc
import hashlib
import math
import operator
import re
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from railgrip.errors import MessageError
from railgrip.sensorsets import DEFAULT_SENSORS, SENSOR_SETS

__all__ = [
    "ADHESION_CLASSES",
    "ALERT_KINDS",
    "BY_SCHEMA",
    "CLASSIFIER_CLASSES",
    "ID_RE",
    "ID_MAX_LEN",
    "ID_RULE",
    "INT_MAX",
    "LEVELS",
    "LEVEL_CLASS",
    "LOW_CLASSES",
    "MAX_FRAME_SAMPLES",
    "MAX_ITEMS",
    "MAX_TEXT_LEN",
    "MAX_TRACK_SAMPLES",
    "MAX_WINDOW_S",
    "RATE_HZ_RANGE",
    "RECORD_TYPES",
    "UNKNOWN",
    "WIRE_KEYS",
    "track_checksum",
    "AdhesionEstimate",
    "Alert",
    "CreepEstimate",
    "NetworkSegment",
    "Record",
    "SensorFrame",
    "ServiceStats",
    "TrackChunk",
    "TruthFrame",
]

# ---------------------------------------------------------------------------------------------
# Vocabularies: the one definition of each, imported everywhere else
# ---------------------------------------------------------------------------------------------

#: true adhesion levels, in the order of Ward et al. (2012) Table 1 (the Polach parameter sets
#: of :data:`railgrip.physics.params.POLACH`); ``TruthFrame.level`` holds indices into this tuple
LEVELS: tuple[str, ...] = ("dry", "wet", "low", "vlow")
#: the classes a classifier tells apart from the creep-force features
CLASSIFIER_CLASSES: tuple[str, ...] = ("good", "low", "vlow")
#: the class of an estimate or a segment without enough excitation or data to classify
UNKNOWN = "unknown"
#: adhesion classes reported by the estimator and the network picture (wire key ``class``)
ADHESION_CLASSES: tuple[str, ...] = (*CLASSIFIER_CLASSES, UNKNOWN)
#: the classes that mean low adhesion: what raises an alert, what a scored patch is
LOW_CLASSES: tuple[str, ...] = ("low", "vlow")
#: the class each true level falls in: the classes the physics can separate in normal running
#: (dry and wet both give creep forces below saturation; docs/MODEL.md "Interpretation")
LEVEL_CLASS: dict[str, str] = dict(zip(LEVELS, ("good", "good", "low", "vlow"), strict=True))
#: ``Alert.kind`` values, the events of an alert's life: raised once, updated while its region
#: grows, shrinks, changes severity or another train passes, and ended once, either cleared
#: (the region recovered) or merged (its region joined another alert's, ``Alert.merged_into``)
ALERT_KINDS: tuple[str, ...] = ("raised", "updated", "cleared", "merged")
#: each adhesion class and each level in words, for people (tables, pictures, the live view)
CLASS_WORDS: dict[str, str] = dict(
    zip(ADHESION_CLASSES, ("good", "low", "very low", "not yet known"), strict=True)
)
LEVEL_WORDS: dict[str, str] = dict(zip(LEVELS, ("dry", "wet", "low", "very low"), strict=True))

#: longest id [characters]: a route id with an alert number (``<route>:<n>``) fits twice over
ID_MAX_LEN = 128
#: a key-safe id (the chunks of a key expression): zenoh's wildcards and separators (``/ * $
#: ? #``), its verbatim chunks (``@``), the command lines' separators (``, =``), whitespace and
#: everything outside ASCII are left out
ID_RE = re.compile(rf"[A-Za-z0-9_.:+-]{{1,{ID_MAX_LEN}}}")
ID_RULE = f"a non-empty key-safe id (at most {ID_MAX_LEN} of A-Z a-z 0-9 _ . : + -)"
#: the largest integer a field holds: a signed 64-bit word (msgpack and every consumer read it)
INT_MAX = 2**63 - 1
#: sample rates a train stream may declare [Hz] (SensorFrame, TruthFrame, CreepEstimate).
#: ASSUMPTION: on-board inertial units sample at 1-500 Hz (the paper's 100 Hz; the filter is
#: measured at 200 and 500 Hz, docs/NOTES.md); beyond, a stream sizes the estimator's
#: windows (samples per second of window) past what a train needs
RATE_HZ_RANGE = (1.0, 500.0)
#: most samples in one frame of a train stream (10 s at 100 Hz; the fleet sends 10)
MAX_FRAME_SAMPLES = 1000
#: most samples in one TrackChunk (250 km at 0.25 m; the track store sends 2 km chunks)
MAX_TRACK_SAMPLES = 1_000_000
#: longest string field [characters] (ids have their own, shorter bound)
MAX_TEXT_LEN = 1024
#: longest window an AdhesionEstimate may state [s] (the estimator's is 5 s)
MAX_WINDOW_S = 600.0
#: most entries of a map or list field (features, counters, trains, segments, slides)
MAX_ITEMS = 4096


def _fail(reason: str, detail: str) -> MessageError:
    return MessageError(reason, detail)


def _describe(v: Any) -> str:
    text = repr(v)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(v).__name__} ({text})"


def _check_items(owner: str, name: str, v: Any) -> None:
    if len(v) > MAX_ITEMS:
        raise _fail("bad_shape", f"{owner}.{name} has {len(v)} entries, expected <= {MAX_ITEMS}")


# ---------------------------------------------------------------------------------------------
# Field specifications: one small object per field kind, each with check(owner, name, value)
# returning the normalised value or raising MessageError. The dataclasses list them in field
# metadata; __post_init__ runs them in field order, then the class's cross-field checks.
# ---------------------------------------------------------------------------------------------


class _Spec(abc.ABC):
    """How one field is checked and normalised (one subclass per kind of field)."""

    __slots__ = ()
    is_array = False
    #: for a field added to a record type after its version was first written: what a wire
    #: map without the field decodes to (a callable making it), so older recordings still
    #: read; a record with the field at that value leaves it off the wire (and so writes the
    #: bytes it wrote before the field existed); None for a field every map carries
    absent: Callable[[], Any] | None = None

    @abc.abstractmethod
    def check(self, owner: str, name: str, v: Any) -> Any:
        """The normalised value of field ``owner.name``, or raise MessageError."""


class _Id(_Spec):
    __slots__ = ()

    def check(self, owner, name, v):
        if type(v) is not str:
            raise _fail("bad_type", f"{owner}.{name} is {_describe(v)}, expected str")
        if ID_RE.fullmatch(v) is None:
            raise _fail("bad_value", f"{owner}.{name} is {v!r}, expected {ID_RULE}")
        return v


class _Str(_Spec):
    __slots__ = ("choices",)

    def __init__(self, choices: tuple[str, ...] | None = None):
        self.choices = choices

    def check(self, owner, name, v):
        if type(v) is not str:
            raise _fail("bad_type", f"{owner}.{name} is {_describe(v)}, expected str")
        if len(v) > MAX_TEXT_LEN:
            raise _fail(
                "bad_value", f"{owner}.{name} has {len(v)} characters, expected <= {MAX_TEXT_LEN}"
            )
        if self.choices is not None and v not in self.choices:
            raise _fail("bad_value", f"{owner}.{name} is {v!r}, expected one of {self.choices}")
        return v


def _as_int(owner: str, name: str, v: Any) -> int:
    if type(v) is int:
        return v
    if isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)):
        return int(v)
    raise _fail("bad_type", f"{owner}.{name} is {_describe(v)}, expected int")


class _Int(_Spec):
    __slots__ = ("minimum", "choices")

    def __init__(self, minimum: int | None = 0, choices: tuple[int, ...] | None = None):
        self.minimum = minimum
        self.choices = choices

    def check(self, owner, name, v):
        if type(v) is not int:
            v = _as_int(owner, name, v)
        if self.minimum is not None and v < self.minimum:
            raise _fail("bad_value", f"{owner}.{name} is {v}, expected >= {self.minimum}")
        if v > INT_MAX:
            raise _fail("bad_value", f"{owner}.{name} is {v}, expected <= {INT_MAX}")
        if self.choices is not None and v not in self.choices:
            raise _fail("bad_value", f"{owner}.{name} is {v}, expected one of {self.choices}")
        return v


def _as_float(owner: str, name: str, v: Any) -> float:
    if type(v) is not float:
        if isinstance(v, bool | np.bool_) or not isinstance(
            v, (int, float, np.integer, np.floating)
        ):
            raise _fail("bad_type", f"{owner}.{name} is {_describe(v)}, expected float")
        v = float(v)
    if not math.isfinite(v):
        raise _fail("non_finite", f"{owner}.{name} is {v}, expected a finite float")
    return v


class _Float(_Spec):
    __slots__ = ("lo", "lo_open", "hi", "optional")

    def __init__(
        self,
        lo: float | None = None,
        *,
        lo_open: bool = False,
        hi: float | None = None,
        optional: bool = False,
    ):
        self.lo, self.lo_open, self.hi, self.optional = lo, lo_open, hi, optional

    def check(self, owner, name, v):
        if type(v) is not float or not math.isfinite(v):
            if v is None and self.optional:
                return None
            v = _as_float(owner, name, v)
        lo = self.lo
        if lo is not None and (v <= lo if self.lo_open else v < lo):
            op = ">" if self.lo_open else ">="
            raise _fail("bad_value", f"{owner}.{name} is {v}, expected {op} {lo}")
        if self.hi is not None and v > self.hi:
            raise _fail("bad_value", f"{owner}.{name} is {v}, expected <= {self.hi}")
        return v


class _Bool(_Spec):
    """A switch; ``absent`` the value a wire map without the field decodes to (None: required)."""

    __slots__ = ("absent",)

    def __init__(self, absent: bool | None = None):
        self.absent = None if absent is None else (lambda: absent)

    def check(self, owner, name, v):
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
        raise _fail("bad_type", f"{owner}.{name} is {_describe(v)}, expected bool")


class _StrList(_Spec):
    __slots__ = ()

    def check(self, owner, name, v):
        if not isinstance(v, (list, tuple)):
            raise _fail("bad_type", f"{owner}.{name} is {_describe(v)}, expected a list of str")
        _check_items(owner, name, v)
        for i, s in enumerate(v):
            if type(s) is not str:
                raise _fail("bad_type", f"{owner}.{name}[{i}] is {_describe(s)}, expected str")
            if len(s) > MAX_TEXT_LEN:
                raise _fail(
                    "bad_value",
                    f"{owner}.{name}[{i}] has {len(s)} characters, expected <= {MAX_TEXT_LEN}",
                )
        return list(v)


class _IntList(_Spec):
    __slots__ = ()

    def check(self, owner, name, v):
        if not isinstance(v, (list, tuple)):
            raise _fail("bad_type", f"{owner}.{name} is {_describe(v)}, expected a list of int")
        _check_items(owner, name, v)
        out = [_as_int(owner, f"{name}[{i}]", s) for i, s in enumerate(v)]
        for i, s in enumerate(out):
            if not 0 <= s <= INT_MAX:
                raise _fail("bad_value", f"{owner}.{name}[{i}] is {s}, expected 0..{INT_MAX}")
        return out


class _Dict(_Spec):
    """``dict[str, float]`` (optionally with None values) or ``dict[str, int]`` (counts >= 0)."""

    __slots__ = ("values", "allow_none")

    def __init__(self, values: str, allow_none: bool = False):
        self.values, self.allow_none = values, allow_none

    def check(self, owner, name, v):
        if type(v) is not dict:
            raise _fail("bad_type", f"{owner}.{name} is {_describe(v)}, expected a map")
        _check_items(owner, name, v)
        out = {}
        floats = self.values == "float"
        for k, x in v.items():
            if type(k) is not str:
                raise _fail("bad_type", f"{owner}.{name} has key {_describe(k)}, expected str")
            if len(k) > MAX_TEXT_LEN:
                raise _fail(
                    "bad_value",
                    f"{owner}.{name} has a key of {len(k)} characters, expected <= {MAX_TEXT_LEN}",
                )
            if floats and type(x) is float and math.isfinite(x):
                out[k] = x  # the common case, without building the field text below
            elif x is None and self.allow_none:
                out[k] = None
            elif floats:
                out[k] = _as_float(owner, f"{name}[{k!r}]", x)
            else:
                x = _as_int(owner, f"{name}[{k!r}]", x)
                if not 0 <= x <= INT_MAX:
                    raise _fail("bad_value", f"{owner}.{name}[{k!r}] is {x}, expected 0..{INT_MAX}")
                out[k] = x
        return out


#: ``_Array.cols`` of an (n, k) array whose k the record's own check fixes (from another field)
COLS_BY_RECORD = -1


class _Array(_Spec):
    """A numeric array of a fixed dtype; ``cols`` None for (n,), an int for (n, cols).

    ``lo``/``hi`` bound the values. The shape against ``n`` is checked by the class (cross-field).
    """

    __slots__ = ("dtype", "np_dtype", "itemsize", "cols", "lo", "hi", "floating")
    is_array = True

    def __init__(self, dtype: str, cols: int | None = None, lo=None, hi=None):
        self.dtype = dtype
        self.np_dtype = np.dtype(dtype)
        self.itemsize = self.np_dtype.itemsize
        self.cols = cols
        self.lo, self.hi = lo, hi
        self.floating = self.np_dtype.kind == "f"

    def pattern(self) -> str:
        if self.cols == COLS_BY_RECORD:
            return "(n, k)"
        return "(n,)" if self.cols is None else f"(n, {self.cols})"

    def check(self, owner, name, v):
        npd = self.np_dtype
        if type(v) is np.ndarray and v.dtype == npd and not v.flags.writeable:
            a = v  # already ours (decoded from the wire, or taken from another message)
        else:
            arr = v if isinstance(v, np.ndarray) else _asarray(owner, name, v)
            kind = arr.dtype.kind
            if kind not in ("fiu" if self.floating else "iu"):
                raise _fail(
                    "bad_type",
                    f"{owner}.{name} has dtype {arr.dtype.str!r}, expected {self.dtype!r}",
                )
            if not self.floating and arr.size:
                info = np.iinfo(npd)
                if arr.min() < info.min or arr.max() > info.max:
                    raise _fail(
                        "bad_value",
                        f"{owner}.{name} has values outside {info.min}..{info.max} of {self.dtype}",
                    )
            a = np.array(arr, dtype=npd, order="C", copy=True)
            a.setflags(write=False)
        if self.floating and not _all_finite(a):
            idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
            raise _fail(
                "non_finite", f"{owner}.{name}{list(idx)} is {a[idx]}, expected finite values"
            )
        if self.lo is not None or self.hi is not None:
            bad = np.zeros(a.shape, dtype=bool)
            if self.lo is not None:
                bad |= a < self.lo
            if self.hi is not None:
                bad |= a > self.hi
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                lo = "-inf" if self.lo is None else self.lo
                hi = "inf" if self.hi is None else self.hi
                rng = f"{lo}..{hi}"
                raise _fail("bad_value", f"{owner}.{name}{list(idx)} is {a[idx]}, expected {rng}")
        return a


#: up to this many values (1-D), Python's float sum over ``tolist()`` is the cheapest
#: finiteness test; beyond ~40 the elementwise test is cheaper (``np.add.reduce`` is never
#: cheaper for these sizes: 0.9 us, and it warns on overflow and on inf - inf)
_SUM_MAX = 32


def _all_finite(a: np.ndarray) -> bool:
    """Whether every value of the float array ``a`` is finite (no NaN, no +-inf).

    A sum of floats is finite unless a term is NaN or +-inf (they propagate) or the sum
    overflows; so a finite sum proves every value finite, and only a non-finite one (a bad
    value, or values near 1e308) needs the elementwise test. Measured (one core): 0.35 us for
    10 values, 0.8 us for 140 (``count_nonzero`` of ``np.isfinite``), against 1.3 and 1.4 us
    for ``np.isfinite(a).all()``.
    """
    if a.ndim == 1 and a.size <= _SUM_MAX and math.isfinite(sum(a.tolist())):
        return True
    return np.count_nonzero(np.isfinite(a)) == a.size


def _asarray(owner: str, name: str, v: Any) -> np.ndarray:
    try:
        return np.asarray(v)
    except (TypeError, ValueError) as exc:
        raise _fail("bad_type", f"{owner}.{name} is not an array ({exc})") from None


def _spec(s: _Spec, **kw) -> Any:
    return field(metadata={"spec": s}, **kw)


# ---------------------------------------------------------------------------------------------
# Base class, registry
# ---------------------------------------------------------------------------------------------

#: schema name without version ("railgrip.SensorFrame") -> class
RECORD_TYPES: dict[str, type] = {}
BY_SCHEMA: dict[str, type] = {}  # full schema ("railgrip.SensorFrame/1") -> class
#: an older version of a record type this build still reads ("railgrip.CreepEstimate/1") ->
#: (class, the values of the fields that version lacks): its wire map is read as the current
#: version's with those fields added (:func:`upgrade`)
OLDER_SCHEMAS: dict[str, tuple[type, dict[str, Any]]] = {}
#: the fields that travel under another name than their own (the schemas' property names)
WIRE_KEYS = {"adhesion_class": "class"}
#: sets a slot of a frozen record (normalising in __post_init__, filling in the codec's decode)
_setattr = object.__setattr__


class _Record:
    """Behaviour shared by every record: validation, array-aware equality."""

    __slots__ = ()
    SCHEMA: ClassVar[str]
    #: older versions this build reads: full schema name -> {field: value} of the fields that
    #: version did not have (registered in OLDER_SCHEMAS)
    READS_OLDER: ClassVar[dict[str, dict[str, Any]]] = {}
    #: (field name, wire key, spec), in field order; set by _register
    _FIELDS: ClassVar[tuple[tuple[str, str, _Spec], ...]]
    #: field name -> (wire key, spec); set by _register
    _BY_NAME: ClassVar[dict[str, tuple[str, _Spec]]]
    #: a getter of the field values in field order
    _VALUES: ClassVar[Callable[[Any], tuple]]
    #: (field name, its spec's bound check method), in field order
    _CHECKS: ClassVar[tuple[tuple[str, Callable[[str, str, Any], Any]], ...]]
    #: (field name, cols, spec) of the array fields sized by n other than _N_FIELD
    _SIZED: ClassVar[tuple[tuple[str, int | None, _Array], ...]]
    #: the 1-D array field whose length is n for the per-sample arrays (None: no arrays)
    _N_FIELD: ClassVar[str | None] = None
    #: 1-D array fields of n samples that may instead be empty (nothing to say), shape (0,)
    _MAY_BE_EMPTY: ClassVar[tuple[str, ...]] = ()
    #: the most samples (the length of _N_FIELD) a record of the type holds
    _MAX_N: ClassVar[int] = MAX_FRAME_SAMPLES

    def __post_init__(self) -> None:
        """The one validation of a record, for direct construction and decode alike: each
        field, in field order, checked by its spec (the normalised value stored in its place),
        then the shapes and the cross-field rules.

        Each registered type runs this as a function compiled for it (:func:`_compile_checks`:
        the same checks in the same order, the common case of each spec inline); this loop is
        the reference it is tested against.
        """
        owner = type(self).__name__
        for (fname, check), v in zip(self._CHECKS, self._VALUES(self), strict=True):
            nv = check(owner, fname, v)
            if nv is not v:
                _setattr(self, fname, nv)
        if self._N_FIELD is not None:
            self._check_shapes(owner)
        self._check(owner)

    def _check_shapes(self, owner: str) -> None:
        nf = self._N_FIELD
        ref = getattr(self, nf).shape
        if len(ref) != 1 or ref[0] < 1:
            raise _fail("bad_shape", f"{owner}.{nf} has shape {ref}, expected (n,) with n >= 1")
        n = ref[0]
        if n > self._MAX_N:
            raise _fail(
                "bad_shape", f"{owner}.{nf} has {n} samples, expected at most {self._MAX_N}"
            )
        for fname in self._MAY_BE_EMPTY:
            shape = getattr(self, fname).shape
            if shape not in ((n,), (0,)):
                raise _fail(
                    "bad_shape",
                    f"{owner}.{fname} has shape {shape}, expected (n,) with n = len({nf}) = "
                    f"{n}, or (0,) for none",
                )
        for fname, cols, spec in self._SIZED:
            shape = getattr(self, fname).shape
            if shape != ((n,) if cols is None else (n, cols)):
                raise _fail(
                    "bad_shape",
                    f"{owner}.{fname} has shape {shape}, expected {spec.pattern()} "
                    f"with n = len({nf}) = {n}",
                )

    def _check(self, owner: str) -> None:
        """Cross-field checks beyond shapes; overridden where a type has them."""

    def to_jsonable(self) -> dict[str, Any]:
        """The record's JSON view: its wire map (``schema``, then each field under its wire
        key, :data:`WIRE_KEYS`) in plain JSON types, arrays as nested lists; what
        :func:`railgrip.io.codec.to_jsonable` gives, for code that does not load the codec."""
        d: dict[str, Any] = {"schema": self.SCHEMA}
        for (_, key, spec), v in zip(self._FIELDS, self._VALUES(self), strict=True):
            if spec.absent is not None and v == spec.absent():
                continue  # an optional field at its absent value is not on the wire
            if spec.is_array:
                v = v.tolist()
            elif isinstance(v, dict):
                v = dict(v)
            elif isinstance(v, list):
                v = list(v)
            d[key] = v
        return d

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for fname, _, spec in self._FIELDS:
            a, b = getattr(self, fname), getattr(other, fname)
            if spec.is_array:
                if a.shape != b.shape or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # holds arrays, lists and dicts


#: the maker of the inline expression of each spec class that defines ``check``
#: (:func:`_inline`)
_INLINE: dict[type, Callable[[Any, str, str, dict[str, Any]], str | None]] = {}


def _inline(spec: _Spec, v: str, tag: str, ns: dict[str, Any]) -> str | None:
    """A Python expression over the variable ``v`` that is true only where ``spec.check``
    would return ``v`` itself without raising (a valid value needing no normalisation), the
    names it uses put in ``ns`` under ``tag``; None where the spec is always called. An
    expression that is false sends the value to ``spec.check``, which normalises it or raises
    its error, so the compiled checks and the loop of ``_Record.__post_init__`` agree on
    every value."""
    owner = next(c for c in type(spec).__mro__ if "check" in c.__dict__)
    make = _INLINE.get(owner)
    return None if make is None else make(spec, v, tag, ns)


def _inline_id(spec: _Id, v: str, tag: str, ns: dict[str, Any]) -> str:
    ns[f"{tag}m"] = ID_RE.fullmatch
    return f"type({v}) is str and {tag}m({v}) is not None"


def _inline_str(spec: _Str, v: str, tag: str, ns: dict[str, Any]) -> str:
    expr = f"type({v}) is str and len({v}) <= {MAX_TEXT_LEN}"
    if spec.choices is not None:
        ns[f"{tag}c"] = frozenset(spec.choices)
        expr += f" and {v} in {tag}c"
    return expr


def _inline_int(spec: _Int, v: str, tag: str, ns: dict[str, Any]) -> str:
    expr = f"type({v}) is int and {v} <= {INT_MAX}"
    if spec.minimum is not None:
        expr += f" and {v} >= {int(spec.minimum)}"
    if spec.choices is not None:
        ns[f"{tag}c"] = frozenset(spec.choices)
        expr += f" and {v} in {tag}c"
    return expr


def _inline_float(spec: _Float, v: str, tag: str, ns: dict[str, Any]) -> str:
    ns["_isfinite"] = math.isfinite
    expr = f"type({v}) is float and _isfinite({v})"
    if spec.lo is not None:
        ns[f"{tag}lo"] = spec.lo
        expr += f" and {v} {'>' if spec.lo_open else '>='} {tag}lo"
    if spec.hi is not None:
        ns[f"{tag}hi"] = spec.hi
        expr += f" and {v} <= {tag}hi"
    return f"{v} is None or ({expr})" if spec.optional else expr


def _inline_bool(spec: _Bool, v: str, tag: str, ns: dict[str, Any]) -> str:
    return f"type({v}) is bool"


def _inline_array(spec: _Array, v: str, tag: str, ns: dict[str, Any]) -> str | None:
    if not spec.floating or spec.lo is not None or spec.hi is not None:
        return None
    ns["_ndarray"], ns["_all_finite"], ns[f"{tag}d"] = np.ndarray, _all_finite, spec.np_dtype
    return (
        f"type({v}) is _ndarray and {v}.dtype == {tag}d and not {v}.flags.writeable "
        f"and _all_finite({v})"
    )


_INLINE.update(
    {
        _Id: _inline_id,
        _Str: _inline_str,
        _Int: _inline_int,
        _Float: _inline_float,
        _Bool: _inline_bool,
        _Array: _inline_array,
    }
)


def _slot_setter(cls: type, fname: str) -> Callable[[Any, Any], None]:
    """The fastest way to set slot ``fname`` of a frozen record: its member descriptor."""
    d = getattr(cls, fname, None)
    if type(d).__name__ == "member_descriptor":
        return d.__set__
    return lambda obj, v: _setattr(obj, fname, v)


def _compile_checks(cls: type) -> Callable[[Any], None]:
    """``cls.__post_init__`` as one function: for each field in field order, the value kept
    where its spec's inline expression holds (:func:`_inline`), else ``spec.check`` called
    and its value stored; then the shapes and ``_check``. Equivalent to the loop of
    ``_Record.__post_init__`` (the same errors in the same order, the same stored values),
    without a call per field in the common case (a SensorFrame: 8 us against 14 at load
    average ~8, measured in one process)."""
    ns: dict[str, Any] = {}
    lines = ["def __post_init__(self):", f"    owner = {cls.__name__!r}"]
    for i, (fname, _key, spec) in enumerate(cls._FIELDS):
        ns[f"_c{i}"], ns[f"_s{i}"] = spec.check, _slot_setter(cls, fname)
        lines.append(f"    v = self.{fname}")
        expr = _inline(spec, "v", f"_f{i}", ns)
        if expr is None:
            lines += [f"    nv = _c{i}(owner, {fname!r}, v)", "    if nv is not v:"]
            lines.append(f"        _s{i}(self, nv)")
        else:
            lines += [f"    if not ({expr}):", f"        _s{i}(self, _c{i}(owner, {fname!r}, v))"]
    if cls._N_FIELD is not None:
        lines.append("    self._check_shapes(owner)")
    lines.append("    self._check(owner)")
    exec(compile("\n".join(lines), f"<checks of {cls.__name__}>", "exec"), ns)  # noqa: S102
    fn = ns["__post_init__"]
    fn.__doc__ = _Record.__post_init__.__doc__
    fn.__qualname__ = f"{cls.__name__}.__post_init__"
    return fn


def _register(cls: type) -> type:
    cls._FIELDS = tuple(
        (f.name, WIRE_KEYS.get(f.name, f.name), f.metadata["spec"]) for f in fields(cls)
    )
    cls._BY_NAME = {fname: (key, spec) for fname, key, spec in cls._FIELDS}
    cls._VALUES = operator.attrgetter(*(fname for fname, _, _ in cls._FIELDS))
    cls._CHECKS = tuple((fname, spec.check) for fname, _, spec in cls._FIELDS)
    arrays = [(fname, spec) for fname, _, spec in cls._FIELDS if spec.is_array]
    cls._SIZED = tuple(
        (f, s.cols, s)
        for f, s in arrays
        if f != cls._N_FIELD and f not in cls._MAY_BE_EMPTY and s.cols != COLS_BY_RECORD
    )
    name, _, version = cls.SCHEMA.partition("/")
    if name != f"railgrip.{cls.__name__}" or not version.isdigit():
        raise TypeError(f"{cls.__name__}.SCHEMA {cls.SCHEMA!r} is not 'railgrip.<Type>/<int>'")
    RECORD_TYPES[name] = cls
    BY_SCHEMA[cls.SCHEMA] = cls
    for older, fills in cls.READS_OLDER.items():
        o_name, _, o_version = older.partition("/")
        if o_name != name or not o_version.isdigit() or int(o_version) >= int(version):
            raise TypeError(f"{cls.__name__}.READS_OLDER: {older!r} is no older {name}")
        unknown = set(fills) - set(cls._BY_NAME)
        if unknown:
            raise TypeError(f"{cls.__name__}.READS_OLDER[{older!r}]: no fields {unknown}")
        OLDER_SCHEMAS[older] = (cls, dict(fills))
    cls.__post_init__ = _compile_checks(cls)
    return cls


def upgrade(obj: dict[str, Any]) -> type | None:
    """For the wire map ``obj`` of an older version this build reads (:data:`OLDER_SCHEMAS`):
    make it, in place, the current version's map (``schema`` the current one, the fields the
    older version lacks at their stated values) and return its class; None for any other map.
    """
    entry = OLDER_SCHEMAS.get(obj.get("schema")) if type(obj.get("schema")) is str else None
    if entry is None:
        return None
    cls, fills = entry
    obj["schema"] = cls.SCHEMA
    for fname, v in fills.items():
        obj.setdefault(cls._BY_NAME[fname][0], v)
    return cls


_frozen = dataclass(frozen=True, slots=True, kw_only=True, eq=False)


#: the value of a may-be-empty array field with nothing to say (read-only)
_NO_SAMPLES = np.empty(0)
_NO_SAMPLES.setflags(write=False)


def _check_span(msg: Any, owner: str) -> None:
    if msg.from_m > msg.to_m:
        raise _fail(
            "bad_value",
            f"{owner}.from_m is {msg.from_m} > to_m {msg.to_m}, expected from_m <= to_m",
        )


# ---------------------------------------------------------------------------------------------
# Record types
# ---------------------------------------------------------------------------------------------


@_frozen
class _TrainHeader(_Record):
    """Header of a train stream (sensors, truth, creep): identity, timing and position tags.

    n samples per frame (default 10 = 100 ms at 100 Hz, DESIGN.md "Messages and keys").
    """

    fleet: str = _spec(_Id())
    train: str = _spec(_Id())
    #: per-stream sequence number, contiguous from 0
    seq: int = _spec(_Int(0))
    #: time of the first sample [ns] (scenario/stream time)
    t0_ns: int = _spec(_Int(0))
    #: sample rate [Hz], within RATE_HZ_RANGE; sample k is at t0_ns + k * 1e9 / rate_hz
    rate_hz: float = _spec(_Float(RATE_HZ_RANGE[0], hi=RATE_HZ_RANGE[1]))
    route: str = _spec(_Id())
    #: +1 or -1: direction of travel along the route chainage
    direction: int = _spec(_Int(None, choices=(1, -1)))
    #: odometry-tagged chainage of each sample [m], shape (n,), includes the odometry error
    chainage_m: np.ndarray = _spec(_Array("<f8"))
    #: odometry speed of each sample [m/s], shape (n,)
    speed_mps: np.ndarray = _spec(_Array("<f8"))
    #: wall clock when the sensor frame was first published [ns]; 0 when unknown
    origin_ns: int = _spec(_Int(0), default=0)

    _N_FIELD: ClassVar[str | None] = "chainage_m"

    @property
    def n(self) -> int:
        """Number of samples in the frame."""
        return self.chainage_m.shape[0]

    def header(self) -> dict[str, Any]:
        """The header fields but ``seq`` (each stream numbers its own), as keyword arguments
        for the record of the next stage about the same samples."""
        return {name: getattr(self, name) for name in _HEADER_FIELDS}


#: the fields of a train stream's header that a later stage's record carries over
_HEADER_FIELDS = tuple(f.name for f in fields(_TrainHeader) if f.name != "seq")


class _SensorSetName(_Str):
    """The name of a declared sensor set; absent from older recordings (read as ideal)."""

    __slots__ = ()

    def __init__(self):
        super().__init__(tuple(SENSOR_SETS))

    @staticmethod
    def absent() -> str:
        return DEFAULT_SENSORS


@_register
@_frozen
class SensorFrame(_TrainHeader):
    """n samples of the channels of one sensor set (:mod:`railgrip.sensorsets`).

    ``y`` [SI units], shape (n, k), one column per channel of the set ``sensors``, in its
    order: for ``ideal`` (k = 14, the default) yFF, yFF', psiFF, psiFF', yFR, yFR', psiFR,
    psiFR', yBF, yBF', psiBF, psiBF', yV, yV' (Ward et al. 2012 eq. 30: lateral displacement
    [m], yaw [rad] and their rates of the front-bogie wheelsets, bogie and body); for
    ``inertial`` (k = 8) the axle-box and bogie accelerations [m/s^2] and yaw rates [rad/s].
    ``vehicle`` must be the set's vehicle. The two fields select the filter design.
    """

    SCHEMA: ClassVar[str] = "railgrip.SensorFrame/1"
    y: np.ndarray = _spec(_Array("<f8", COLS_BY_RECORD))
    #: vehicle model id, e.g. "mk3"
    vehicle: str = _spec(_Str())
    #: the sensor set of the columns of ``y``; absent from the wire when "ideal"
    sensors: str = _spec(_SensorSetName(), default=DEFAULT_SENSORS)

    def _check(self, owner: str) -> None:
        sset = SENSOR_SETS[self.sensors]
        if self.y.shape != (self.n, sset.n):
            raise _fail(
                "bad_shape",
                f"{owner}.y has shape {self.y.shape}, expected (n, {sset.n}) for sensor set "
                f"{sset.name!r} with n = len(chainage_m) = {self.n}",
            )
        if self.vehicle != sset.vehicle:
            raise _fail(
                "bad_value",
                f"{owner}.vehicle is {self.vehicle!r}, sensor set {sset.name!r} is declared "
                f"for {sset.vehicle!r}",
            )


class _SlideEvents(_Spec):
    """Wheel-slide events: a list of maps ``{axle, t_from_ns, t_to_ns, from_m, to_m}``."""

    __slots__ = ()
    absent = list
    KEYS = ("axle", "t_from_ns", "t_to_ns", "from_m", "to_m")

    def check(self, owner, name, v):
        if not isinstance(v, (list, tuple)):
            raise _fail("bad_type", f"{owner}.{name} is {_describe(v)}, expected a list of maps")
        _check_items(owner, name, v)
        out = []
        for i, e in enumerate(v):
            where = f"{name}[{i}]"
            if type(e) is not dict or set(e) != set(self.KEYS):
                raise _fail(
                    "bad_type",
                    f"{owner}.{where} is {_describe(e)}, expected a map of {', '.join(self.KEYS)}",
                )
            ev = {
                "axle": _as_int(owner, f"{where}.axle", e["axle"]),
                "t_from_ns": _as_int(owner, f"{where}.t_from_ns", e["t_from_ns"]),
                "t_to_ns": _as_int(owner, f"{where}.t_to_ns", e["t_to_ns"]),
                "from_m": _as_float(owner, f"{where}.from_m", e["from_m"]),
                "to_m": _as_float(owner, f"{where}.to_m", e["to_m"]),
            }
            if not 0 <= ev["axle"] <= 3:
                raise _fail("bad_value", f"{owner}.{where}.axle is {ev['axle']}, expected 0..3")
            if not 0 <= ev["t_from_ns"] <= ev["t_to_ns"]:
                raise _fail(
                    "bad_value",
                    f"{owner}.{where}: t_from_ns {ev['t_from_ns']} .. t_to_ns {ev['t_to_ns']}, "
                    "expected 0 <= t_from_ns <= t_to_ns",
                )
            out.append(ev)
        return out


@_register
@_frozen
class TruthFrame(_TrainHeader):
    """What the simulator knows and the estimator must not see, sample for sample.

    Wheelset columns: FF, FR, RF, RR (front bogie front/rear, rear bogie front/rear).
    """

    SCHEMA: ClassVar[str] = "railgrip.TruthFrame/1"
    #: true chainage [m], shape (n,)
    chainage_true_m: np.ndarray = _spec(_Array("<f8"))
    #: combined creep + gravitational lateral force per wheelset [N], shape (n, 4)
    force_y_N: np.ndarray = _spec(_Array("<f8", 4))
    #: yaw moment per wheelset [N m], shape (n, 4)
    moment_z_Nm: np.ndarray = _spec(_Array("<f8", 4))
    #: true adhesion level per wheelset, index into LEVELS, shape (n, 4)
    level: np.ndarray = _spec(_Array("<i1", 4, lo=0, hi=len(LEVELS) - 1))
    #: true friction coefficient per wheelset [-], shape (n, 4), >= 0
    mu: np.ndarray = _spec(_Array("<f8", 4, lo=0.0))
    #: lateral track irregularity seen by each wheelset [m], shape (n, 4)
    d_m: np.ndarray = _spec(_Array("<f8", 4))
    #: wheel slides logged in this frame, as a wheel-slide protection system logs them: the
    #: axle (wheelset column 0..3), stream times of its start and end [ns] and the axle's
    #: true chainage there [m]; logged once the axle has held again for 0.5 s, or with the
    #: stream's last frame (railgrip.physics.sensors.SlideLog); absent from recordings made
    #: before slides were recorded (read as none)
    slides: list[dict[str, Any]] = _spec(_SlideEvents(), default_factory=list)


@_register
@_frozen
class CreepEstimate(_TrainHeader):
    """KBF state estimates for the samples of one sensor frame.

    ``x``, shape (n, 18): the 18 states in the order of Ward et al. 2012 eq. 29; the last four
    are F_FF, F_FR [N] (lateral creep forces) and M_FF, M_FR [N m] (yaw creep moments).
    ``sensors`` is the sensor set of the frame they were estimated from
    (:mod:`railgrip.sensorsets`), on the wire in every version-2 map: the post-processing
    chooses its calibration by it. Version 1 had no ``sensors`` and reads as ``ideal`` (the
    one set there was); a build that reads version 1 only refuses version 2
    (``schema_version``) rather than take an inertial train's estimates for ideal ones.
    """

    SCHEMA: ClassVar[str] = "railgrip.CreepEstimate/2"
    READS_OLDER: ClassVar[dict[str, dict[str, Any]]] = {
        "railgrip.CreepEstimate/1": {"sensors": DEFAULT_SENSORS}
    }
    x: np.ndarray = _spec(_Array("<f8", 18))
    #: seq of the SensorFrame these estimates came from
    sensor_seq: int = _spec(_Int(0))
    #: the sensor set of that frame
    sensors: str = _spec(_Str(tuple(SENSOR_SETS)), default=DEFAULT_SENSORS)

    @classmethod
    def of(cls, frame: SensorFrame, x: Any, seq: int) -> CreepEstimate:
        """The estimates ``x`` (n, 18) of the samples of ``frame``, as number ``seq`` of the
        train's creep stream: the frame's header (identity, times, tags, origin) and its
        sensor set carried over.

        The header and the sensor set of a SensorFrame were checked when it was made (a
        record is frozen; the header fields of both types have the same specs, the sensor
        set the same choices), so they are copied unchecked: ``seq``, ``x`` (its spec, then
        the shapes) and the cross-field rules are checked as construction checks them, with
        the same errors. Measured at load average ~10: 11 us a frame of 10 samples against 24 us
        for the construction checking everything."""
        if type(frame) is not SensorFrame:
            return cls(**frame.header(), seq=seq, x=x, sensor_seq=frame.seq, sensors=frame.sensors)
        msg = _new(cls)
        for put, v in zip(_CE_HEADER_SET, _SF_HEADER_GET(frame), strict=True):
            put(msg, v)
        owner = "CreepEstimate"
        _CE_SET["seq"](msg, _CE_SEQ.check(owner, "seq", seq))
        _CE_SET["x"](msg, _CE_X.check(owner, "x", x))
        _CE_SET["sensor_seq"](msg, frame.seq)
        _CE_SET["sensors"](msg, frame.sensors)
        msg._check_shapes(owner)
        msg._check(owner)
        return msg


_new = object.__new__
#: the header fields of a SensorFrame, read in one call, and their slots in a CreepEstimate
_SF_HEADER_GET = operator.attrgetter(*_HEADER_FIELDS)
_CE_HEADER_SET = tuple(_slot_setter(CreepEstimate, f) for f in _HEADER_FIELDS)
_CE_SET = {f: _slot_setter(CreepEstimate, f) for f in ("seq", "x", "sensor_seq", "sensors")}
_CE_SEQ = CreepEstimate._BY_NAME["seq"][1]
_CE_X = CreepEstimate._BY_NAME["x"][1]


@_register
@_frozen
class AdhesionEstimate(_Record):
    """One train's adhesion estimate over one sliding window (wire key of the class: ``class``)."""

    SCHEMA: ClassVar[str] = "railgrip.AdhesionEstimate/1"
    fleet: str = _spec(_Id())
    train: str = _spec(_Id())
    seq: int = _spec(_Int(0))
    route: str = _spec(_Id())
    direction: int = _spec(_Int(None, choices=(1, -1)))
    #: time of the newest sample in the window [ns]
    t_ns: int = _spec(_Int(0))
    #: window length [s], > 0 and at most MAX_WINDOW_S
    window_s: float = _spec(_Float(0.0, lo_open=True, hi=MAX_WINDOW_S))
    #: chainage span the window covered [m], from_m <= to_m
    from_m: float = _spec(_Float())
    to_m: float = _spec(_Float())
    #: mean speed over the window [m/s]
    speed_mps: float = _spec(_Float())
    adhesion_class: str = _spec(_Str(ADHESION_CLASSES))
    #: estimated friction coefficient [-], >= 0, or None
    mu_estimate: float | None = _spec(_Float(0.0, optional=True))
    #: [0, 1]
    confidence: float = _spec(_Float(0.0, hi=1.0))
    #: e.g. z0, pole_freq_hz, pole_damping, f11, f22, sync_offset_m; values may be None
    features: dict[str, float | None] = _spec(_Dict("float", allow_none=True))
    origin_ns: int = _spec(_Int(0), default=0)
    #: False while the train runs below the estimator's minimum speed (standing at a station,
    #: starting or stopping) and until its windows have filled again: the window says nothing
    #: about adhesion (class "unknown", confidence 0, no mu) and is no evidence for the
    #: picture. Absent from the wire when True (recordings without it read as True)
    estimating: bool = _spec(_Bool(absent=True), default=True)

    def _check(self, owner: str) -> None:
        _check_span(self, owner)
        if not self.estimating and (
            self.adhesion_class != UNKNOWN or self.confidence != 0.0 or self.mu_estimate is not None
        ):
            raise _fail(
                "bad_value",
                f"{owner}: a window that is not estimating has class {UNKNOWN!r}, confidence 0 "
                f"and no mu, got {self.adhesion_class!r}, {self.confidence}, {self.mu_estimate}",
            )


@_register
@_frozen
class TrackChunk(_Record):
    """Lateral irregularity d(x) of a route over a chainage range: d_m[k] at x0_m + k * dx_m,
    with the route's curvature and cant on the same grid (railgrip.physics.track.Track), the
    route's version in the store and the chunk's own checksum.

    Version 3 adds ``version`` and ``checksum`` (version 2 added ``curvature_per_m`` and
    ``cant_m``, both empty for a straight and level stretch); a chunk is a live reply of the
    track store, never recorded, so earlier versions are not read. ``checksum`` is
    :func:`track_checksum` of the chunk's route, grid and samples: a receiver recomputes it
    (:meth:`content_checksum`) and refuses a chunk where the two differ.
    """

    SCHEMA: ClassVar[str] = "railgrip.TrackChunk/3"
    route: str = _spec(_Id())
    #: chainage of the first sample [m]
    x0_m: float = _spec(_Float())
    #: sample spacing [m], > 0
    dx_m: float = _spec(_Float(0.0, lo_open=True))
    #: irregularity [m], shape (n,), n >= 1
    d_m: np.ndarray = _spec(_Array("<f8"))
    #: where the profile came from (e.g. "scenario:<file>#<seed>", "survey")
    source: str = _spec(_Str())
    #: the route's version in the store: :func:`track_checksum` of the whole route as the
    #: store loaded it (64 lowercase hex digits); it changes when the route's data change
    version: str = _spec(_Str())
    #: :func:`track_checksum` of this chunk (64 lowercase hex digits)
    checksum: str = _spec(_Str())
    #: horizontal curvature [1/m], positive where the track turns left looking towards
    #: increasing chainage, shape (n,) like d_m, or (0,) where the stretch is straight
    curvature_per_m: np.ndarray = _spec(_Array("<f8"), default_factory=lambda: _NO_SAMPLES)
    #: cant [m] (the right rail's height over the left), shape (n,), or (0,) where level
    cant_m: np.ndarray = _spec(_Array("<f8"), default_factory=lambda: _NO_SAMPLES)

    _N_FIELD: ClassVar[str | None] = "d_m"
    _MAY_BE_EMPTY: ClassVar[tuple[str, ...]] = ("curvature_per_m", "cant_m")
    _MAX_N: ClassVar[int] = MAX_TRACK_SAMPLES

    def _check(self, owner: str) -> None:
        for name in ("version", "checksum"):
            v = getattr(self, name)
            if _SHA256_RE.fullmatch(v) is None:
                raise _fail(
                    "bad_value", f"{owner}.{name} is {v[:70]!r}, expected 64 lowercase hex digits"
                )

    @classmethod
    def sealed(cls, *, version: str | None = None, **fields: Any) -> TrackChunk:
        """A chunk of ``fields`` (all but ``version`` and ``checksum``) with its checksum
        computed; ``version`` defaults to that checksum (a chunk that is its route's whole
        data)."""
        digest = track_checksum(
            fields["route"],
            fields["x0_m"],
            fields["dx_m"],
            fields["d_m"],
            fields.get("curvature_per_m"),
            fields.get("cant_m"),
        )
        return cls(version=digest if version is None else version, checksum=digest, **fields)

    def content_checksum(self) -> str:
        """:func:`track_checksum` of this chunk's route, grid and samples (what ``checksum``
        must be)."""
        return track_checksum(
            self.route, self.x0_m, self.dx_m, self.d_m, self.curvature_per_m, self.cant_m
        )


_SHA256_RE = re.compile(r"[0-9a-f]{64}")


def track_checksum(
    route: str,
    x0_m: float,
    dx_m: float,
    d_m: np.ndarray,
    curvature_per_m: np.ndarray | None = None,
    cant_m: np.ndarray | None = None,
) -> str:
    """SHA-256 (hex) of a stretch of track: the route, the grid (x0_m, dx_m, exactly) and the
    samples of d, curvature and cant as little-endian float64, each after its length (None
    and an empty array are the same: none). The one checksum of track data: a track file's
    per-route digest, the store's route version and a TrackChunk's ``checksum``."""
    h = hashlib.sha256(f"railgrip.track\n{route}\n{float(x0_m)!r}\n{float(dx_m)!r}\n".encode())
    for a in (d_m, curvature_per_m, cant_m):
        b = np.ascontiguousarray(() if a is None else a, dtype="<f8")
        h.update(b.size.to_bytes(8, "little"))
        h.update(b.tobytes())
    return h.hexdigest()


@_register
@_frozen
class NetworkSegment(_Record):
    """The fused adhesion picture of one route segment (put on change, and queryable)."""

    SCHEMA: ClassVar[str] = "railgrip.NetworkSegment/1"
    fleet: str = _spec(_Id())
    route: str = _spec(_Id())
    segment: int = _spec(_Int(0))
    from_m: float = _spec(_Float())
    to_m: float = _spec(_Float())
    adhesion_class: str = _spec(_Str(ADHESION_CLASSES))
    mu_estimate: float | None = _spec(_Float(0.0, optional=True))
    confidence: float = _spec(_Float(0.0, hi=1.0))
    n_passes: int = _spec(_Int(0))
    trains: list[str] = _spec(_StrList())
    #: stream time of the last update [s]
    last_update_s: float = _spec(_Float())
    seq: int = _spec(_Int(0))

    def _check(self, owner: str) -> None:
        _check_span(self, owner)


@_register
@_frozen
class Alert(_Record):
    """One event in the life of a low-adhesion alert over a region of a route.

    An alert covers one contiguous region of alerting segments (the network picture's rules:
    :mod:`railgrip.fleet.alerts`) and keeps its ``alert_id`` from the ``raised`` event through
    every ``updated`` one to its end, ``cleared`` or ``merged``. Each event carries the state
    of the alert at the event: span, severity, segments, the trains and passes behind it; the
    time since the last pass over the region is ``t - last_pass_s`` at any stream time t.
    """

    SCHEMA: ClassVar[str] = "railgrip.Alert/2"
    fleet: str = _spec(_Id())
    route: str = _spec(_Id())
    #: per-route sequence number, contiguous from 0
    seq: int = _spec(_Int(0))
    #: the alert's id, the same in every event of its life and unique within the picture
    alert_id: str = _spec(_Id())
    kind: str = _spec(_Str(ALERT_KINDS))
    #: "low" or "vlow" (very low): the worst class of the region's segments
    severity: str = _spec(_Str(LOW_CLASSES))
    #: chainage span of the region [m], from the first alerting segment's start to the last's end
    from_m: float = _spec(_Float())
    to_m: float = _spec(_Float())
    #: the NetworkSegment.segment numbers of the region's alerting segments, ascending
    segments: list[int] = _spec(_IntList())
    #: mean confidence [-] of those segments in their current class
    confidence: float = _spec(_Float(0.0, hi=1.0))
    #: stream time of the event [s] (that of the adhesion estimate that caused it)
    t_s: float = _spec(_Float())
    #: wall clock when the event was made [ns]; 0 when unknown
    wall_ns: int = _spec(_Int(0))
    #: stream time [s] and wall clock [ns] of the alert's raised event
    raised_s: float = _spec(_Float())
    raised_wall_ns: int = _spec(_Int(0))
    #: the trains whose passes over the region reported low or very low adhesion
    trains: list[str] = _spec(_StrList())
    #: how many passes (one train's run over the region) reported low or very low, >= 0
    n_passes: int = _spec(_Int(0))
    #: stream time of the newest observation over the region [s]
    last_pass_s: float = _spec(_Float())
    #: the alert_id this alert's region joined (kind "merged"); "" for every other kind
    merged_into: str = _spec(_Str())

    def _check(self, owner: str) -> None:
        _check_span(self, owner)
        if not self.segments:
            raise _fail("bad_value", f"{owner}.segments is empty, expected the region's segments")
        if (self.kind == "merged") != (self.merged_into != ""):
            raise _fail(
                "bad_value",
                f"{owner}.merged_into is {self.merged_into!r} for kind {self.kind!r}: a merged "
                "alert names the alert it joined, any other kind has ''",
            )
        if self.merged_into and ID_RE.fullmatch(self.merged_into) is None:
            raise _fail(
                "bad_value", f"{owner}.merged_into is {self.merged_into!r}, expected {ID_RULE}"
            )


@_register
@_frozen
class ServiceStats(_Record):
    """Counters a service publishes on ``railgrip/<fleet>/stats/<service>/<instance>``."""

    SCHEMA: ClassVar[str] = "railgrip.ServiceStats/1"
    fleet: str = _spec(_Id())
    service: str = _spec(_Id())
    instance: str = _spec(_Id())
    seq: int = _spec(_Int(0))
    #: wall clock [ns]
    t_ns: int = _spec(_Int(0))
    uptime_s: float = _spec(_Float(0.0))
    received: int = _spec(_Int(0))
    published: int = _spec(_Int(0))
    #: rejected messages by MessageError.reason (or another short reason)
    rejected: dict[str, int] = _spec(_Dict("int"), default_factory=dict)
    #: seq gaps seen on the inputs
    gaps: int = _spec(_Int(0), default=0)
    #: input-to-output latency [ms], None when not measured (may be negative under clock skew)
    lag_ms: float | None = _spec(_Float(optional=True), default=None)
    extra: dict[str, float] = _spec(_Dict("float"), default_factory=dict)


#: any railgrip record
Record = (
    SensorFrame
    | TruthFrame
    | CreepEstimate
    | AdhesionEstimate
    | TrackChunk
    | NetworkSegment
    | Alert
    | ServiceStats
)
