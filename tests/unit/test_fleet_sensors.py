"""A scenario chooses each train's sensor set: an inertial train is simulated at its MEMS
parts' rate and measured by a MemsStream; the ideal trains' numbers do not move."""

from __future__ import annotations

import numpy as np
import pytest

from railgrip.errors import ConfigError
from railgrip.fleet.scenario import loads
from railgrip.fleet.simulate import simulate_fleet
from railgrip.physics.sensors import ADIS16470_GYRO, MemsSensors, MemsStream
from railgrip.sensorsets import INERTIAL

BASE = """
duration_s = 12
seed = 3
[[route]]
id = "r"
length_m = 1500
[[train]]
id = "a"
route = "r"
speed_mps = 20
"""
SECOND = """
[[train]]
id = "b"
route = "r"
direction = -1
speed_mps = 25
"""


def run(text, chunk_s=20.0):
    sc = loads(text)
    out: dict[str, list] = {}
    for chunk in simulate_fleet(sc, sc.tracks(), chunk_s=chunk_s):
        for c in chunk:
            out.setdefault(c.train.id, []).append(c)
    return {
        k: (np.concatenate([c.measured for c in v]), np.concatenate([c.moment_z_Nm for c in v]))
        for k, v in out.items()
    }


def test_an_inertial_train_beside_ideal_ones():
    alone = run(BASE)
    both = run(BASE + SECOND + 'sensors = "inertial"\n')
    ideal_b = run(BASE + SECOND)
    np.testing.assert_array_equal(both["a"][0], alone["a"][0])  # the ideal train: bit for bit
    np.testing.assert_array_equal(both["a"][1], alone["a"][1])
    assert both["b"][0].shape[1] == INERTIAL.n and ideal_b["b"][0].shape[1] == 14
    # the inertial train's truth: its run at the parts' rate, every fifth sample
    m, ref = both["b"][1], ideal_b["b"][1]
    assert np.abs(m - ref).max() < 1e-6 * np.abs(ref).max()


def test_the_inertial_measurement_does_not_depend_on_the_chunking():
    text = BASE + SECOND + 'sensors = "inertial"\n'
    a, b = run(text, 20.0)["b"][0], run(text, 3.0)["b"][0]
    # the same errors whatever the chunks; at most a rounding of one sample's word differs
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=0, atol=ADIS16470_GYRO.lsb)
    assert np.mean(a == b) > 0.99


def test_a_stream_in_chunks_equals_it_in_one_piece():
    rng = np.random.default_rng(0)
    truth = rng.standard_normal((1000, 8)) * 0.01
    one = MemsStream(MemsSensors(), 100.0, np.random.default_rng(5)).feed(truth)
    s = MemsStream(MemsSensors(), 100.0, np.random.default_rng(5))
    parts = np.concatenate([s.feed(truth[i : i + 250]) for i in range(0, 1000, 250)])
    np.testing.assert_allclose(parts, one, rtol=0, atol=1e-15)
    with pytest.raises(Exception, match="multiple of 5"):
        s.feed(truth[:7])


def test_an_unknown_sensor_set_is_refused():
    with pytest.raises(ConfigError, match="sensors"):
        loads(BASE + 'sensors = "lidar"\n')


def test_the_scenario_gives_every_train_its_set_unless_the_train_says():
    sc = loads('sensors = "inertial"\n' + BASE + SECOND + 'sensors = "ideal"\n')
    assert [(t.id, t.sensors) for t in sc.trains] == [("a", "inertial"), ("b", "ideal")]
    assert [t.sensors for t in loads(BASE + SECOND).trains] == ["ideal", "ideal"]
    with pytest.raises(ConfigError, match=r"<scenario>\.sensors = 'lidar': one of ideal, inert"):
        loads('sensors = "lidar"\n' + BASE)
    with pytest.raises(ConfigError, match=r"\.sensors: expected str, got 1"):
        loads("sensors = 1\n" + BASE)


def test_a_fleet_of_inertial_trains_runs_the_offline_chain_and_says_unknown():
    from railgrip.fleet.offline import offline_run

    sc = loads('sensors = "inertial"\n' + BASE.replace("duration_s = 12", "duration_s = 7"))
    run = offline_run(sc)
    assert run.observations > 0 and set(run.classes) == {"unknown"}
    # every estimating window is unknown for want of the set's calibration, counted
    assert 0 < run.lsq["no_calibration"] <= run.observations
    assert not [s for s in run.picture.segments() if s.adhesion_class != "unknown"]
