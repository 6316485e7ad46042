"""The records (railgrip/records.py), their codec (railgrip/io/codec.py), the JSON schemas and
the key layout."""

from __future__ import annotations

import dataclasses
import json
from concurrent.futures import ThreadPoolExecutor

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from railgrip import records
from railgrip.errors import MessageError, SchemaVersionError
from railgrip.io import codec, keys
from railgrip.io.codec import (
    Encoded,
    decode,
    encode,
    schema_json,
    schema_problems,
    to_jsonable,
)
from railgrip.records import (
    ADHESION_CLASSES,
    RECORD_TYPES,
    AdhesionEstimate,
    Alert,
    CreepEstimate,
    NetworkSegment,
    SensorFrame,
    ServiceStats,
    TrackChunk,
    TruthFrame,
)

N = 10


def header(**over):
    d = dict(
        fleet="demo",
        train="t1",
        seq=3,
        t0_ns=1_000_000_000,
        rate_hz=100.0,
        route="r1",
        direction=-1,
        chainage_m=np.linspace(500.0, 495.5, N),
        speed_mps=np.full(N, 45.0),
        origin_ns=1_700_000_000_123_456_789,
    )
    d.update(over)
    return d


def sensor(**over):
    rng = np.random.default_rng(1)
    d = header(y=rng.normal(size=(N, 14)), vehicle="mk3")
    d.update(over)
    return SensorFrame(**d)


def examples() -> list:
    rng = np.random.default_rng(7)
    return [
        sensor(),
        TruthFrame(
            **header(),
            chainage_true_m=np.linspace(500.2, 495.7, N),
            force_y_N=rng.normal(0, 5e3, (N, 4)),
            moment_z_Nm=rng.normal(0, 1e3, (N, 4)),
            level=np.tile(np.array([0, 1, 2, 3], dtype=np.int8), (N, 1)),
            mu=np.full((N, 4), 0.08),
            d_m=rng.normal(0, 1e-3, (N, 4)),
        ),
        CreepEstimate(**header(), x=rng.normal(size=(N, 18)), sensor_seq=3),
        AdhesionEstimate(
            fleet="demo",
            train="t1",
            seq=0,
            route="r1",
            direction=1,
            t_ns=5_000_000_000,
            window_s=2.0,
            from_m=100.0,
            to_m=190.0,
            speed_mps=45.0,
            adhesion_class="low",
            mu_estimate=0.06,
            confidence=0.8,
            features={"z0": 0.91, "pole_freq_hz": 1.7, "f11": None},
            origin_ns=12,
        ),
        TrackChunk.sealed(
            route="r1", x0_m=0.0, dx_m=0.25, d_m=rng.normal(0, 1e-3, 64), source="test"
        ),
        NetworkSegment(
            fleet="demo",
            route="r1",
            segment=4,
            from_m=400.0,
            to_m=500.0,
            adhesion_class="vlow",
            mu_estimate=None,
            confidence=0.5,
            n_passes=3,
            trains=["t1", "t2"],
            last_update_s=12.5,
            seq=9,
        ),
        Alert(
            fleet="demo",
            route="r1",
            seq=1,
            alert_id="r1:3",
            kind="merged",
            severity="vlow",
            from_m=400.0,
            to_m=600.0,
            segments=[4, 5],
            confidence=0.9,
            t_s=33.0,
            wall_ns=1_765_000_000_000_000_000,
            raised_s=21.5,
            raised_wall_ns=1_764_999_988_500_000_000,
            trains=["t1", "t2"],
            n_passes=2,
            last_pass_s=32.9,
            merged_into="r1:1",
        ),
        ServiceStats(
            fleet="demo",
            service="kbf",
            instance="kbf-0",
            seq=2,
            t_ns=1_700_000_000_000_000_000,
            uptime_s=10.5,
            received=100,
            published=99,
            rejected={"bad_shape": 1},
            gaps=0,
            lag_ms=3.5,
            extra={"queue_depth": 0.0},
        ),
    ]


def wire(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def pack(d) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def rejected(payload: bytes, **kw) -> MessageError:
    with pytest.raises(MessageError) as info:
        decode(payload, **kw)
    return info.value


# -- round trips -------------------------------------------------------------------------------


def test_examples_cover_every_type():
    assert {type(x) for x in examples()} == set(RECORD_TYPES.values())
    assert set(RECORD_TYPES) == {
        f"railgrip.{n}"
        for n in (
            "SensorFrame",
            "TruthFrame",
            "CreepEstimate",
            "AdhesionEstimate",
            "TrackChunk",
            "NetworkSegment",
            "Alert",
            "ServiceStats",
        )
    }


@pytest.mark.parametrize("msg", examples(), ids=lambda x: type(x).__name__)
def test_round_trip(msg):
    back = decode(encode(msg), expect=type(msg))
    assert type(back) is type(msg)
    assert back == msg
    for f in dataclasses.fields(msg):
        a, b = getattr(msg, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            assert b.dtype == a.dtype and b.shape == a.shape
            np.testing.assert_array_equal(a, b)
        else:
            assert type(b) is type(a) and b == a
    # Alert/2: alerts with a lifecycle; TrackChunk/3: the route's curvature and cant (2), its
    # version and the chunk's checksum (3); CreepEstimate/2: the sensor set
    version = (
        3 if isinstance(msg, TrackChunk) else 2 if isinstance(msg, Alert | CreepEstimate) else 1
    )
    assert wire(msg)["schema"] == msg.SCHEMA == f"railgrip.{type(msg).__name__}/{version}"


def test_wire_form_of_arrays_and_class_key():
    msg = sensor()
    d = wire(msg)
    assert d["y"]["dtype"] == "<f8" and d["y"]["shape"] == [N, 14]
    assert d["y"]["data"] == np.asarray(msg.y, dtype="<f8").tobytes()
    assert np.frombuffer(d["y"]["data"], "<f8").reshape(N, 14)[2, 5] == msg.y[2, 5]
    est = examples()[3]
    d = wire(est)
    assert d["class"] == "low" and "adhesion_class" not in d
    truth = examples()[1]
    assert wire(truth)["level"]["dtype"] == "<i1"


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 40),
    data=st.data(),
)
def test_sensor_frame_arrays_round_trip(n, data):
    finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
    y = data.draw(hnp.arrays(np.float64, (n, 14), elements=finite))
    ch = data.draw(hnp.arrays(np.float64, (n,), elements=finite))
    msg = SensorFrame(**header(chainage_m=ch, speed_mps=np.zeros(n)), y=y, vehicle="mk3")
    back = decode(encode(msg))
    assert back.n == n
    # bit-exact, including -0.0 and subnormals
    assert back.y.tobytes() == np.ascontiguousarray(y).tobytes()
    assert back.chainage_m.tobytes() == ch.tobytes()


def test_decoded_arrays_are_read_only_and_messages_frozen():
    msg = decode(encode(sensor()))
    with pytest.raises(ValueError):
        msg.y[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.seq = 4
    src = np.zeros((N, 14))
    built = sensor(y=src)
    src[0, 0] = 99.0  # the message took a copy
    assert built.y[0, 0] == 0.0 and not built.y.flags.writeable


def test_construction_normalises_types():
    msg = sensor(
        seq=np.int64(5), rate_hz=100, chainage_m=list(range(N)), speed_mps=np.ones(N, "f4")
    )
    assert type(msg.seq) is int and msg.seq == 5
    assert type(msg.rate_hz) is float and msg.rate_hz == 100.0
    assert msg.chainage_m.dtype == np.float64 and msg.chainage_m[9] == 9.0
    assert msg.speed_mps.dtype == np.float64
    truth = examples()[1]
    t2 = dataclasses.replace(truth, level=np.zeros((N, 4), dtype=np.int64))
    assert t2.level.dtype == np.int8


def test_unknown_fields_are_ignored():
    d = wire(sensor())
    d["future_field"] = {"anything": [1, 2]}
    assert decode(pack(d)) == sensor()


def test_expect_accepts_a_tuple():
    payload = encode(sensor())
    assert isinstance(decode(payload, expect=(TruthFrame, SensorFrame)), SensorFrame)


def test_equality_compares_arrays():
    a = sensor()
    y = a.y.copy()
    y[3, 3] += 1e-12
    assert a == sensor()
    assert a != dataclasses.replace(a, y=y)
    assert a != examples()[2]


def test_to_jsonable_is_json_and_matches_wire():
    for msg in examples():
        j = to_jsonable(msg)
        text = json.dumps(j, allow_nan=False)
        w = wire(msg)
        assert set(json.loads(text)) == set(w)
    j = to_jsonable(sensor())
    assert j["y"][2][5] == sensor().y[2, 5]
    assert to_jsonable(examples()[3])["class"] == "low"


# -- rejections: every reason, with its detail text ---------------------------------------------


def test_malformed():
    assert rejected(b"\xc1").reason == "malformed"
    err = rejected(encode(sensor()) + b"\x00")
    assert err.reason == "malformed" and "ExtraData" in str(err)
    err = rejected(pack([1, 2, 3]))
    assert str(err) == "malformed: payload is a msgpack list, expected a map"
    assert rejected(b"").reason == "malformed"


def test_schema_missing_unknown_version():
    d = wire(sensor())
    del d["schema"]
    assert str(rejected(pack(d))) == "missing_field: message has no 'schema' field"
    d["schema"] = "railgrip.Banana/1"
    err = rejected(pack(d))
    assert isinstance(err, SchemaVersionError) and err.reason == "schema_unknown"
    assert "'railgrip.Banana/1' is not a railgrip message type" in str(err)
    d["schema"] = "railgrip.SensorFrame/2"
    err = rejected(pack(d))
    assert isinstance(err, SchemaVersionError) and err.reason == "schema_version"
    assert "this build reads 'railgrip.SensorFrame/1' only" in str(err)
    d["schema"] = 17
    assert str(rejected(pack(d))) == "bad_type: schema is int (17), expected str"


def test_wrong_type():
    err = rejected(encode(sensor()), expect=TruthFrame)
    assert str(err) == "wrong_type: got a railgrip.SensorFrame/1 message, expected TruthFrame"
    err = rejected(encode(sensor()), expect=(TruthFrame, CreepEstimate))
    assert str(err).endswith("expected TruthFrame or CreepEstimate")


def test_missing_field():
    d = wire(sensor())
    del d["y"]
    assert str(rejected(pack(d))) == "missing_field: SensorFrame.y is missing"
    d = wire(examples()[3])
    del d["class"]
    assert str(rejected(pack(d))) == (
        "missing_field: AdhesionEstimate.adhesion_class (wire key 'class') is missing"
    )


def test_bad_shape_names_field_and_n():
    d = wire(sensor())
    y = np.zeros((N, 13))
    d["y"] = {"dtype": "<f8", "shape": [N, 13], "data": y.tobytes()}
    assert str(rejected(pack(d))) == (
        "bad_shape: SensorFrame.y has shape (10, 13), expected (n, 14) "
        "for sensor set 'ideal' with n = len(chainage_m) = 10"
    )
    d = wire(sensor())
    d["y"]["data"] = d["y"]["data"][:-8]
    assert str(rejected(pack(d))) == (
        "bad_shape: SensorFrame.y has 1112 data bytes, shape (10, 14) of <f8 needs 1120"
    )
    d = wire(sensor())
    d["speed_mps"] = {"dtype": "<f8", "shape": [9], "data": np.zeros(9).tobytes()}
    assert "SensorFrame.speed_mps has shape (9,), expected (n,)" in str(rejected(pack(d)))
    d = wire(sensor())
    d["chainage_m"] = {"dtype": "<f8", "shape": [0], "data": b""}
    err = rejected(pack(d))
    assert str(err) == "bad_shape: SensorFrame.chainage_m has shape (0,), expected (n,) with n >= 1"


def test_bad_type():
    d = wire(sensor())
    d["seq"] = 3.0
    assert str(rejected(pack(d))) == "bad_type: SensorFrame.seq is float (3.0), expected int"
    d = wire(sensor())
    d["direction"] = True
    assert rejected(pack(d)).reason == "bad_type"
    d = wire(sensor())
    d["y"]["dtype"] = "<f4"
    assert str(rejected(pack(d))) == "bad_type: SensorFrame.y has dtype '<f4', expected '<f8'"
    d = wire(sensor())
    d["y"] = sensor().y.tolist()
    err = rejected(pack(d))
    assert err.reason == "bad_type" and "expected an array map {dtype, shape, data}" in str(err)
    d = wire(sensor())
    del d["y"]["shape"]
    assert "array map lacks 'shape'" in str(rejected(pack(d)))
    d = wire(sensor())
    d["vehicle"] = None
    assert (
        str(rejected(pack(d))) == "bad_type: SensorFrame.vehicle is NoneType (None), expected str"
    )
    d = wire(examples()[5])
    d["trains"] = ["t1", 2]
    assert str(rejected(pack(d))) == "bad_type: NetworkSegment.trains[1] is int (2), expected str"


def test_bad_value():
    cases = [
        (0, "direction", 0, "bad_value: SensorFrame.direction is 0, expected one of (1, -1)"),
        (0, "seq", -1, "bad_value: SensorFrame.seq is -1, expected >= 0"),
        (0, "rate_hz", 0.0, "bad_value: SensorFrame.rate_hz is 0.0, expected >= 1.0"),
        (0, "train", "a/b", "bad_value: SensorFrame.train is 'a/b', expected a non-empty key-safe"),
        (3, "class", "slippy", "bad_value: AdhesionEstimate.adhesion_class is 'slippy', expected"),
        (3, "confidence", 1.5, "bad_value: AdhesionEstimate.confidence is 1.5, expected <= 1.0"),
        (5, "confidence", -0.1, "bad_value: NetworkSegment.confidence is -0.1, expected >= 0.0"),
        (6, "kind", "maybe", "bad_value: Alert.kind is 'maybe', expected one of ('raised'"),
        (
            6,
            "to_m",
            100.0,
            "bad_value: Alert.from_m is 400.0 > to_m 100.0, expected from_m <= to_m",
        ),
        (7, "rejected", {"x": -1}, "bad_value: ServiceStats.rejected['x'] is -1, expected 0.."),
        (4, "dx_m", -0.25, "bad_value: TrackChunk.dx_m is -0.25, expected > 0.0"),
        (4, "checksum", "ab12", "bad_value: TrackChunk.checksum is 'ab12', expected 64 lowercase"),
        (4, "version", "A" * 64, "bad_value: TrackChunk.version is 'AAAA"),
    ]
    for idx, key, value, text in cases:
        d = wire(examples()[idx])
        d[key] = value
        err = rejected(pack(d))
        assert err.reason == "bad_value", (key, str(err))
        assert str(err).startswith(text), (key, str(err))
    d = wire(examples()[1])
    level = np.zeros((N, 4), dtype="<i1")
    level[2, 1] = 4
    d["level"]["data"] = level.tobytes()
    assert str(rejected(pack(d))) == "bad_value: TruthFrame.level[2, 1] is 4, expected 0..3"


def test_non_finite():
    d = wire(sensor())
    y = sensor().y.copy()
    y[4, 7] = np.nan
    d["y"]["data"] = y.tobytes()
    assert str(rejected(pack(d))) == (
        "non_finite: SensorFrame.y[4, 7] is nan, expected finite values"
    )
    d = wire(sensor())
    d["rate_hz"] = float("inf")
    assert (
        str(rejected(pack(d))) == "non_finite: SensorFrame.rate_hz is inf, expected a finite float"
    )
    d = wire(examples()[3])
    d["features"] = {"z0": float("nan")}
    assert rejected(pack(d)).reason == "non_finite"
    d = wire(examples()[7])
    d["lag_ms"] = float("-inf")
    assert rejected(pack(d)).reason == "non_finite"


def test_direct_construction_runs_the_same_checks():
    with pytest.raises(MessageError) as info:
        sensor(y=np.zeros((N, 13)))
    assert info.value.reason == "bad_shape" and "expected (n, 14)" in str(info.value)
    with pytest.raises(MessageError) as info:
        sensor(direction=2)
    assert info.value.reason == "bad_value"
    with pytest.raises(MessageError) as info:
        sensor(y=np.full((N, 14), np.inf))
    assert str(info.value) == "non_finite: SensorFrame.y[0, 0] is inf, expected finite values"
    truth = examples()[1]
    with pytest.raises(MessageError) as info:
        dataclasses.replace(truth, level=np.full((N, 4), 0.5))
    assert info.value.reason == "bad_type" and "expected '<i1'" in str(info.value)
    with pytest.raises(MessageError) as info:
        dataclasses.replace(truth, level=np.full((N, 4), 300))
    assert info.value.reason == "bad_value"
    with pytest.raises(MessageError) as info:
        sensor(chainage_m=np.array(["a"] * N))
    assert info.value.reason == "bad_type"


def test_encode_refuses_non_messages():
    with pytest.raises(TypeError):
        encode({"schema": "railgrip.SensorFrame/1"})


def test_finiteness_of_large_finite_values_and_of_mixed_infinities():
    """The finiteness test sums the values first: a sum that overflows (all values finite)
    must still pass, and +inf with -inf (a NaN sum, and a numpy 'invalid' warning, which is
    an error under this pytest configuration) must be found, at its index."""
    big = np.full(N, 1.7e308)  # the sum overflows to inf
    msg = sensor(chainage_m=big, speed_mps=-big, y=np.full((N, 14), 1.7e308))
    assert decode(encode(msg)) == msg
    speed = np.zeros(N)
    speed[[4, 6]] = np.inf, -np.inf
    with pytest.raises(MessageError) as info:
        sensor(speed_mps=speed)
    assert str(info.value) == "non_finite: SensorFrame.speed_mps[4] is inf, expected finite values"
    d = wire(sensor())
    y = np.zeros((N, 14))
    y[9, 13] = -np.inf
    d["y"]["data"] = y.tobytes()
    assert str(rejected(pack(d))) == (
        "non_finite: SensorFrame.y[9, 13] is -inf, expected finite values"
    )


def test_encode_from_several_threads_gives_the_same_bytes():
    # encode keeps one msgpack Packer per thread
    msgs = examples()
    want = [encode(x) for x in msgs]
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda i: encode(msgs[i % len(msgs)]), range(400)))
    assert got == [want[i % len(msgs)] for i in range(400)]


# -- Encoded: re-stamping a payload without decoding its arrays -------------------------------


@pytest.mark.parametrize("msg", examples(), ids=lambda x: type(x).__name__)
def test_encoded_replace_nothing_gives_the_same_bytes(msg):
    enc = Encoded(encode(msg), expect=type(msg))
    assert enc.cls is type(msg)
    assert enc.replace() == encode(msg)
    assert enc.decode() == msg


def test_encoded_restamps_the_header_fields():
    msg = sensor()
    enc = Encoded(encode(msg))
    assert enc["seq"] == 3 and enc["fleet"] == "demo" and enc["origin_ns"] == msg.origin_ns
    out = enc.replace(fleet="other", seq=17, t0_ns=5, origin_ns=1_800_000_000_000_000_000)
    assert decode(out, expect=SensorFrame) == dataclasses.replace(
        msg, fleet="other", seq=17, t0_ns=5, origin_ns=1_800_000_000_000_000_000
    )
    assert enc.replace(origin_ns=9) == encode(dataclasses.replace(msg, origin_ns=9))
    est = examples()[3]
    assert Encoded(encode(est))["adhesion_class"] == "low"  # field names, not wire keys
    assert decode(Encoded(encode(est)).replace(adhesion_class="vlow")).adhesion_class == "vlow"
    d = wire(msg)
    d["future_field"] = [1, 2]
    assert msgpack.unpackb(Encoded(pack(d)).replace(seq=4))["future_field"] == [1, 2]


def test_encoded_checks_the_header_as_decode_does():
    def refused(payload, **kw) -> str:
        with pytest.raises(MessageError) as info:
            Encoded(payload, **kw)
        assert str(info.value) == str(rejected(payload, **kw))  # same reason, same text
        return str(info.value)

    assert refused(b"\xc1").startswith("malformed: payload is not one msgpack map")
    assert refused(pack([1])) == "malformed: payload is a msgpack list, expected a map"
    assert refused(encode(sensor()), expect=TruthFrame).startswith("wrong_type: got a rail")
    d = wire(sensor())
    d["schema"] = "railgrip.SensorFrame/2"
    assert refused(pack(d)).startswith("schema_version: schema 'railgrip.SensorFrame/2'")
    d = wire(sensor())
    del d["y"]  # an array: present, though unread
    assert refused(pack(d)) == "missing_field: SensorFrame.y is missing"
    for key, value, text in [
        ("seq", -1, "bad_value: SensorFrame.seq is -1, expected >= 0"),
        ("train", "a b", "bad_value: SensorFrame.train is 'a b', expected a non-empty"),
        ("t0_ns", 1.0, "bad_type: SensorFrame.t0_ns is float (1.0), expected int"),
        ("rate_hz", float("nan"), "non_finite: SensorFrame.rate_hz is nan, expected a finite"),
    ]:
        d = wire(sensor())
        d[key] = value
        assert refused(pack(d)).startswith(text)


def test_encoded_leaves_the_arrays_to_the_consumer():
    d = wire(sensor())
    y = sensor().y.copy()
    y[0, 1] = np.nan
    d["y"]["data"] = y.tobytes()
    d["speed_mps"]["shape"] = [N - 1]  # wrong shape and byte count
    out = Encoded(pack(d)).replace(origin_ns=1)
    with pytest.raises(MessageError) as info:
        decode(out)
    assert info.value.reason == "bad_shape" and "SensorFrame.speed_mps" in str(info.value)


def test_encoded_replace_checks_the_new_values_and_names():
    enc = Encoded(encode(sensor()))
    with pytest.raises(MessageError) as info:
        enc.replace(seq=-2)
    assert str(info.value) == "bad_value: SensorFrame.seq is -2, expected >= 0"
    with pytest.raises(MessageError) as info:
        enc.replace(fleet="a/b")
    assert info.value.reason == "bad_value"
    with pytest.raises(TypeError, match="SensorFrame has no field 'sequence'"):
        enc.replace(sequence=1)
    with pytest.raises(TypeError, match="SensorFrame.y is an array"):
        enc.replace(y=np.zeros((N, 14)))
    with pytest.raises(TypeError, match="SensorFrame.chainage_m is an array"):
        enc["chainage_m"]


# -- schemas -------------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", list(RECORD_TYPES.values()), ids=lambda c: c.__name__)
def test_schema_file_matches_dataclass(cls):
    schema = json.loads(schema_json(cls))
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["$id"] == cls.SCHEMA
    assert schema["type"] == "object"
    wire_keys = ["schema"] + [key for _, key, _ in cls._FIELDS]
    # a field a wire map may lack (added to its type later, spec.absent) is not required
    required = ["schema"] + [key for _, key, spec in cls._FIELDS if spec.absent is None]
    assert schema["required"] == required
    assert list(schema["properties"]) == wire_keys
    assert schema["properties"]["schema"]["const"] == cls.SCHEMA
    for fname, key, spec in cls._FIELDS:
        prop = schema["properties"][key]
        assert prop.get("description"), f"{cls.__name__}.{fname} has no description"
        if spec.is_array:
            assert prop["$ref"] == "#/$defs/ndarray"
            assert prop["properties"]["dtype"]["const"] == spec.dtype
            items = prop["properties"]["shape"]["prefixItems"]
            assert len(items) == (1 if spec.cols is None else 2)
            if spec.cols == records.COLS_BY_RECORD:
                assert items[1] == {"type": "integer", "minimum": 1}
            elif spec.cols is not None:
                assert items[1]["const"] == spec.cols
        elif isinstance(spec, records._Str) and spec.choices:
            assert prop["enum"] == list(spec.choices)
        elif isinstance(spec, records._Int):
            assert prop["type"] == "integer"
        elif isinstance(spec, records._Float):
            assert prop["type"] == (["number", "null"] if spec.optional else "number")
    if "class" in schema["properties"]:
        assert schema["properties"]["class"]["enum"] == list(ADHESION_CLASSES)


@pytest.mark.parametrize("cls", list(RECORD_TYPES.values()), ids=lambda c: c.__name__)
def test_schema_problems_none_for_the_shipped_schemas(cls):
    assert schema_problems(cls) == []


def test_schema_problems_names_each_disagreement(monkeypatch):
    schema = json.loads(schema_json(AdhesionEstimate))
    schema["properties"]["class"]["enum"] = ["good", "low", "vlow"]
    schema["properties"]["seq"]["type"] = "number"
    del schema["properties"]["speed_mps"]["description"]
    text = json.dumps(schema)
    monkeypatch.setattr(codec, "schema_json", lambda cls: text)
    problems = schema_problems(AdhesionEstimate)
    assert len(problems) == 4, problems  # the enum twice: the spec's choices and the vocabulary
    assert sum("properties.class.enum" in p for p in problems) == 2
    assert any("properties.seq.type is 'number'" in p for p in problems)
    assert any("properties.speed_mps has no description" in p for p in problems)


def test_schema_files_are_exactly_the_types():
    names = {p.stem for p in codec.SCHEMAS_DIR.glob("*.json")}
    assert names == {c.__name__ for c in RECORD_TYPES.values()}


# -- keys ----------------------------------------------------------------------------------------


def test_key_builders():
    assert keys.sensors_key("demo", "t1") == "railgrip/demo/train/t1/sensors"
    assert keys.truth_key("demo", "t1") == "railgrip/demo/train/t1/truth"
    assert keys.creep_key("demo", "t1") == "railgrip/demo/train/t1/creep"
    assert keys.adhesion_key("demo", "t1") == "railgrip/demo/train/t1/adhesion"
    assert keys.track_key("demo", "r1") == "railgrip/demo/track/r1"
    assert keys.network_key("demo", "r1", 7) == "railgrip/demo/network/r1/7"
    assert keys.network_key("demo", "r1", "*") == "railgrip/demo/network/r1/*"
    assert keys.alert_key("demo", "r1") == "railgrip/demo/alert/r1"
    assert keys.liveliness_key("demo", "kbf", "0") == "railgrip/demo/service/kbf/0"
    assert keys.stats_key("demo", "kbf", "0") == "railgrip/demo/stats/kbf/0"
    assert keys.sensors_key("demo", "*") == "railgrip/demo/train/*/sensors"
    for bad in ("", "a/b", "x y", "a*", "$x"):
        with pytest.raises(MessageError) as info:
            keys.sensors_key("demo", bad)
        assert info.value.reason == "bad_key"
    with pytest.raises(MessageError):
        keys.network_key("demo", "r1", -1)


def test_parse_train_key():
    assert keys.parse_train_key("railgrip/demo/train/t1/creep") == ("demo", "t1", "creep")
    assert keys.parse_train_key(keys.sensors_key("f", "x.y-z")).train == "x.y-z"
    for bad in (
        "railgrip/demo/train/t1",
        "railgrip/demo/train/t1/sensors/extra",
        "railgrip/demo/track/t1/sensors",
        "other/demo/train/t1/sensors",
        "railgrip/demo/train/*/sensors",
        "railgrip/demo/train/t1/speed",
    ):
        with pytest.raises(MessageError) as info:
            keys.parse_train_key(bad)
        assert info.value.reason == "bad_key", bad


def test_message_type_for_key_and_truth():
    assert keys.message_type_for_key("railgrip/d/train/t1/sensors") is SensorFrame
    assert keys.message_type_for_key("railgrip/d/train/t1/truth") is TruthFrame
    assert keys.message_type_for_key("railgrip/d/network/r1/3") is NetworkSegment
    assert keys.message_type_for_key("railgrip/d/track/r1") is TrackChunk
    assert keys.message_type_for_key("railgrip/d/stats/kbf/0") is ServiceStats
    assert keys.message_type_for_key("railgrip/d/alert/r1") is Alert
    assert keys.message_type_for_key("railgrip/d/service/kbf/0") is None
    assert keys.message_type_for_key("elsewhere/x") is None
    assert keys.is_truth_key("railgrip/d/train/t1/truth")
    assert not keys.is_truth_key("railgrip/d/train/t1/sensors")
