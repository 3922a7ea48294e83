"""Roll compliance as physics, tyre relaxation and the speed-holding driver, against
analytic results.

Quasi-static lift (ramp-steer, 1 deg/s at constant speed). With all wheels down, the
left rear load vanishes when the roll moment the tyres carry reaches rear b_r - y_f F_zf
(vertical_loads.ground_loads), rear = m (g l_f + h a_x) / l (eq. 20). In steady state
that moment is M_x = K phi = m h (a_y cos phi + g sin phi) (dynamics), so

    phi* = (rear b_r - y_f F_zf) / K,   a_y* = (K phi* / (m h) - g sin phi*) / cos phi*

and, rigid (K -> inf), a_y* = (rear b_r - y_f F_zf) / (m h): for a centred CoG and a_x = 0
that is g b l_f / (2 h l) = 5.195 m/s^2 for Table I, and with an offset CoG eq. (26),
(RI_static +- 1) g b l_f / (2 h l). The body-axis a_x in a steady turn is not zero even at
constant speed (a_x = -a_y sin beta, the centripetal acceleration seen in body axes), so
the tests evaluate the thresholds with the a_x the plant had at lift.
"""
import math

import numpy as np
import pytest

from plant_sim.dynamics import ALPHA_F, AX_LT, ModelParams, Inputs, derivatives, initial_state
from plant_sim.integrator import rk4_step
from plant_sim.maneuvers import make_maneuver
from plant_sim.simulation import Plant


def lift(cfg, speed, amplitude=15.0, throttle=None):
    p = Plant(cfg, make_maneuver("ramp-steer", amplitude_deg=amplitude, speed=speed), throttle=throttle)
    while p.stats["first_lift_time"] is None and p.t < p.maneuver.duration:
        p._substep()
    assert p.stats["first_lift_time"] is not None
    return p.stats["ay_at_first_lift"], p.x[AX_LT], p


def threshold(v, K, ax, side=1):
    """a_y* (signed) of the section above for the left (side +1) or right (-1) wheel."""
    m, g, h, l = v.m, v.g, v.h, v.l
    fzf = m * (g * v.l_r - h * ax) / l
    rear = m * g - fzf
    moment = (rear * v.b_r - v.y_f * fzf) if side > 0 else -(rear * v.b_l + v.y_f * fzf)
    if math.isinf(K):
        return moment / (m * h)
    phi = moment / K
    return (K * phi / (m * h) - g * math.sin(phi)) / math.cos(phi)


def test_rigid_threshold_is_eq26_and_5195(table1):
    rigid = table1.with_changes(vehicle={"roll_stiffness": math.inf})
    assert threshold(rigid.vehicle, math.inf, 0.0) == pytest.approx(5.195, abs=1e-3)
    for speed in (8.0, 13.9, 18.0):
        ay, ax, _ = lift(rigid, speed)
        assert ay == pytest.approx(threshold(rigid.vehicle, math.inf, ax), rel=0.01)
    ay, _, _ = lift(rigid, 13.9)
    assert ay == pytest.approx(5.195, rel=0.01)


def test_compliant_threshold_against_the_rolled_body(table1):
    v = table1.vehicle
    K = v.roll_stiffness
    a_c = threshold(v, K, 0.0)
    assert 0.93 < a_c / v.a_y_lift_centred < 0.97            # rolling ~1.5 deg costs ~5 %
    for speed in (8.0, 13.9, 18.0):
        ay, ax, p = lift(table1, speed)
        assert ay == pytest.approx(threshold(v, K, ax), rel=0.01)
        assert math.degrees(p.x[12]) == pytest.approx(1.45, abs=0.15)   # body roll at lift


@pytest.mark.parametrize("K", [math.inf, None])
def test_offset_cog_thresholds_both_sides(loaded, K):
    cfg = loaded if K is None else loaded.with_changes(vehicle={"roll_stiffness": K})
    v = cfg.vehicle
    K = v.roll_stiffness
    if math.isinf(K):   # eq. (26) itself
        assert threshold(v, K, 0.0, +1) == pytest.approx(v.a_y_lift("left"), rel=1e-12)
        assert threshold(v, K, 0.0, -1) == pytest.approx(v.a_y_lift("right"), rel=1e-12)
    ay_l, ax_l, p_l = lift(cfg, 13.9, 12.0)
    ay_r, ax_r, p_r = lift(cfg, 13.9, -12.0)
    assert p_l.stats["first_lift_side"] == "left" and p_r.stats["first_lift_side"] == "right"
    assert ay_l == pytest.approx(threshold(v, K, ax_l, +1), rel=0.01)
    assert ay_r == pytest.approx(threshold(v, K, ax_r, -1), rel=0.01)
    assert ay_l > -ay_r                               # the loaded (left) side lifts later


def test_lift_ay_speed_independent_with_speed_hold(table1):
    lifts = {s: lift(table1, s)[0] for s in (8.0, 13.9, 18.0)}
    assert lifts[13.9] == pytest.approx(lifts[18.0], rel=0.01)
    # 8 m/s: a larger sideslip, so a larger body-axis a_x = -a_y sin(beta) (checked above)
    assert lifts[8.0] == pytest.approx(lifts[13.9], rel=0.02)
    hold = lift(table1, 13.9, throttle="hold")
    assert hold[2].stats["speed_at_first_lift"] < lift(table1, 13.9)[2].stats["speed_at_first_lift"]


def test_relaxation_step_response_is_sigma_over_v(table1):
    """A frozen body (huge m, J) at 13.9 m/s and a steering step: the front slip angle the
    force sees follows delta (1 - exp(-t v / sigma))."""
    p = ModelParams.from_config(table1)
    p = p._replace(m=1e12, J=1e12, roll_I=1e12, I_wf=1e12, I_wr=1e12)
    v, sigma, delta = 13.9, table1.tire.relaxation_length, 0.01
    x = initial_state(v, p)
    u = Inputs(delta, 0.0, 0.0, 0.0, 0.0, 0)
    tau = sigma / v
    t, h = 0.0, 1e-4
    out = {}
    while t < 3 * tau:
        x = rk4_step(derivatives, x, u, p, h)
        t += h
        for k in (1, 2):
            if k not in out and t >= k * tau - 1e-12:
                out[k] = x[ALPHA_F] / delta
    assert out[1] == pytest.approx(1 - math.exp(-1), rel=0.01)
    assert out[2] == pytest.approx(1 - math.exp(-2), rel=0.01)
    no_lag = p._replace(sigma=0.0)
    dx = derivatives(initial_state(v, no_lag), u, no_lag)
    assert dx[ALPHA_F] == 0.0
