"""Rollover index eqs. (26) and (29) against hand-computed values."""
import dataclasses
import math

import pytest

from firmware_py.bicycle_model import BicycleModel
from firmware_py.calibration import load_calibration
from firmware_py.rollover_index import RolloverIndex, fuse, ri_measured, ri_model

P = load_calibration().vehicle
RI = RolloverIndex.from_vehicle(P)


def test_centred_cog_hand_values():
    # 2 h l / (b g l_f) = 2*0.54*2.025 / (1.05*9.81*1.103) = 0.192496
    assert RI.static_term == 0.0
    assert RI.accel_gain == pytest.approx(2 * 0.54 * 2.025 / (1.05 * 9.81 * 1.103))
    assert ri_measured(RI, 3.0) == pytest.approx(-0.5775, abs=5e-5)  # left turn -> RI < 0
    assert ri_measured(RI, -3.0) == pytest.approx(0.5775, abs=5e-5)
    assert ri_measured(RI, 0.0) == 0.0


def test_table_one_g_would_differ():
    ri98 = RolloverIndex.from_vehicle(dataclasses.replace(P, g=9.8))
    assert ri98.from_accel(3.0) == pytest.approx(-0.5781, abs=5e-5)


def test_wheel_lift_acceleration():
    # NOTES.md: a_y* = g b l_f / (2 h l) = 5.19 m/s^2
    assert RI.lift_accel(+1) == pytest.approx(9.81 * 1.05 * 1.103 / (2 * 0.54 * 2.025), rel=1e-12)
    assert RI.lift_accel(+1) == pytest.approx(5.19, abs=0.01)
    assert RI.from_accel(RI.lift_accel(+1)) == pytest.approx(-1.0)


def test_offset_cog_static_term():
    # b_l = 0.45, b_r = 0.60 (CoG closer to the left wheel): static term
    # l (b_r - b_l) / (b l_f) = 2.025 * 0.15 / (1.05 * 1.103) = 0.262275
    off = dataclasses.replace(P, b_l=0.45, b_r=0.60)
    ri = RolloverIndex.from_vehicle(off)
    assert ri.static_term == pytest.approx(2.025 * 0.15 / (1.05 * 1.103))
    assert ri.static_term == pytest.approx(0.2623, abs=5e-5)
    # standing still the left wheel carries more: RI > 0
    assert ri.from_accel(0.0) > 0
    # a_y = 3 m/s^2: 0.262275 - 0.577489 = -0.315214
    assert ri.from_accel(3.0) == pytest.approx(0.262275 - 0.577489, abs=5e-5)
    # lift to the right (RI = -1) needs more a_y than with a centred CoG
    assert ri.lift_accel(+1) > RI.lift_accel(+1)


def test_eq_29_uses_model_accel():
    m = BicycleModel(P)
    b, r, d, v = -0.002, 0.25, 0.04, 13.9
    assert ri_model(RI, m, b, r, d, v) == pytest.approx(RI.from_accel(m.lateral_accel(b, r, d, v)))


def test_fusion_takes_larger_magnitude():
    assert fuse(-0.5, 0.3) == -0.5
    assert fuse(0.2, -0.7) == -0.7
    assert fuse(0.4, 0.4) == 0.4


def test_longitudinal_term_reduces_to_eq_26_and_follows_the_load_balance():
    assert RI.from_accel(3.0, 0.0) == RI.from_accel(3.0)
    # braking at a_x = -4 m/s^2: rear load m (g l_f + h a_x)/l, lateral transfer unchanged
    m, g, h, l, b, lf = P.m, P.g, P.h, P.l, P.b, P.l_f
    rear = m * (g * lf + h * -4.0) / l
    diff = -2 * h * m * 3.0 / b           # F_zrl - F_zrr, centred CoG
    assert RI.from_accel(3.0, -4.0) == pytest.approx(diff / rear)
    assert abs(RI.from_accel(3.0, -4.0)) > abs(RI.from_accel(3.0))   # braking raises |RI|
    assert math.isfinite(RI.from_accel(3.0, -1e6))
