"""Sensors: DBC resolution, seeded noise of the stated RMS, gravity seen when the body rolls."""
import numpy as np
import pytest

from dbc.codec import load_contract
from plant_sim.params import SensorParams
from plant_sim.sensors import RESOLUTION, SensorModel


def test_resolution_is_the_dbc_scale():
    c = load_contract()
    for name, res in RESOLUTION.items():
        found = [s for spec in c.by_name.values() for s in spec.cantools_message.signals if s.name == name]
        assert found and all(s.scale == res for s in found), name


def _samples(seed, n=4000, roll=0.0, **kw):
    m = SensorModel(SensorParams(**kw), np.random.default_rng(seed))
    return [m.sample(0.01, 0.0, 0.2, 0.0, 3.0, roll, 0.0, 9.81, (13.9, 13.8, 14.0)) for _ in range(n)]


def test_noise_rms_bias_and_quantisation():
    s = _samples(1, steer_bias_sd=0, gyro_bias_sd=0, accel_bias_sd=0)
    yaw = np.array([x["YawRate"] for x in s])
    ay = np.array([x["AccelLat"] for x in s])
    assert yaw.std() == pytest.approx(0.005, rel=0.1) and yaw.mean() == pytest.approx(0.2, abs=5e-4)
    assert ay.std() == pytest.approx(0.05, rel=0.1)
    assert np.allclose(yaw / 1e-4, np.round(yaw / 1e-4), atol=1e-6)     # on the DBC grid
    biased = np.array([x["YawRate"] for x in _samples(1, gyro_bias_sd=0.01, n=500)])
    assert abs(biased.mean() - 0.2) > 1e-4                              # a per-run bias


def test_same_seed_same_samples_different_seed_different():
    assert _samples(7, n=50) == _samples(7, n=50)
    assert _samples(7, n=50) != _samples(8, n=50)


def test_accelerometer_sees_gravity_when_rolled():
    s = _samples(3, n=500, roll=0.1, accel_noise=0.0, accel_bias_sd=0.0)
    assert s[0]["AccelLat"] == pytest.approx(3.0 * np.cos(0.1) + 9.81 * np.sin(0.1), abs=1e-3)
