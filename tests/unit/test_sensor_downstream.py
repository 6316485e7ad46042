"""The sensor set past the kbf stage: CreepEstimate/2 carries it (version 1 still reads, as
ideal), and the lsq stage classifies a train only with its own set's calibration."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

from railgrip.errors import MessageError, ParameterError, SchemaVersionError
from railgrip.estimation import chain
from railgrip.io.codec import Encoded, decode, encode
from railgrip.io.recording import RecordingReader, check, recover
from railgrip.physics.track import TrackSet, load_tracks
from railgrip.records import UNKNOWN, CreepEstimate, SensorFrame
from railgrip.stages import adhesion, creep

ROOT = Path(__file__).resolve().parents[2]
V1_MCAP = Path(__file__).parent / "golden" / "creep_v1.mcap"
STEP = ROOT / "recordings" / "step_full.mcap"


def estimate(**over) -> CreepEstimate:
    rng = np.random.default_rng(3)
    d = dict(
        fleet="f",
        train="t1",
        seq=4,
        t0_ns=10**9,
        rate_hz=100.0,
        route="r",
        direction=1,
        chainage_m=100.0 + np.arange(5),
        speed_mps=np.full(5, 20.0),
        x=rng.normal(size=(5, 18)),
        sensor_seq=9,
    )
    d.update(over)
    return CreepEstimate(**d)


def wire(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def pack(d) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def test_version_2_carries_the_sensor_set_on_the_wire():
    for sensors in ("ideal", "inertial"):
        m = estimate(sensors=sensors)
        d = wire(m)
        assert d["schema"] == "railgrip.CreepEstimate/2" and d["sensors"] == sensors
        assert decode(encode(m)) == m
    d = wire(estimate())
    del d["sensors"]  # required in version 2
    with pytest.raises(MessageError, match="CreepEstimate.sensors is missing"):
        decode(pack(d))
    d["sensors"] = "lidar"
    with pytest.raises(MessageError) as info:
        decode(pack(d))
    assert info.value.reason == "bad_value"
    d["schema"] = "railgrip.CreepEstimate/3"
    with pytest.raises(SchemaVersionError) as info:
        decode(pack(d))
    assert info.value.reason == "schema_version"
    assert "reads 'railgrip.CreepEstimate/2' and 'railgrip.CreepEstimate/1' only" in str(info.value)


def test_a_version_1_map_reads_as_the_ideal_set():
    m = estimate()
    d = wire(m)
    del d["sensors"]
    d["schema"] = "railgrip.CreepEstimate/1"
    back = decode(pack(d), expect=CreepEstimate)
    assert back == m and back.sensors == "ideal"
    # a relay re-stamping it passes on the current version
    out = msgpack.unpackb(Encoded(pack(d)).replace(seq=5), raw=False)
    assert out["schema"] == "railgrip.CreepEstimate/2" and out["sensors"] == "ideal"
    assert decode(pack(out)) == dataclasses.replace(m, seq=5)


def _raw_v1(path: Path) -> list[dict]:
    """The file's messages as msgpack maps, read without railgrip."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        schemas = {s.name for s in reader.get_summary().schemas.values()}
        assert schemas == {"railgrip.CreepEstimate/1"}
        return [msgpack.unpackb(m.data, raw=False) for _, _, m in reader.iter_messages()]


def test_a_recording_of_version_1_reads_checks_and_recovers(tmp_path):
    raw = _raw_v1(V1_MCAP)
    assert len(raw) == 3 and all("sensors" not in d for d in raw)
    with RecordingReader(V1_MCAP) as r:
        got = [m for _, _, m in r.messages()]
    assert len(got) == 3
    for d, m in zip(raw, got, strict=True):
        assert type(m) is CreepEstimate and m.sensors == "ideal"
        x = np.frombuffer(d["x"]["data"], "<f8").reshape(d["x"]["shape"])
        np.testing.assert_array_equal(m.x, x)
        assert (m.seq, m.sensor_seq, m.train) == (d["seq"], d["sensor_seq"], d["train"])
    assert check(V1_MCAP).ok
    out = tmp_path / "fixed.mcap"
    assert recover(V1_MCAP, out) == 3
    with open(out, "rb") as f:
        reader = make_reader(f)
        assert {s.name for s in reader.get_summary().schemas.values()} == {
            "railgrip.CreepEstimate/2"
        }
        assert all(
            msgpack.unpackb(m.data, raw=False)["schema"] == "railgrip.CreepEstimate/2"
            for _, _, m in reader.iter_messages()
        )
    with RecordingReader(out) as r:
        assert [m for _, _, m in r.messages()] == got


def test_the_creep_estimate_carries_its_frames_sensor_set():
    f = SensorFrame(
        fleet="f",
        train="t1",
        seq=0,
        t0_ns=0,
        rate_hz=100.0,
        route="r",
        direction=1,
        chainage_m=100.0 + np.arange(5),
        speed_mps=np.full(5, 20.0),
        y=np.zeros((5, 8)),
        vehicle="mk3",
        sensors="inertial",
    )
    _, est = creep.step(creep.CreepStage(), f)
    assert est.sensors == "inertial"
    ideal = dataclasses.replace(f, sensors="ideal", y=np.zeros((5, 14)))
    assert CreepEstimate.of(ideal, est.x, 0).sensors == "ideal"


def test_classifier_for_keys_by_set():
    clf = object()
    assert adhesion.classifier_for("ideal", clf) is clf
    u = adhesion.classifier_for("inertial", clf)
    assert isinstance(u, adhesion.Uncalibrated) and u.classify({}, 20.0) == (UNKNOWN, None, 0.0)
    assert adhesion.classifier_for("inertial", None) is None  # AR(2) only: nothing to key
    with pytest.raises(ParameterError, match="unknown sensor set 'lidar'"):
        adhesion.classifier_for("lidar", clf)


@pytest.fixture(scope="module")
def step_estimates() -> list[CreepEstimate]:
    """The first 25 s of recordings/step_full.mcap (dry, then very low from 15 s) through
    the ideal operational filter."""
    stage, out = creep.CreepStage(), []
    with RecordingReader(STEP) as r:
        for _, _, frame in r.messages(include_truth=False):
            stage, est = creep.step(stage, frame)
            out.append(est)
            if len(out) == 250:
                break
    return out


def _run(estimates, sensors_of):
    tracks = TrackSet(load_tracks([STEP.with_suffix(".track.npz")])[0])
    stage = adhesion.AdhesionStage.of(chain.load_classifier("with_track"), tracks)
    answers = []
    for i, est in enumerate(estimates):
        _, a = adhesion.step(stage, dataclasses.replace(est, sensors=sensors_of(i)))
        if a is not None:
            answers.append(a)
    return stage, answers


def test_a_set_without_calibration_says_unknown_counted_and_logged(step_estimates, caplog):
    _, ideal = _run(step_estimates, lambda i: "ideal")
    classes = {a.adhesion_class for a in ideal}
    assert {"good", "vlow"} <= classes  # the ideal set's calibration reads the step
    with caplog.at_level(logging.WARNING, logger="railgrip.stages.adhesion"):
        stage, inertial = _run(step_estimates, lambda i: "inertial")
    assert len(inertial) == len(ideal) > 0
    assert all(a.adhesion_class == UNKNOWN and a.confidence == 0.0 for a in inertial)
    assert all(a.mu_estimate is None for a in inertial)
    # the same windows and features: only the classification is withheld
    for a, b in zip(inertial, ideal, strict=True):
        assert a.features == b.features and (a.from_m, a.to_m) == (b.from_m, b.to_m)
    assert stage.counts[adhesion.NO_CALIBRATION] == sum(a.estimating for a in inertial) > 0
    warned = [r for r in caplog.records if adhesion.NO_CALIBRATION in r.getMessage()]
    assert len(warned) == 1 and "'inertial' has no calibration" in warned[0].getMessage()


def test_a_train_changing_set_gets_a_fresh_estimator(step_estimates):
    half = 120
    stage, answers = _run(step_estimates, lambda i: "ideal" if i < half else "inertial")
    assert stage.counts["sensors_changed"] == 1
    ta = stage.trains[("default", "ref-step")]
    assert ta.sensors == "inertial" and not ta.calibrated
    late = [a for a in answers if a.t_ns > step_estimates[half].t0_ns]
    assert late and all(a.adhesion_class == UNKNOWN for a in late)
    assert stage.counts[adhesion.NO_CALIBRATION] == sum(a.estimating for a in late)


def _recorded(path: Path):
    sensors, truth = [], []
    with RecordingReader(path) as r:
        meta = r.metadata()
        for topic, _, m in r.messages():
            (sensors if topic.endswith("/sensors") else truth).append(m)
    return meta, sensors, truth


def test_simulate_writes_the_inertial_sets_frames(tmp_path, capsys):
    from railgrip.cli import main

    common = ["--level", "vlow", "--duration", "8", "--noise-seed", "5"]
    assert (
        main(["simulate", *common, "--sensors", "inertial", "--out", str(tmp_path / "i.mcap")]) == 0
    )
    assert main(["simulate", *common, "--out", str(tmp_path / "d.mcap")]) == 0
    meta, frames, truth = _recorded(tmp_path / "i.mcap")
    _, _, truth_d = _recorded(tmp_path / "d.mcap")
    assert meta["sensors"] == "inertial"
    assert all(f.sensors == "inertial" and f.y.shape == (f.n, 8) for f in frames)
    # the run at the parts' 500 Hz takes the same 2 ms RK4 steps as at 100 Hz: its truth at
    # every fifth sample is the 100 Hz run's
    for name in ("force_y_N", "moment_z_Nm", "chainage_true_m"):
        a = np.concatenate([getattr(t, name) for t in truth])
        b = np.concatenate([getattr(t, name) for t in truth_d])
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max())
    # and the inertial filter estimates the yaw moment from those frames
    stage, x = creep.CreepStage(), []
    for f in frames:
        stage, est = creep.step(stage, f)
        assert est.sensors == "inertial"
        x.append(est.x)
    m_est = np.concatenate(x)[300:, 16]
    m_true = np.concatenate([t.moment_z_Nm for t in truth])[300:, 0]
    r2 = 1.0 - np.var(m_est - m_true) / np.var(m_true)
    print(f"inertial M_FF R^2 {r2:.3f}")
    assert r2 > 0.8
