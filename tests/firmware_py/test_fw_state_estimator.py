"""LPV Kalman filter on synthetic data from the linear model with known noise."""
import math

import numpy as np
import pytest
from scipy import stats

from firmware_py.bicycle_model import BicycleModel
from firmware_py.calibration import load_calibration
from firmware_py.state_estimator import FilterState, StateEstimator

CAL = load_calibration()
MODEL = BicycleModel(CAL.vehicle)


def synthetic_run(v=13.9, T=0.01, n=3000, seed=0, speed_profile=None):
    """Truth from x[k+1] = Phi x + Gamma [delta, M_z] + w, w from the calibrated force and
    moment densities; sensors with the calibrated RMS noise. Returns (truth, estimates, nis)."""
    rng = np.random.default_rng(seed)
    s, e = CAL.sensors, CAL.estimator
    est = StateEstimator(CAL)
    x = np.zeros(2)
    truth, betas, yaws, nis, states = [], [], [], [], []
    for k in range(n):
        t = k * T
        vk = speed_profile(t) if speed_profile else v
        delta = 0.025 * math.sin(2 * math.pi * 0.4 * t) + 0.01 * math.sin(2 * math.pi * 1.7 * t)
        m_z = -1500.0 * max(0.0, math.sin(2 * math.pi * 0.25 * t))   # brake moment pulses
        hb, hr, D = MODEL.output_row(vk)
        z = (x[1] + rng.normal(0, s.yaw_rate), hb * x[0] + hr * x[1] + D * delta + rng.normal(0, s.accel_lat))
        out = est.step(T, vk, delta + rng.normal(0, s.steer_angle), m_z, z, active=True)
        truth.append(x.copy())
        betas.append(out.beta)
        yaws.append(out.yaw_rate)
        nis.append(out.nis)
        states.append(out.state)
        dm = MODEL.discretize(vk, T)
        Psi = dm.Psi
        gF, gM = Psi[:, 0] / (CAL.vehicle.m * vk), Psi[:, 1] / CAL.vehicle.J
        w = (gF * rng.normal(0, e.lateral_force_noise_density / math.sqrt(T))
             + gM * rng.normal(0, e.yaw_moment_noise_density / math.sqrt(T)))
        x = dm.Phi @ x + dm.Gamma @ np.array([delta, m_z]) + w
    return np.array(truth), np.array(betas), np.array(yaws), np.array(nis), states


def test_converges_and_beta_rms_below_0_3_deg():
    truth, b, r, nis, states = synthetic_run()
    assert states[0] is FilterState.RESET and states[-1] is FilterState.RUNNING
    skip = 100
    beta_rms = math.degrees(np.sqrt(np.mean((b[skip:] - truth[skip:, 0]) ** 2)))
    yaw_rms = np.sqrt(np.mean((r[skip:] - truth[skip:, 1]) ** 2))
    assert beta_rms < 0.3, beta_rms
    assert yaw_rms < 1.2 * CAL.sensors.yaw_rate    # the filter leans on the (accurate) gyro
    assert np.max(np.abs(truth[:, 0])) > math.radians(0.5)  # the test has something to estimate


@pytest.mark.parametrize("seed", [1, 2])
def test_nis_within_chi_square_bounds(seed):
    _, _, _, nis, _ = synthetic_run(seed=seed, n=2000)
    nis = nis[50:]
    n = len(nis)
    lo, hi = stats.chi2.ppf([0.005, 0.995], 2 * n) / n
    assert lo < nis.mean() < hi, (nis.mean(), lo, hi)
    # individual samples: about 95 % inside the chi2(2) 95 % bound
    inside = np.mean(nis < stats.chi2.ppf(0.95, 2))
    assert 0.93 < inside < 0.97


def test_innovation_white():
    _, _, _, nis, _ = synthetic_run(seed=3, n=2000)
    x = nis[50:] - nis[50:].mean()
    rho1 = np.dot(x[1:], x[:-1]) / np.dot(x, x)
    assert abs(rho1) < 3 / math.sqrt(len(x))


def test_lpv_over_changing_speed():
    truth, b, r, _, states = synthetic_run(n=2000, speed_profile=lambda t: 20.0 - 0.6 * t)
    err = np.degrees(np.sqrt(np.mean((b[100:] - truth[100:, 0]) ** 2)))
    assert err < 0.3 and all(s is FilterState.RUNNING for s in states[1:])


def test_low_speed_holds_and_reset_on_return():
    est = StateEstimator(CAL)
    out = est.step(0.01, 2.0, 0.1, 0.0, (0.3, 0.5))
    assert out.state is FilterState.HOLD_LOW_SPEED and out.beta == 0 and out.yaw_rate == 0.3
    out = est.step(0.01, 10.0, 0.01, 0.0, (0.2, 2.0))
    assert out.state is FilterState.RESET
    # beta initialised from eq. (28): a_y = H_b beta + H_r r + D delta
    hb, hr, d = MODEL.output_row(10.0)
    assert out.beta == pytest.approx((2.0 - d * 0.01 - hr * 0.2) / hb)
    assert est.step(0.01, 10.0, 0.01, 0.0, (0.2, 2.0)).state is FilterState.RUNNING


def test_divergence_detected_and_reset():
    est = StateEstimator(CAL)
    est.step(0.01, 13.9, 0.0, 0.0, (0.0, 0.0))
    for _ in range(3):
        est.step(0.01, 13.9, 0.0, 0.0, (0.0, 0.0))
    out = None
    for _ in range(100):     # wildly inconsistent measurements
        out = est.step(0.01, 13.9, 0.0, 0.0, (2.5, -20.0))
        if out.state is FilterState.DIVERGED:
            break
    assert out.state is FilterState.DIVERGED
    assert est.step(0.01, 13.9, 0.0, 0.0, (0.0, 0.0)).state is FilterState.RESET


def test_uses_filterpy_kalman_filter():
    from filterpy.kalman import KalmanFilter
    assert isinstance(StateEstimator(CAL).kf, KalmanFilter)
