"""Analytic redundancy (firmware_py/redundancy.py): bands from the noise figures, and
detection of gyro / a_y / steering value faults on synthetic straight and steady-turn
data that obeys the monitor's own physics (rigid rear axle, a_y = v r in steady state,
the linear steady-state steering model), and on a linear bicycle model with tyre
relaxation and brake pulses in a slalom (the kinematic witnesses W2, W3)."""
import math

import numpy as np
import pytest

from firmware_py.calibration import load_calibration
from firmware_py.redundancy import AnalyticRedundancy, filtered_sigma, kernel_sigma, repeat_count, slip_ratio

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
        delta = self.m.steer_for(r, v, v * r)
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


@pytest.mark.parametrize("bias", [0.08, 0.1, -0.25])
def test_gyro_bias_found_against_the_rear_wheels(bias):
    d = Drive(seed=4)
    d.run(1.0)
    d.gyro_bias = bias
    outs = d.run(1.0)
    t = first(outs, "gyro")
    # the low-passed residual b (1 - exp(-t/tau)) crosses the band B, then the debounce
    vc, band = CAL.validation, d.m.wheel_yaw_band(d.v, 0.0)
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
    # SG7: within 0.3 s of crossing the (widest) detection band; not before the ramp
    # crosses the narrowest witness band (W2, W3 below W1's)
    t_cross = d.m.detection_band("YawRate", d.v) / 0.05
    t_first = min(d.m.sideslip_band_quiet(d.v), d.m.kinematic_band_quiet(d.v)) / 0.05
    assert t is not None and t_first <= t <= t_cross + 0.3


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
    # one witness (W2) judges a_y: out of band, then held 1.5 tau before the verdict
    assert t is not None and t <= 0.3 and not any(o.gyro or o.steer or o.imu_inconsistent for o in outs)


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


# --- the kinematic witnesses (W2 sideslip, W3 front axle) in manoeuvres -------------

def test_kernel_sigma_matches_a_low_passed_difference_quotient():
    rng = np.random.default_rng(11)
    x = rng.standard_normal(200_000)
    a, g0, g1 = T / 0.1, 6.6, -5.6
    s = g0 * x[1:] + g1 * x[:-1]
    y, acc = np.empty_like(s), 0.0
    for i, si in enumerate(s):
        acc += a * (si - acc)
        y[i] = acc
    assert y[1000:].std() == pytest.approx(kernel_sigma(g0, g1, a), rel=0.03)
    assert kernel_sigma(1.0, 0.0, a) == pytest.approx(filtered_sigma(1.0, T, 0.1))


@pytest.mark.parametrize("u", [0.1, 0.5, 0.7, 0.9])
def test_slip_ratio_inverts_the_magic_formula(u):
    C, B = 1.3, 12.0
    alpha = slip_ratio(u, C) * u / (B * C)          # ratio x the linear slip angle F / (B C D), D = 1
    assert math.sin(C * math.atan(B * alpha)) == pytest.approx(u, rel=1e-9)


class Bicycle:
    """The linear bicycle model with relaxation-lagged slip angles and brake moment, the
    physics W2 and W3 assume, integrated at 1 ms and sampled with the calibration's noise."""

    def __init__(self, v=14.0, seed=0, cal=CAL, noise=True):
        self.p, self.v, self.cal, self.noise = cal.vehicle, v, cal, noise
        self.m = AnalyticRedundancy(cal, T, RES)
        self.rng = np.random.default_rng(seed)
        self.beta = self.r = self.af = self.ar = 0.0
        self.t = 0.0
        self.steer = lambda t: 0.0
        self.moment = lambda t: 0.0
        self.gyro_bias = self.ay_bias = self.steer_bias = 0.0

    def _advance(self, h):
        p, v, sig = self.p, self.v, self.cal.validation.tyre_relaxation_length
        d = self.steer(self.t)
        af_kin = d - self.beta - p.l_f * self.r / v
        ar_kin = -self.beta + p.l_r * self.r / v
        self.af += (af_kin - self.af) * v / sig * h
        self.ar += (ar_kin - self.ar) * v / sig * h
        ff, fr = p.C_alpha_f * self.af, p.C_alpha_r * self.ar
        rdot = (p.l_f * ff - p.l_r * fr + self.moment(self.t)) / p.J
        self.beta += ((ff + fr) / (p.m * v) - self.r) * h
        self.r += rdot * h
        self.t += h
        return (ff + fr) / p.m

    def step(self):
        for _ in range(10):
            ay = self._advance(T / 10)
        s, n = self.cal.sensors, self.rng.standard_normal(3) * (1.0 if self.noise else 0.0)
        q = lambda x, k: round(x / RES[k]) * RES[k]
        g = q(self.r + self.gyro_bias + s.yaw_rate * n[0], "YawRate")
        a = q(ay + self.ay_bias + s.accel_lat * n[1], "AccelLat")
        d = q(self.steer(self.t) + self.steer_bias + s.steer_angle * n[2], "SteerAngle")
        ri = -2 * self.p.h * a / (self.p.b_l + self.p.b_r) / self.p.g
        # the rear brakes on (W1 invalid): the kinematic witnesses alone
        return self.m.update(self.t, T, True, True, True, g, a, d, 0.0, 0.0, self.v, 5.0,
                             self.moment(self.t), ri, 0.0)

    def run(self, seconds):
        return [self.step() for _ in range(int(round(seconds / T)))]


def _slalom(b, amp=0.03, freq=0.6, pulses=True):
    """Sine steering of amplitude ``amp`` (rad; 0.03 at 14 m/s: a_y up to ~3 m/s^2) and
    an outer-wheel brake pulse train (2 kN m), as a controller in a manoeuvre does."""
    b.steer = lambda t: amp * math.sin(2 * math.pi * freq * t)
    if pulses:
        b.moment = lambda t: (2000.0 if (t % 0.7) < 0.25 else 0.0) * math.copysign(1.0, -math.sin(2 * math.pi * freq * t))


def _any(outs):
    return any(o.gyro or o.accel_lat or o.steer or o.imu_inconsistent for o in outs)


@pytest.mark.parametrize("v", [8.0, 14.0, 20.0])
def test_no_false_detection_in_a_braked_slalom(v):
    b = Bicycle(v=v, seed=21)
    _slalom(b, amp=0.03 * 14.0 / v)
    assert not _any(b.run(10.0))


@pytest.mark.parametrize("bias", [0.1, -0.1, 0.25])
def test_gyro_bias_mid_manoeuvre_found_by_the_kinematic_witnesses(bias):
    b = Bicycle(seed=22)
    _slalom(b)
    b.run(1.3)
    b.gyro_bias = bias
    outs = b.run(0.6)
    t = first(outs, "gyro")
    assert t is not None and t <= 0.3
    assert not any(o.steer or o.accel_lat for o in outs)


def test_steering_bias_mid_manoeuvre_attributed_to_the_steering_angle():
    # W3 alone judges the steering angle while the front tyre is linear on mu_min (a_y ~ 1.9 here)
    b = Bicycle(seed=23)
    _slalom(b, amp=0.02)
    b.run(1.3)
    b.steer_bias = math.radians(2.0)
    outs = b.run(0.6)
    t = first(outs, "steer")
    assert t is not None and t <= 0.3 and not any(o.gyro or o.accel_lat for o in outs)


def test_lateral_accelerometer_bias_mid_manoeuvre_attributed_to_a_y():
    b = Bicycle(seed=24)
    _slalom(b, amp=0.02)
    b.run(1.3)
    b.ay_bias = 1.0
    outs = b.run(0.6)
    t = first(outs, "accel_lat")
    assert t is not None and t <= 0.3 and not any(o.gyro or o.steer for o in outs)


def test_without_relaxation_in_the_monitor_the_lag_shows():
    """The relaxation term is needed: a monitor that ignores it sees the tyres' lag as a
    yaw-rate error in a fast slalom (the test's physics has sigma = 0.4 m)."""
    b = Bicycle(seed=25, v=8.0, noise=False)
    _slalom(b, amp=0.06, freq=1.2, pulses=False)
    vc = CAL.validation
    cal0 = CAL.replace(validation=type(vc)(**{**vc.__dict__, "tyre_relaxation_length": 0.0}))
    m0 = AnalyticRedundancy(cal0, T, RES)
    worst = worst0 = 0.0
    for _ in range(300):
        b.step()
    for _ in range(300):
        b.step()
        worst = max(worst, abs(b.m._w3.value))
    b2 = Bicycle(seed=25, v=8.0, noise=False)
    b2.m = m0
    _slalom(b2, amp=0.06, freq=1.2, pulses=False)
    for _ in range(600):
        b2.step()
        worst0 = max(worst0, abs(m0._w3.value))
    assert worst0 > 2 * worst


def test_sideslip_witness_replaces_the_old_yaw_vs_accel_check():
    """Turning at 0.5 rad/s with no a_y and a straight steering wheel: the gyro disagrees
    with both kinematic witnesses (the old input_validation check's case)."""
    m = AnalyticRedundancy(CAL, T, RES)
    outs = [m.update(k * T, T, True, True, True, 0.5, 0.0, 0.0, 10.0, 10.0, 10.0, 5.0, 0.0, 0.0, 0.0)
            for k in range(50)]
    assert first(outs, "gyro") is not None and first(outs, "gyro") <= 0.1


def test_a_found_gyro_fault_is_held_while_no_witness_judges():
    """The latch clears after recovery_time of cycles a witness judged clean: cycles with
    every witness paused (here: below the minimum speed) vouch for nothing."""
    d = Drive(seed=31)
    d.run(1.0)
    d.gyro_bias = 0.25
    assert any(o.gyro for o in d.run(0.5))
    d.gyro_bias = 0.0
    m, rec = d.m, CAL.validation.value_fault_recovery_time
    noise = d.rng.standard_normal((int(2 * rec / T), 3)) * 0.01     # fresh samples, not frozen
    outs = [m.update(d.t + i * T, T, False, True, True, n[0], n[1], n[2], 3.0, 3.0, 3.0, 0.0, 0.0, 0.0, 0.0)
            for i, n in enumerate(noise)]
    assert all(o.gyro for o in outs)
    d.t += 2 * rec
    # judged clean again: released after recovery_time
    outs = d.run(rec + 0.3)
    assert outs[-1].gyro is False and first(outs, "gyro") == 0.0


def _locked_outer_wheel(m, ri, seconds=0.5, v=13.9, ay=2.8, moment=-1400.0):
    """Steady turn (left, a_y > 0) with the outer (right) rear wheel locked by the brake:
    the monitor's W2/W3 'judged' flags after ``seconds``."""
    r = ay / v
    delta = m.steer_for(r, v, ay, moment)
    for i in range(int(seconds / T)):
        m.update(i * T, T, True, True, True, r, ay, delta, v + r * 0.525, 0.0, v, 120.0, moment, ri, 1.0,
                 0.0, v)
    return m._judged


def test_carrier_share_follows_the_lateral_load_transfer():
    m = AnalyticRedundancy(CAL, T, RES)
    # right wheel locked (far from the front wheel's speed): the left one carries, s_l = 1/2 + RI/2
    assert m.carrier_share(-0.55, 14.0, 0.0, 14.0) == pytest.approx(0.225)
    assert m.carrier_share(-0.55, 0.0, 14.0, 14.0) == pytest.approx(0.775)
    assert m.carrier_share(0.0, 14.0, 0.0, 14.0) == pytest.approx(0.5)


def test_a_locked_outer_wheel_leaves_no_witness_when_the_inner_one_is_unloaded():
    """The paper law's dlc (13.9 m/s, a_y 2.8, RI -0.55): the outer rear wheel locked, the
    inner one carries the axle's F_yr = (m a_y l_f + M_b)/l ~ 450 N on 22 % of its load:
    on mu_min 0.5 that is beyond the linear range (the old model put half the axle's load
    on it and judged, and so saw the sliding rear as a gyro or steering fault). On a
    straight road (RI 0) the same locked wheel leaves a witness."""
    assert _locked_outer_wheel(AnalyticRedundancy(CAL, T, RES), ri=-0.55)[1:] == (False, False)
    assert _locked_outer_wheel(AnalyticRedundancy(CAL, T, RES), ri=0.0, ay=0.3, moment=-300.0)[1:] == (True, True)


def test_the_sideslip_witness_waits_one_roll_period_after_a_lift():
    """After |RI| > accel_yaw_ri_max (a wheel may be up, the tipped accelerometer sees
    g sin phi) W2 pauses for one period of the body's roll mode (0.43 s), not the 0.2 s
    wheel-yaw settle: an a_y bias present through the lift is judged only after it."""
    class Lifted(Drive):
        ri = 0.95

        def step(self):
            real = self.m.update

            def update(*args):
                a = list(args)
                a[13] = self.ri
                return real(*a)
            self.m.update = update
            try:
                return super().step()
            finally:
                self.m.update = real

    d = Lifted(seed=7)
    d.ay_bias = 1.0
    d.run(1.0)                       # the bias through a long lift: W2 paused
    d.ri = 0.0                       # the wheel is down
    outs = d.run(1.0)
    t = first(outs, "accel_lat")
    settle = max(CAL.validation.wheel_yaw_settle_time, CAL.vehicle.roll_period)
    assert settle == pytest.approx(0.43, abs=0.01)
    assert t is not None and settle - 0.02 <= t <= settle + 0.3
