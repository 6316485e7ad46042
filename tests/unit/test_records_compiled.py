"""The compiled checks of the records against their reference loops: the same errors (reason
and text) and the same stored values for every field given valid, normalisable and bad
values (``records._compile_checks`` against ``_Record.__post_init__``; the codec's compiled
``_build`` against ``_build_loop``; ``CreepEstimate.of`` against construction)."""

from __future__ import annotations

import numpy as np
import pytest

from railgrip import records
from railgrip.errors import MessageError
from railgrip.io import codec
from railgrip.records import INT_MAX, CreepEstimate, SensorFrame
from tests.unit.test_codec import examples, wire

_set = object.__setattr__


def _ro(a) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


#: values every field is tried with: valid and invalid for one kind of field or another
PROBES = [
    None,
    True,
    False,
    np.bool_(True),
    0,
    1,
    -1,
    7,
    INT_MAX,
    INT_MAX + 1,
    np.int64(3),
    0.0,
    1.0,
    -1.0,
    2.5,
    700.0,
    float("nan"),
    float("inf"),
    -float("inf"),
    np.float64(2.0),
    "",
    "t1",
    "bad id!",
    "x" * 129,
    "x" * 2000,
    "good",
    "unknown",
    "ideal",
    "mk3",
    [],
    ["a", "b"],
    [1, 2],
    {},
    {"a": 1.0},
    {"a": None},
    {"a": 1},
]


def _arrays(a: np.ndarray) -> list:
    """Array probes shaped like ``a``: itself, writable and read-only copies, NaN and inf,
    another dtype, another shape, a list."""
    f = a.astype(float) if a.size else np.ones(3)
    nan, inf = f.copy(), f.copy()
    nan.flat[-1], inf.flat[0] = np.nan, np.inf
    out = [a, a.copy(), _ro(f), _ro(nan), _ro(inf), nan, f.astype(np.float32), f.tolist()]
    out += [_ro(f[:-1]), _ro(np.zeros((2, 2, 2))), _ro(a.astype(np.int64)), _ro(-f - 9.0)]
    return out


def _copy(msg):
    new = object.__new__(type(msg))
    for fname, _k, _s in type(msg)._FIELDS:
        _set(new, fname, getattr(msg, fname))
    return new


class _Raised:
    """What a build raised, for _outcome: raised again when asked."""

    _FIELDS = ()

    def __init__(self, exc: MessageError):
        self.exc = exc


def _run(build, cls, obj):
    try:
        return build(cls, dict(obj))
    except MessageError as exc:
        return _Raised(exc)


def _outcome(fn, msg):
    """``("error", reason, text)`` or ``("ok", stored values)`` of ``fn(msg)`` (``msg`` a
    :class:`_Raised`: its error)."""
    if isinstance(msg, _Raised):
        return ("error", msg.exc.reason, str(msg.exc))
    try:
        fn(msg)
    except MessageError as exc:
        return ("error", exc.reason, str(exc))
    got = []
    for fname, _k, _s in type(msg)._FIELDS:
        v = getattr(msg, fname)
        if isinstance(v, np.ndarray):
            got.append(("array", v.dtype.str, v.shape, v.tobytes(), v.flags.writeable))
        else:
            got.append((type(v), repr(v)))
    return ("ok", got)


def _same(msg) -> tuple:
    compiled = _outcome(type(msg).__post_init__, _copy(msg))
    reference = _outcome(records._Record.__post_init__, _copy(msg))
    assert compiled == reference
    return compiled


@pytest.mark.parametrize("example", examples(), ids=lambda m: type(m).__name__)
def test_compiled_checks_agree_with_the_loop_on_every_field(example):
    assert type(example).__post_init__ is not records._Record.__post_init__
    kinds = set()
    for fname, _k, spec in type(example)._FIELDS:
        probes = _arrays(getattr(example, fname)) if spec.is_array else PROBES
        for v in probes:
            msg = _copy(example)
            _set(msg, fname, v)
            kinds.add(_same(msg)[0])
    assert kinds == {"ok", "error"}  # both outcomes reached: the probes test something
    assert _same(_copy(example))[0] == "ok"


def test_compiled_checks_keep_the_errors_of_the_first_bad_field():
    frame = examples()[0]
    msg = _copy(frame)
    _set(msg, "seq", -1)
    _set(msg, "rate_hz", float("nan"))
    assert _same(msg) == (
        "error",
        "bad_value",
        "bad_value: SensorFrame.seq is -1, expected >= 0",
    )


@pytest.mark.parametrize("example", examples(), ids=lambda m: type(m).__name__)
def test_compiled_build_agrees_with_the_loop(example):
    cls = type(example)
    base = wire(example)
    base.pop("schema")
    maps = [dict(base)]
    for key, v in base.items():
        gone = dict(base)
        del gone[key]
        maps.append(gone)
        for bad in (None, 1.5, "x", {"dtype": "<f8"}, {"dtype": "<f4", "shape": [1], "data": b""}):
            maps.append({**base, key: bad})
        if type(v) is dict and "data" in v:
            maps.append({**base, key: {**v, "data": v["data"][:-1]}})
            maps.append({**base, key: {**v, "shape": [-1]}})
    seen = set()
    for m in maps:
        a = _outcome(lambda obj: obj, _run(codec._build, cls, m))
        b = _outcome(lambda obj: obj, _run(codec._build_loop, cls, m))
        assert a == b
        seen.add(a[0])
    assert seen == {"ok", "error"}


def test_creep_estimate_of_agrees_with_construction():
    frame = examples()[0]
    assert type(frame) is SensorFrame
    n = frame.n
    good = np.arange(n * 18, dtype=float).reshape(n, 18)
    nan = good.copy()
    nan[1, 3] = np.nan
    xs = [good, _ro(good), nan, good[:, :17], good[:-1], good.astype(np.int64), good.tolist()]
    xs += [good.astype(np.float32), "x", None]
    seen = set()
    for x in xs:
        for seq in (0, 5, -1, INT_MAX + 1, True, 2.0, np.int64(4)):
            fast = _made(lambda x=x, seq=seq: CreepEstimate.of(frame, x, seq))
            ref = _made(
                lambda x=x, seq=seq: CreepEstimate(
                    **frame.header(), seq=seq, x=x, sensor_seq=frame.seq, sensors=frame.sensors
                )
            )
            assert fast == ref
            seen.add(fast[0])
    assert seen == {"ok", "error"}


def _made(make):
    try:
        msg = make()
    except MessageError as exc:
        return ("error", exc.reason, str(exc))
    return _outcome(lambda m: None, msg)
