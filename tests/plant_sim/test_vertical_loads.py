"""Delta-geometry load transfer: eqs. (20)-(26), tipping axis, continuity at lift."""
import math

import pytest

from plant_sim.vertical_loads import (critical_angle, ground_loads, lifted_loads, roll_acceleration,
                                      roll_geometry, rollover_index)


@pytest.mark.parametrize("veh", ["table1", "loaded"])
@pytest.mark.parametrize("ay", [-4.0, -1.0, 0.0, 2.0, 4.5])
def test_ri_is_eq26(request, veh, ay):
    v = request.getfixturevalue(veh).vehicle
    geo = roll_geometry(v)
    fzf, fzl, fzr = ground_loads(0.0, v.h * v.m * ay, geo)      # rigid body: M_x = h m a_y
    assert fzf + fzl + fzr == pytest.approx(v.m * v.g)
    assert fzf == pytest.approx(v.l_r * v.m * v.g / v.l)                      # eq. (21)
    ri26 = v.l * (v.b_r - v.b_l) / (v.b * v.l_f) - 2 * v.h * v.l * ay / (v.b * v.g * v.l_f)
    assert rollover_index(fzl, fzr) == pytest.approx(ri26, abs=1e-12)


def test_braking_moves_load_forward(table1):
    geo = roll_geometry(table1.vehicle)
    assert ground_loads(-3.0, 0.0, geo)[0] > ground_loads(0.0, 0.0, geo)[0] > ground_loads(2.0, 0.0, geo)[0]


@pytest.mark.parametrize("veh", ["table1", "loaded"])
@pytest.mark.parametrize("side", [1, -1])
def test_lift_threshold_and_continuity(request, veh, side):
    v = request.getfixturevalue(veh).vehicle
    geo = roll_geometry(v)
    ay = v.a_y_lift("left" if side > 0 else "right")
    fz = ground_loads(0.0, v.h * v.m * ay, geo)
    lifted = 1 if side > 0 else 2
    assert fz[lifted] == pytest.approx(0.0, abs=1e-9)
    # at the threshold the roll mode starts from rest: zero roll acceleration, same loads
    assert roll_acceleration(side, 0.0, 0.0, ay, 0.0, geo) == pytest.approx(0.0, abs=1e-12)
    fz2 = lifted_loads(side, 0.0, 0.0, 0.0, 0.0, ay, 0.0, geo)
    for a, b in zip(fz, fz2):
        assert a == pytest.approx(b, abs=1e-6)


def test_tipping_axis_geometry(table1):
    v = table1.vehicle
    geo = roll_geometry(v)
    # CoG ground distance from the tipping axis: l_f b / (2 L) for a centred CoG
    assert geo.d_left_up == pytest.approx(v.l_f * v.b / (2 * math.hypot(v.l, v.b / 2)))
    assert critical_angle(1, 0.0, geo) == pytest.approx(math.atan(geo.d_left_up / v.h))
    # beyond the critical angle gravity overturns even without lateral acceleration
    th = critical_angle(1, 0.0, geo)
    assert roll_acceleration(1, th - 0.01, 0, 0, 0.0, geo) < 0 < roll_acceleration(1, th + 0.01, 0, 0, 0.0, geo)
    # a CoG shifted towards the tipping axis (body roll to the right, left wheel up) tips earlier
    assert critical_angle(1, -0.02, geo) < th
