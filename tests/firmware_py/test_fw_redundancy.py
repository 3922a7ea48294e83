"""Analytic redundancy (firmware_py/redundancy.py): bands from the noise figures, and
detection of gyro / a_y / steering value faults on synthetic straight and steady-turn
data that obeys the monitor's own physics (rigid rear axle, a_y = v r in steady state,
the linear steady-state steering model)."""
import math

import numpy as np
import pytest

from firmware_py.calibration import load_calibration
from firmware_py.redundancy import AnalyticRedundancy, filtered_sigma, repeat_count

CAL = load_calibration()
T = 0.01
RES = {"YawRate": 1e-4, "AccelLat": 1e-3, "SteerAngle": 1e-4}


def test_filtered_sigma_matches_white_noise_through_the_filter():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(200_000)
    tau = 0.1
    a = T / tau
    y, acc = np.empty_like(x), 0.0
    for i, xi in enumerate(x):
        acc += a * (xi - acc)
        y[i] = acc
    assert y[1000:].std() == pytest.approx(filtered_sigma(1.0, T, tau), rel=0.03)


def test_repeat_probability_of_a_quantised_noisy_sensor():
    sigma, q = 0.005, 1e-4
    rng = np.random.default_rng(2)
    x = np.round(rng.normal(0.0, sigma, 400_000) / q) * q
    p_measured = np.mean(x[1:] == x[:-1])
    assert p_measured == pytest.approx(q / (2 * math.sqrt(math.pi) * sigma), rel=0.1)
    n = repeat_count(sigma, q, 1e-9)
    assert (q / (2 * math.sqrt(math.pi) * sigma)) ** (n - 1) <= 1e-9
    assert (q / (2 * math.sqrt(math.pi) * sigma)) ** (n - 2) > 1e-9


class Drive:
    """Noisy sensor samples of a rigid trike at speed v and yaw rate r (steady state)."""

    def __init__(self, v=14.0, r=0.0, seed=0):
        self.m = AnalyticRedundancy(CAL, T, RES)
        self.rng = np.random.default_rng(seed)
        self.v, self.r = v, r
        self.t = 0.0
        s = CAL.sensors
        self.s = s
        self.gyro_bias = self.ay_bias = self.steer_bias = 0.0
        self.gyro_stuck = None

    def step(self):
        v, r, s, n = self.v, self.r, self.s, self.rng.standard_normal(5)
        b = CAL.vehicle.b_l + CAL.vehicle.b_r
        delta = self.m.steer_ss(r, v, 0.0)
        q = lambda x, k: round(x / RES[k]) * RES[k]
        g = q(r + self.gyro_bias + s.yaw_rate * n[0], "YawRate")
        if self.gyro_stuck is not None:
            g = self.gyro_stuck
        ay = q(v * r + self.ay_bias + s.accel_lat * n[1], "AccelLat")
        d = q(delta + self.steer_bias + s.steer_angle * n[2], "SteerAngle")
        vl = round((v - r * b / 2 + s.wheel_speed * n[3]) / 0.01) * 0.01
        vr = round((v + r * b / 2 + s.wheel_speed * n[4]) / 0.01) * 0.01
        out = self.m.update(self.t, T, True, True, True, g, ay, d, vl, vr, v, 0.0, 0.0, -0.19 * ay / 9.81 * 5, 0.0)
        self.t += T
        return out

    def run(self, seconds):
        return [self.step() for _ in range(int(round(seconds / T)))]


def first(outs, what):
    return next((i * T for i, o in enumerate(outs) if getattr(o, what)), None)


@pytest.mark.parametrize("r", [0.0, 0.2])
def test_no_false_detection_in_steady_driving(r):
    d = Drive(r=r, seed=3)
    outs = d.run(20.0)
    assert not any(o.gyro or o.accel_lat or o.steer or o.imu_inconsistent for o in outs)


@pytest.mark.parametrize("bias", [0.06, 0.1, -0.25])
def test_gyro_bias_found_against_the_rear_wheels(bias):
    d = Drive(seed=4)
    d.run(1.0)
    d.gyro_bias = bias
    outs = d.run(1.0)
    t = first(outs, "gyro")
    # the low-passed residual b (1 - exp(-t/tau)) crosses the band B, then the debounce
    vc, band = CAL.validation, d.m.bands.wheel_yaw
    t_expect = vc.redundancy_filter_time * math.log(abs(bias) / (abs(bias) - band)) + vc.redundancy_debounce_time
    assert t is not None and t <= t_expect + 0.03
    # the residual estimates the bias
    assert np.mean([o.gyro_bias for o in outs[-50:]]) == pytest.approx(bias, abs=0.01)
    assert not any(o.accel_lat for o in outs)                     # attributed to the gyro, not a_y


def test_gyro_drift_found_soon_after_it_crosses_the_band():
    d = Drive(seed=5)
    d.run(1.0)
    outs = []
    for k in range(200):
        d.gyro_bias = 0.05 * k * T
        outs.append(d.step())
    t = first(outs, "gyro")
    t_cross = d.m.detection_band("YawRate", d.v) / 0.05
    assert t is not None and t_cross <= t <= t_cross + 0.3


def test_frozen_gyro_found_in_the_derived_number_of_frames():
    d = Drive(seed=6)
    d.run(0.5)
    d.gyro_stuck = 0.0123
    outs = d.run(0.2)
    n = d.m.bands.repeats["YawRate"]
    assert first(outs, "gyro") == pytest.approx((n - 1) * T, abs=1e-9)


def test_lateral_accelerometer_bias_attributed_to_a_y():
    d = Drive(seed=7)
    d.run(1.0)
    d.ay_bias = 1.0
    outs = d.run(1.0)
    t = first(outs, "accel_lat")
    assert t is not None and t <= 0.1 and not any(o.gyro for o in outs)


@pytest.mark.parametrize("r", [0.0, 0.15])
def test_steering_bias_of_two_degrees_found(r):
    d = Drive(r=r, seed=8)
    d.run(1.0)
    d.steer_bias = math.radians(2.0)
    outs = d.run(1.0)
    t = first(outs, "steer")
    assert t is not None and t <= 0.3 and not any(o.gyro or o.accel_lat for o in outs)


def test_braking_makes_the_wheel_witness_invalid():
    m = AnalyticRedundancy(CAL, T, RES)
    assert not m.wheel_yaw_valid(0.0, 5.0, 0.0)
    assert not m.wheel_yaw_valid(0.05, 0.0, 0.0)          # released, still settling
    assert m.wheel_yaw_valid(0.05 + CAL.validation.wheel_yaw_settle_time, 0.0, 0.0)
    assert not m.wheel_yaw_valid(1.0, 0.0, 0.9)           # inner wheel nearly unloaded
