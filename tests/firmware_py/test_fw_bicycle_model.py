"""Bicycle model eqs. (12), (17), (28) and its exact ZOH discretisation."""
import dataclasses

import numpy as np
import pytest

from firmware_py.bicycle_model import BicycleModel, expm2_and_integral
from firmware_py.calibration import load_calibration

CAL = load_calibration()
P = CAL.vehicle
M = BicycleModel(P)


def test_matrices_follow_eq_17_not_30():
    v = 13.9
    cm = M.continuous(v)
    assert cm.A[0, 0] == pytest.approx(-(P.C_alpha_f + P.C_alpha_r) / (P.m * v))
    # eq. (17): (l_r C_ar - l_f C_af)/(m v^2) - 1 ; eq. (30) has a '+' (NOTES.md slip)
    a12_17 = (P.l_r * P.C_alpha_r - P.l_f * P.C_alpha_f) / (P.m * v * v) - 1
    a12_30 = (P.l_r * P.C_alpha_r + P.l_f * P.C_alpha_f) / (P.m * v * v) - 1
    assert cm.A[0, 1] == pytest.approx(a12_17) and cm.A[0, 1] != pytest.approx(a12_30)
    assert cm.A[1, 0] == pytest.approx((P.l_r * P.C_alpha_r - P.l_f * P.C_alpha_f) / P.J)
    assert cm.A[1, 1] == pytest.approx(-(P.l_f ** 2 * P.C_alpha_f + P.l_r ** 2 * P.C_alpha_r) / (P.J * v))
    assert cm.C == pytest.approx([P.C_alpha_f / (P.m * v), P.l_f * P.C_alpha_f / P.J])
    assert cm.B == pytest.approx([0, 1 / P.J])  # yaw moment enters psi_ddot as M_z / J


def test_lateral_accel_eq_28():
    b, r, d, v = 0.01, 0.3, 0.03, 13.9
    expect = (P.C_alpha_f * d - (P.C_alpha_f + P.C_alpha_r) * b
              + (P.l_r * P.C_alpha_r - P.l_f * P.C_alpha_f) * r / v) / P.m
    assert M.lateral_accel(b, r, d, v) == pytest.approx(expect)


def test_steady_state_gain_matches_notes():
    # NOTES.md: steady-state yaw-rate gain at 13.9 m/s = 6.73 1/s
    assert M.steady_state_yaw_rate(1.0, 13.9) == pytest.approx(6.73, abs=0.01)


@pytest.mark.parametrize("v", [3.0, 5.0, 13.9, 19.7, 20.0, 25.0, 60.0])
@pytest.mark.parametrize("T", [0.001, 0.01, 0.02])
def test_closed_form_zoh_equals_expm(v, T):
    a, b = M.discretize(v, T), M.discretize_expm(v, T)
    np.testing.assert_allclose(a.Phi, b.Phi, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(a.Gamma, b.Gamma, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a.Psi, b.Psi, rtol=1e-9, atol=1e-15)


def test_closed_form_oversteer_and_degenerate_cases():
    from scipy.linalg import expm
    cases = [(-2.0, 1.0, -1.0, -2.0),     # complex pair
             (-3.0, 0.0, 0.0, -3.0),      # repeated real eigenvalue
             (0.0, 1.0, 0.0, 0.0),        # nilpotent (s = 0, mu = 0)
             (1.0, 2.0, 3.0, -4.0),       # real, one unstable (oversteer above v_crit)
             (0.0, 0.0, 0.0, 0.0)]
    for a in cases:
        A = np.array(a, float).reshape(2, 2)
        T = 0.05
        Phi, Psi = expm2_and_integral(*a, T)
        aug = np.zeros((4, 4))
        aug[:2, :2] = A
        aug[:2, 2:] = np.eye(2)
        E = expm(aug * T)
        np.testing.assert_allclose(np.array(Phi).reshape(2, 2), E[:2, :2], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.array(Psi).reshape(2, 2), E[:2, 2:], rtol=1e-9, atol=1e-12)


def test_oversteering_vehicle_discretises():
    over = dataclasses.replace(P, C_alpha_r=60000.0)  # oversteer: det(A) < 0 at high speed
    m = BicycleModel(over)
    for v in (5.0, 30.0, 50.0):
        a, b = m.discretize(v, 0.01), m.discretize_expm(v, 0.01)
        np.testing.assert_allclose(a.Phi, b.Phi, rtol=1e-10)
        np.testing.assert_allclose(a.Gamma, b.Gamma, rtol=1e-9)
