"""The predictive law: its a_y predictor against the bicycle model, its decisions against
the design (docs/control.md), and the one registry of law names."""
import math

import numpy as np
import pytest

from firmware_py.calibration import CalibrationError, load_calibration
from firmware_py.brake_allocation import BrakeAllocator
from firmware_py.bicycle_model import BicycleModel
from firmware_py.control_laws import (LAW_CODES, LAW_NAMES, LAWS, AyPredictor, LawInput, PredictiveLaw,
                                      WheelSlipLimiter, make_law)
from firmware_py.rollover_index import RolloverIndex

CAL = load_calibration()
DT = 0.01
P = CAL.control.predictive


@pytest.mark.parametrize("v", [5.0, 8.0, 13.9, 20.0, 30.0])
def test_predictor_gain_is_the_models_steady_state(v):
    cm = BicycleModel(CAL.vehicle).continuous(v)
    x_ss = -np.linalg.solve(cm.A, cm.C)
    ay_ss = float(cm.H @ x_ss + cm.D)
    g0, tau = AyPredictor(CAL).gain_and_lag(v)
    assert g0 == pytest.approx(ay_ss, rel=1e-9)
    assert tau > 0


def test_predictor_mean_delay_matches_the_step_response():
    """tau = integral of (1 - y(t)/y_ss) dt of the model's a_y step response (where the
    model has a positive mean delay, i.e. at speed)."""
    v = 20.0
    model = BicycleModel(CAL.vehicle)
    g0, tau = AyPredictor(CAL).gain_and_lag(v)
    dm = model.discretize(v, 1e-4)
    cm = model.continuous(v)
    x = np.zeros(2)
    area = 0.0
    for _ in range(20000):          # 2 s: the modes decay within ~0.3 s at 20 m/s
        ay = float(cm.H @ x + cm.D * 1.0)
        area += (1.0 - ay / g0) * 1e-4
        x = dm.Phi @ x + dm.Gamma[:, 0] * 1.0
    assert tau == pytest.approx(area, rel=0.01)


def test_prediction_closed_form_solves_the_first_order_lag():
    pred = AyPredictor(CAL)
    v, delta, rate, y0, T = 13.9, 0.01, 0.15, 0.4, 0.4
    g0, tau = pred.gain_and_lag(v)
    y, n = y0, 40000
    for k in range(n):              # Euler on tau y' = g0 (delta + rate t) - y
        t = k * T / n
        y += (g0 * (delta + rate * t) - y) / tau * (T / n)
    assert pred.predict(v, delta, rate, y0, T) == pytest.approx(y, rel=1e-3)
    # steady input from its own steady state: nothing changes
    assert pred.predict(v, delta, 0.0, g0 * delta, T) == pytest.approx(g0 * delta, rel=1e-12)


def _inp(**kw) -> LawInput:
    base = dict(yaw_rate=0.0, ri=0.0, speed=13.9)
    base.update(kw)
    return LawInput(**base)


def test_nothing_on_a_noisy_straight_road():
    law = make_law("predictive", CAL)
    rng = np.random.default_rng(0)
    s = CAL.sensors
    for _ in range(2000):           # 20 s at 100 Hz, noise at 3x the calibrated RMS
        ay = 3 * s.accel_lat * rng.standard_normal()
        req = law.step(_inp(yaw_rate=3 * s.yaw_rate * rng.standard_normal(),
                            ri=RolloverIndex.from_vehicle(CAL.vehicle).from_accel(ay),
                            steer_angle=3 * s.steer_angle * rng.standard_normal(),
                            steer_rate=0.003 * rng.standard_normal(), accel_lat=ay), DT)
        assert req.yaw_moment == 0.0 and req.symmetric_bar == 0.0


def test_gentle_steady_turn_brakes_nothing():
    """A steady 0.3 g turn (RI ~ 0.57): no pulse, no hold."""
    law = make_law("predictive", CAL)
    g0, _ = AyPredictor(CAL).gain_and_lag(13.9)
    delta = 0.3 * 9.81 / g0
    ri = RolloverIndex.from_vehicle(CAL.vehicle).from_accel(g0 * delta)
    for _ in range(300):
        req = law.step(_inp(yaw_rate=g0 * delta / 13.9, ri=ri, steer_angle=delta, accel_lat=g0 * delta), DT)
        assert req.yaw_moment == 0.0


def test_fast_steer_left_fires_the_right_wheel_before_the_lift_and_releases():
    """A left steer at 0.2 rad/s from straight running: predicted RI < 0 (load on the
    right) -> the RIGHT (outer) wheel at once, while the index is still ~0; the pulse ends
    when the measured a_y's index reaches ri_release (times rho where rho > 1); the wheel
    does not fire again in the same episode."""
    law = make_law("predictive", CAL)
    index = RolloverIndex.from_vehicle(CAL.vehicle)
    req = law.step(_inp(steer_angle=0.002, steer_rate=0.2, accel_lat=0.0), DT)
    assert req.yaw_moment < 0               # eq. (10): braking the right wheel gives -b_r F
    assert law.ri_predicted <= -P.ri_act
    alloc = BrakeAllocator(CAL.vehicle, CAL.actuator)
    left, right = alloc.pressures_for(req.yaw_moment)
    assert left == 0 and 0 < right <= P.pulse_pressure_bar
    release = P.ri_release * max(1.0, law.benefit_ratio(13.9))   # raised where rho > 1
    ay_release = (release + 0.01) / index.accel_gain             # measured index past it
    req = law.step(_inp(steer_angle=0.03, steer_rate=0.2, accel_lat=ay_release, ri=-release), DT)
    assert req.yaw_moment == 0.0 and law.pulse_side == 0
    for _ in range(10):                      # still a risky prediction, same episode: no new pulse
        req = law.step(_inp(steer_angle=0.03, steer_rate=0.2, accel_lat=0.3, ri=-0.06), DT)
        assert req.yaw_moment == 0.0
    for _ in range(3):                       # calm again: re-armed, and a new episode fires
        law.step(_inp(), DT)
    assert law.step(_inp(steer_angle=0.002, steer_rate=0.2), DT).yaw_moment < 0


def test_pulse_ends_after_pulse_time_max():
    law = make_law("predictive", CAL)
    n_on = 0
    for _ in range(int(2 * P.pulse_time_max / DT)):
        if law.step(_inp(steer_angle=0.002, steer_rate=0.2), DT).yaw_moment < 0:
            n_on += 1
    assert n_on == pytest.approx(P.pulse_time_max / DT, abs=1)


def test_pressure_capped_by_the_wheel_load():
    """Early in the turn (RI ~ 0) the outer wheel may get no more than mu F_z / gain."""
    law = make_law("predictive", CAL)
    req = law.step(_inp(steer_angle=0.002, steer_rate=0.3), DT)
    v = CAL.vehicle
    cap = P.tyre_friction * v.m * v.g * v.l_f / (v.l_f + v.l_r) / 2 / CAL.actuator.brake_gain
    assert req.cap_right_bar == pytest.approx(cap, rel=1e-9)


def test_slip_limiter_cuts_from_the_applied_pressure():
    lim = WheelSlipLimiter(0.15, 400.0, 100.0, 120.0)
    caps = lim.update((0.3, 0.0), DT, applied=(7.0, 0.0))
    assert caps[0] == pytest.approx(7.0 - 4.0) and caps[1] == 120.0
    caps = lim.update((0.0, 0.0), DT, applied=(3.0, 0.0))
    assert caps[0] == pytest.approx(3.0 + 1.0)


def test_kinematic_slip_correction_keeps_a_free_rolling_outer_wheel_unlimited():
    """In a left turn the inner (left) wheel rolls slower than the front by r b_l / v:
    that is not slip and must not cut its pressure."""
    law = make_law("predictive", CAL)
    r, v = 0.4, 13.9
    apparent = r * CAL.vehicle.b_l / v
    law.step(_inp(yaw_rate=r, slip_left=apparent, speed=v), DT)
    assert law.slip.cap[0] == CAL.actuator.pressure_max_bar


def test_invalid_index_resets():
    law = make_law("predictive", CAL)
    law.step(_inp(steer_angle=0.002, steer_rate=0.2), DT)
    assert law.step(_inp(ri=math.nan), DT).yaw_moment == 0.0 and law.pulse_side == 0


def test_one_registry_of_laws():
    assert LAW_NAMES == ("off", "paper", "threshold", "predictive")
    assert isinstance(make_law("predictive", CAL), PredictiveLaw)
    assert {n: make_law(n, CAL).code for n in LAW_NAMES} == LAW_CODES
    from dbc.codec import load_contract
    sig = load_contract().db.get_message_by_name("RcuStatus").get_signal_by_name("ControlLaw")
    assert {str(v).lower(): k for k, v in sig.choices.items()} == LAW_CODES
    with pytest.raises(ValueError, match="predictive"):
        make_law("nope", CAL)
    assert all(e.summary for e in LAWS.values())


def test_cli_choices_come_from_the_registry():
    import argparse

    from tools.bench.sim import add_sim_arguments
    p = argparse.ArgumentParser()
    add_sim_arguments(p)
    law = next(a for a in p._actions if a.dest == "law")
    assert tuple(law.choices) == LAW_NAMES


def test_calibration_rejects_bad_predictive_keys(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('base = "paper_table1.toml"\n[control.predictive]\nlead_time = 5.0\n')
    with pytest.raises(CalibrationError, match="control.predictive.lead_time"):
        load_calibration(f)
    f.write_text('base = "paper_table1.toml"\n[control.predictive]\nri_rearm = 0.9\n')
    with pytest.raises(CalibrationError, match="ri_rearm"):
        load_calibration(f)


def test_hold_mode_spends_only_the_margin():
    """Hold mode (off by default): in a held turn at |RI| = 0.9 the outer wheel gets the
    force whose deceleration raises |RI| to hold_ri_limit (eq. 26 with a_x), no more."""
    import dataclasses

    pr = dataclasses.replace(P, hold_pressure_max_bar=50.0, hold_ri_on=0.85, hold_ri_limit=0.95)
    cal = CAL.replace(control=dataclasses.replace(CAL.control, predictive=pr))
    law = make_law("predictive", cal)
    v = CAL.vehicle
    req = law.step(_inp(ri=-0.9, accel_lat=0.9 / RolloverIndex.from_vehicle(v).accel_gain), DT)
    pressure = -req.yaw_moment / (v.b_r * CAL.actuator.brake_gain)
    a_x = -pressure * CAL.actuator.brake_gain / v.m
    ri_after = RolloverIndex.from_vehicle(v).from_accel(0.9 / RolloverIndex.from_vehicle(v).accel_gain, a_x)
    assert ri_after == pytest.approx(-0.95, abs=1e-9)
    assert make_law("predictive", CAL).step(_inp(ri=-0.9), DT).yaw_moment == 0.0   # default: off


def test_benefit_ratio_from_the_model():
    """rho(v): yaw-moment benefit over deceleration cost per newton at |RI| = 1 (docs)."""
    law = make_law("predictive", CAL)
    v = CAL.vehicle
    for speed in (8.0, 13.9, 20.0):
        cm = BicycleModel(v).continuous(speed)
        x_m = -np.linalg.solve(cm.A, cm.B)
        benefit = RolloverIndex.from_vehicle(v).accel_gain * abs(float(cm.H @ x_m)) * v.b_r
        cost = v.h / (v.m * v.g * v.l_f)
        assert law.benefit_ratio(speed) == pytest.approx(benefit / cost, rel=1e-9)
    assert law.benefit_ratio(8.0) < 1.0 < law.benefit_ratio(20.0)
