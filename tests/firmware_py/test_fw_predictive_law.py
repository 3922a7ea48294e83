"""The predictive law: its RI predictor against analytic results and against the plant, its
decisions against the design (docs/control.md), and the one registry of law names."""
import math

import numpy as np
import pytest
from scipy import signal

from firmware_py.bicycle_model import BicycleModel
from firmware_py.brake_allocation import BrakeAllocator
from firmware_py.calibration import CalibrationError, load_calibration
from firmware_py.control_laws import (LAW_CODES, LAW_NAMES, LAWS, LawInput, LiftRecovery, PredictiveLaw, SteerOnsetPulse,
                                     WheelSlipLimiter, make_law)
from firmware_py.ri_prediction import NO_PLAN, LoadTransfer, Plan, RiPredictor
from firmware_py.rollover_index import RolloverIndex

CAL = load_calibration()
DT = 0.01
P = CAL.control.predictive
V = CAL.vehicle
INDEX = RolloverIndex.from_vehicle(V)


@pytest.mark.parametrize("v", [5.0, 8.0, 13.9, 20.0, 30.0])
def test_steady_gain_is_the_models_steady_state(v):
    cm = BicycleModel(V).continuous(v)
    x = -np.linalg.solve(cm.A, cm.C)
    assert RiPredictor(CAL).steady_gain(v) == pytest.approx(float(cm.H @ x + cm.D), rel=1e-9)


def test_roll_mode_static_transfer_is_raised_by_the_cog_shift():
    """In a steady turn M_x = m h a_y K / (K - m g h): 5 % above eq. (26) for Table I."""
    lt = LoadTransfer(CAL)
    for _ in range(3000):
        lt.observe(3.0, 0.0, DT)
    k, mgh = V.roll_stiffness, V.m * V.g * V.h
    assert lt.equivalent_ay(lt.roll) == pytest.approx(3.0 * k / (k - mgh), rel=1e-6)


def test_roll_mode_step_response_is_its_transfer_function_and_overshoots():
    """a_eq / a_y = (C s + K) / (I s^2 + C s + K - m g h), I = I_xx + m h^2, against
    scipy's step response: the exact ZOH of the observer is exact for a step."""
    lt = LoadTransfer(CAL)
    inertia = V.I_xx + V.m * V.h ** 2
    sys_ = signal.lti([V.roll_damping, V.roll_stiffness], [inertia, V.roll_damping, V.roll_stiffness - V.m * V.g * V.h])
    t = np.arange(0, 101) * DT
    _, y = signal.step(sys_, T=t)
    got = []
    for _ in t[1:]:
        lt.observe(1.0, 0.0, DT)
        got.append(lt.equivalent_ay(lt.roll))
    assert np.allclose(got, y[1:], rtol=1e-6, atol=1e-9)
    assert max(got) > 1.5     # a lightly damped mode: a quick a_y overshoots the static transfer


def test_pitch_mode_overshoot_is_the_second_order_one():
    """a_lt / a_x = w^2 / (s^2 + 2 zeta w s + w^2): peak 1 + exp(-pi zeta / sqrt(1 - zeta^2))."""
    lt = LoadTransfer(CAL)
    peak = 0.0
    for _ in range(100):
        lt.observe(0.0, -1.0, DT)
        peak = max(peak, -lt.pitch[0])
    z = V.pitch_damping
    assert peak == pytest.approx(1.0 + math.exp(-math.pi * z / math.sqrt(1 - z * z)), abs=2e-3)


def test_observer_index_is_the_plants_with_all_wheels_down():
    """Fed the plant's own a_y and a_x, the observer's index is the plant's load-based RI
    (the two are coded apart); eq. (26) on a_y alone misses the roll mode by far more."""
    from plant_sim.maneuvers import make_maneuver
    from plant_sim.simulation import Plant

    plant = Plant(None, make_maneuver("fishhook", amplitude_deg=1.3, speed=13.9), seed=0)
    lt = RiPredictor(CAL)
    err = quasi = peak = 0.0
    for _ in range(400):
        plant.step(DT)
        tr = plant.truth()
        lt.load.observe(tr.ay, tr.ax, DT)
        err = max(err, abs(lt.index_now() - tr.ri))
        quasi = max(quasi, abs(INDEX.from_accel(tr.ay, tr.ax) - tr.ri))
        peak = max(peak, abs(tr.ri))
    assert plant.stats["lift_count"] == 0 and peak > 0.7
    assert err < 0.03 and quasi > 0.15


def test_friction_ellipse_lateral_loss():
    pred = RiPredictor(CAL)
    mu, fz, fy = P.tyre_friction, 3000.0, 1500.0
    assert pred._lateral_loss(0.0, fz, fy) == 0.0
    assert pred._lateral_loss(0.6 * mu * fz, fz, fy) == pytest.approx(0.2 * fy, rel=1e-12)
    assert pred._lateral_loss(mu * fz, fz, fy) == pytest.approx(fy)    # a locked wheel: no lateral force
    assert pred.brake_forces(100.0, 0.0, fz, fz)[0] == pytest.approx(mu * fz)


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
        req = law.step(_inp(yaw_rate=3 * s.yaw_rate * rng.standard_normal(), ri=INDEX.from_accel(ay),
                            steer_angle=3 * s.steer_angle * rng.standard_normal(),
                            steer_rate=0.003 * rng.standard_normal(), accel_lat=ay,
                            accel_long=3 * s.accel_lat * rng.standard_normal()), DT)
        assert req.yaw_moment == 0.0 and req.symmetric_bar == 0.0


def _steady(law: PredictiveLaw, a_y: float, n: int = 400, v: float = 13.9, ramp: float = 1.0) -> list:
    """A turn built up over ``ramp`` s (a step would overshoot the roll mode by 73 %), then held."""
    g0 = law.predictor.steady_gain(v)
    out = []
    for i in range(n):
        ay = a_y * min(1.0, (i + 1) * DT / ramp)
        rate = a_y / g0 / ramp if (i + 1) * DT < ramp else 0.0
        out.append(law.step(_inp(yaw_rate=ay / v, ri=INDEX.from_accel(ay), steer_angle=ay / g0, steer_rate=rate,
                                 accel_lat=ay, speed=v), DT))
    return out


def test_gentle_steady_turn_brakes_nothing():
    """A steady 0.3 g turn (RI ~ 0.6 with the body's roll): nothing."""
    assert all(r.yaw_moment == 0.0 for r in _steady(make_law("predictive", CAL), 0.3 * 9.81))


def test_no_braking_in_a_held_turn_at_the_edge():
    """Held at |RI| ~ 0.93, nothing more to come: a pulse would only add deceleration (eq. 20).
    (Built up over five roll periods, so that the roll mode's overshoot stays below a lift.)"""
    law = make_law("predictive", CAL)
    k, mgh = V.roll_stiffness, V.m * V.g * V.h
    a_y = 0.93 / INDEX.accel_gain * (k - mgh) / k
    reqs = _steady(law, a_y, n=500, ramp=5 * V.roll_period)
    assert law.lift.side == 0
    assert abs(law.ri_predicted) >= P.ri_act            # the prediction did run, and saw the risk
    assert all(r.yaw_moment == 0.0 for r in reqs[-100:])


def test_fast_steer_left_brakes_the_right_wheel_only_where_the_prediction_says_it_helps():
    """A quick left steer from straight running: predicted RI < 0 (load on the right) ->
    the RIGHT (outer) wheel at once, while the index is still ~0, with a pulse whose
    predicted peak is lower than without it by min_gain; released when the risk is gone."""
    law = make_law("predictive", CAL)
    inp = _inp(steer_angle=0.005, steer_rate=0.2)
    req = law.step(inp, DT)
    assert req.yaw_moment < 0               # eq. (10): braking the right wheel gives -b_r F
    assert law.ri_predicted <= -P.ri_act and law.plan.side == -1
    pred = law.predictor
    args = (13.9, inp.steer_angle, inp.steer_rate, 0.0, 0.0, 0.0, (0.0, 0.0))
    with_pulse = pred.predict(*args, plan=law.plan).peak_ri
    assert abs(with_pulse) <= abs(pred.predict(*args, plan=NO_PLAN).peak_ri) - P.min_gain
    left, right = BrakeAllocator(CAL.vehicle, CAL.actuator).pressures_for(req.yaw_moment)
    assert left == 0 and 0 < right <= P.pulse_pressure_bar
    assert law.step(_inp(pressure_right=right), DT).yaw_moment == 0.0    # the steer is gone: release


@pytest.mark.parametrize("v,raise_min,raise_max", [(8.0, 0.05, 1.0), (20.0, -1.0, 0.01)])
def test_braking_in_a_held_turn_costs_margin_at_low_speed_only(v, raise_min, raise_max):
    """docs/control.md section 1: per newton on the outer wheel, the yaw moment buys
    accel_gain |da_y/dM_z| b of margin and the deceleration costs h / (m g l_f); the
    first grows with v^2. In a held turn at |RI| ~ 0.7 a 4 bar, 0.6 s plan raises the
    predicted peak at 8 m/s (rho ~ 0.35) and not at 20 m/s (rho ~ 2)."""
    pred = RiPredictor(CAL)
    a_y = 3.5
    for _ in range(400):
        pred.load.observe(a_y, 0.0, DT)
    args = (v, a_y / pred.steady_gain(v), 0.0, a_y / v, a_y, 0.0, (0.0, 0.0))
    none = pred.predict(*args).peak_ri
    assert none == pytest.approx(pred.index_now(), abs=0.005)         # a held turn stays put
    braked = pred.predict(*args, plan=Plan(-1, 4.0, 0.6)).peak_ri
    assert raise_min < abs(braked) - abs(none) < raise_max


def test_pressure_capped_by_the_wheel_load():
    """Early in the turn (RI ~ 0) the outer wheel may get no more than mu F_z / gain."""
    law = make_law("predictive", CAL)
    req = law.step(_inp(steer_angle=0.005, steer_rate=0.2), DT)
    cap = P.tyre_friction * V.m * V.g * V.l_f / (V.l_f + V.l_r) / 2 / CAL.actuator.brake_gain
    assert req.yaw_moment < 0 and req.cap_right_bar == pytest.approx(cap, rel=1e-9)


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


def test_invalid_input_resets_and_never_brakes():
    law = make_law("predictive", CAL)
    assert law.step(_inp(steer_angle=0.005, steer_rate=0.2), DT).yaw_moment < 0
    for bad in ("accel_lat", "steer_angle", "yaw_rate", "steer_rate"):
        fields = dict(steer_angle=0.005, steer_rate=0.2)
        fields[bad] = math.nan
        assert law.step(_inp(**fields), DT).yaw_moment == 0.0
        assert law.plan == NO_PLAN and law.predictor.load.roll == (0.0, 0.0)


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
    f.write_text('base = "paper_table1.toml"\n[control.predictive]\nhorizon = 5.0\n')
    with pytest.raises(CalibrationError, match="control.predictive.horizon"):
        load_calibration(f)
    f.write_text('base = "paper_table1.toml"\n[control.predictive]\nri_screen = 0.95\n')
    with pytest.raises(CalibrationError, match="ri_screen"):
        load_calibration(f)
    f.write_text('base = "paper_table1.toml"\n[vehicle]\nroll_stiffness = 0.0\n')
    with pytest.raises(CalibrationError, match="vehicle.roll_stiffness"):
        load_calibration(f)


def test_lift_recovery_pressure_is_a_fraction_of_the_outer_tyres_friction_under_the_whole_rear_axle():
    """P = u mu m g l_f / (l gain) (eq. 19 at |RI| = 1, eq. 21): 7.1 bar for Table I."""
    rec = LiftRecovery(CAL)
    axle = V.m * V.g * V.l_f / (V.l_f + V.l_r)
    assert rec.pressure_bar == pytest.approx(P.lift_brake_utilisation * P.tyre_friction * axle / CAL.actuator.brake_gain)
    assert 6.5 < rec.pressure_bar < 7.5


def test_lift_recovery_engages_at_a_lift_and_releases_with_hysteresis_or_a_side_change():
    rec = LiftRecovery(CAL)
    assert rec.update(-0.99 * P.lift_ri_on) == 0                  # below a lift: never
    assert rec.update(-P.lift_ri_on) == -1                        # load on the right: right wheel
    assert rec.update(-0.5 * (P.lift_ri_on + P.lift_ri_off)) == -1  # inside the hysteresis: held
    assert rec.update(0.5 * (P.lift_ri_on + P.lift_ri_off)) == 0  # the load went to the other side
    assert rec.update(1.01 * P.lift_ri_on) == 1
    assert rec.update(0.99 * P.lift_ri_off) == 0


def test_a_held_turn_beyond_the_lift_brakes_the_outer_wheel_at_the_recovery_pressure():
    """The observer at |RI| >= 1 in a steady left turn (load on the right): the right wheel,
    at the recovery pressure, capped by its load's friction; no plan (the peak is now)."""
    law = make_law("predictive", CAL)
    k, mgh = V.roll_stiffness, V.m * V.g * V.h
    a_y = 1.05 / INDEX.accel_gain * (k - mgh) / k
    reqs = _steady(law, a_y)
    assert law.predictor.index_now() <= -P.lift_ri_on and law.plan == NO_PLAN
    left, right = BrakeAllocator(CAL.vehicle, CAL.actuator).pressures_for(reqs[-1].yaw_moment)
    assert left == 0 and right == pytest.approx(law.lift.pressure_bar)
    assert reqs[-1].cap_right_bar >= law.lift.pressure_bar            # the loaded tyre can take it


def test_calibration_rejects_a_lift_recovery_without_hysteresis(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('base = "paper_table1.toml"\n[control.predictive]\nlift_ri_off = 1.0\n')
    with pytest.raises(CalibrationError, match="lift_ri_off"):
        load_calibration(f)


def test_onset_pulse_on_an_emergency_steer_only():
    """A steer away from centre faster than onset_steer_rate with the rear still evenly
    loaded: the outer wheel of the coming turn (left steer -> right wheel) for
    onset_pulse_time, once per steer direction; a lane change's rate, a steer back to centre
    or a loaded rear axle: nothing."""
    pulse = SteerOnsetPulse(CAL)
    fast = 1.2 * P.onset_steer_rate
    assert pulse.update(0.01, 0.4 * P.onset_steer_rate, 0.0, DT) == 0        # a brisk lane change
    assert pulse.update(0.01, -fast, 0.0, DT) == 0                          # back towards centre
    assert pulse.update(0.01, fast, 0.5, DT) == 0                           # the rear already loaded
    sides = [pulse.update(0.01, fast, 0.0, DT) for _ in range(100)]
    assert sides[0] == -1 and sum(1 for s in sides if s) == round(P.onset_pulse_time / DT)
    assert pulse.update(-0.01, -fast, 0.0, DT) == 1                         # the other way: left wheel


def test_onset_pulse_is_the_pulse_pressure_on_the_outer_wheel_with_only_the_slip_limit():
    """The still lightly loaded outer tyre may take more than mu F_z at even load (the load
    rises within the pulse); only the slip limiter caps it."""
    law = make_law("predictive", CAL)
    req = law.step(_inp(steer_angle=0.005, steer_rate=1.2 * P.onset_steer_rate), DT)
    left, right = BrakeAllocator(CAL.vehicle, CAL.actuator).pressures_for(req.yaw_moment)
    assert left == 0 and right == pytest.approx(P.pulse_pressure_bar)
    assert req.cap_right_bar == law.slip.cap[1] > P.pulse_pressure_bar
