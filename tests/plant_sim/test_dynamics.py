"""Physics pinned by numbers (issue 3): each test asserts a figure from the paper or from
first principles, on the full nonlinear plant."""
import math

import pytest

from plant_sim.dynamics import PSI, VX, VY, W_RL, W_RR, X, Y, R, PHI, PHI_D, ROLL, ROLL_D, ALPHA_F, ALPHA_RL, ALPHA_RR, Inputs, derivatives
from plant_sim.maneuvers import DLC_DEFAULT_AMPLITUDE, make_maneuver
from plant_sim.simulation import (OUTCOME_LIFT, OUTCOME_NO_LIFT, OUTCOME_ROLLED, Plant)

V0 = 13.9


def run_until_lift(plant, t_max):
    n = int(round(t_max / plant.dt))
    while plant.k < n and plant.stats["first_lift_time"] is None:
        plant._substep()
    assert plant.stats["first_lift_time"] is not None, "no wheel lifted"
    return plant


def test_straight_line_holds_speed_no_yaw(table1):
    p = Plant(table1, make_maneuver("constant", amplitude_deg=0.0, speed=V0), seed=0)
    for _ in range(30):
        p.step(0.1)
        assert p.beta == 0.0 and p.yaw_rate == 0.0 and p.y_pos == 0.0
    assert p.speed == pytest.approx(V0, rel=0.01)
    assert abs(p.speed - V0) < 0.01


def test_linear_yaw_rate_gain(table1):
    """0.5 deg step at 13.9 m/s: r / delta within 5 % of v / (l + K v^2) = 6.73 1/s."""
    p = Plant(table1, make_maneuver("step-steer", amplitude_deg=0.5, speed=V0), seed=0)
    p.run(3.0)
    gain = p.yaw_rate / math.radians(0.5)
    v = table1.vehicle
    assert gain == pytest.approx(v.yaw_rate_gain(p.speed), rel=0.05)
    assert gain == pytest.approx(6.73, rel=0.05)
    assert abs(p.aux().ay - p.speed * p.yaw_rate) < 0.02      # steady turn: a_y = v psi_dot


@pytest.mark.parametrize("sign", [1, -1])
def test_ramp_steer_lifts_at_quasi_static_threshold(table1, sign):
    """Slowly increasing steer, rigid body: a rear wheel lifts at a_y within 1 % of
    g b l_f / (2 h l) = 5.195 (compliant body: tests/plant_sim/test_roll_compliance.py)."""
    rigid = table1.with_changes(vehicle={"roll_stiffness": math.inf})
    p = run_until_lift(Plant(rigid, make_maneuver("ramp-steer", amplitude_deg=sign * 8.0), seed=0), 10.0)
    assert table1.vehicle.a_y_lift_centred == pytest.approx(5.195, abs=1e-3)
    assert p.stats["first_lift_side"] == ("left" if sign > 0 else "right")   # the inner wheel
    assert p.stats["ay_at_first_lift"] == pytest.approx(sign * 5.195, rel=0.01)


def test_offset_cog_static_ri_and_lift_thresholds_move_as_eq26(loaded):
    loaded = loaded.with_changes(vehicle={"roll_stiffness": math.inf})
    v = loaded.vehicle
    p = Plant(loaded, make_maneuver("constant", amplitude_deg=0.0), seed=0)
    ri_static = v.l * (v.b_r - v.b_l) / (v.b * v.l_f)
    assert p.truth().ri == pytest.approx(ri_static, abs=1e-12)
    p.run(1.0)
    assert p.truth().ri == pytest.approx(ri_static, abs=0.01)   # pulls slightly: unequal rear loads
    lifts = {}
    for sign, side in ((1, "left"), (-1, "right")):
        q = run_until_lift(Plant(loaded, make_maneuver("ramp-steer", amplitude_deg=sign * 8.0), seed=0), 10.0)
        assert q.stats["first_lift_side"] == side
        lifts[side] = q.stats["ay_at_first_lift"]
        # eq. (26) with RI = -1 (left wheel up) or +1 (right wheel up)
        assert lifts[side] == pytest.approx(v.a_y_lift(side), rel=0.03)
    # the passenger on the left makes the right turn the dangerous one
    assert abs(lifts["right"]) < 0.7 * lifts["left"]


def test_mirror_symmetry_to_1e9(table1):
    """Steering left and right give mirrored states, through lift and touchdown."""
    a = Plant(table1, make_maneuver("dlc", amplitude_deg=DLC_DEFAULT_AMPLITUDE), seed=0)
    b = Plant(table1, make_maneuver("dlc", amplitude_deg=-DLC_DEFAULT_AMPLITUDE), seed=0)
    odd = (VY, R, PSI, Y, PHI, PHI_D, ROLL, ROLL_D, ALPHA_F)
    for _ in range(60):
        a.step(0.1)
        b.step(0.1)
        xa, xb = a.x, b.x
        for i in range(len(xa)):
            if i in odd:
                assert xa[i] == pytest.approx(-xb[i], abs=1e-9)
            elif i == W_RL:
                assert xa[i] == pytest.approx(xb[W_RR], abs=1e-9)
            elif i == W_RR:
                assert xa[i] == pytest.approx(xb[W_RL], abs=1e-9)
            elif i in (ALPHA_RL, ALPHA_RR):
                assert xa[i] == pytest.approx(-xb[ALPHA_RL + ALPHA_RR - i], abs=1e-9)
            else:
                assert xa[i] == pytest.approx(xb[i], abs=1e-9)
        assert a.contact == -b.contact
    assert a.stats["lift_count"] > 0                                 # the run did lift


def test_braking_right_rear_yaws_clockwise_and_slows(table1):
    ref = Plant(table1, make_maneuver("constant", amplitude_deg=0.0), seed=0)
    p = Plant(table1, make_maneuver("constant", amplitude_deg=0.0), seed=0)
    p.apply_brake_demand(0.0, 3.0)                                   # below lock (~4.7 bar)
    p.run(0.3)
    assert p.brake_pressures[1] > 2.0
    assert p.aux().mz < 0.0                                          # clockwise yaw moment
    p.run(1.0)
    ref.run(1.0)
    assert p.yaw_rate < -1e-3 and p.psi < 0.0
    assert p.speed < ref.speed - 0.2
    assert p.x[W_RR] > 0.5 * p.x[W_RL]                               # still rolling


def test_enough_pressure_locks_the_wheel_and_its_lateral_force_collapses(table1):
    p = Plant(table1, make_maneuver("constant", amplitude_deg=1.5), seed=0)
    p.run(1.5)
    fy_before = p.aux().fy_rr
    assert fy_before > 500.0
    p.apply_brake_demand(0.0, 40.0)
    p.run(1.8)
    aux = p.aux()
    assert p.x[W_RR] == 0.0                                          # locked (no ABS)
    assert aux.kappa_rr == pytest.approx(-1.0)
    assert abs(aux.fy_rr) < 0.25 * fy_before
    assert aux.fx_rr < -0.8 * table1.tire.mu * aux.fz_rr             # sliding friction


def test_kinetic_energy_never_increases_without_drive_or_brakes(table1):
    cfg = table1.with_changes(driver={"throttle": "off"})
    p = Plant(cfg, make_maneuver("dlc", amplitude_deg=3.0), seed=0)
    e = p.kinetic_energy
    e0 = e
    for _ in range(4000):
        p._substep()
        e1 = p.kinetic_energy
        assert e1 <= e * (1 + 1e-12)
        e = e1
    assert e < 0.97 * e0


ROLL_VARIANTS = [(k, c) for k in (0.7, 1.0, 1.3) for c in (0.5, 1.0, 3.0)]   # x the file's K, C


@pytest.mark.parametrize("k,c", ROLL_VARIANTS)
def test_step_steer_outcomes_across_roll_compliance(table1, k, c):
    """Sensitivity, not a pin: roll stiffness and damping are estimates (K +-30 %, C from
    zeta ~0.05 to ~0.3). Across that range a step steer at 13.9 m/s must order its outcomes
    with amplitude (no lift, then lift, then rollover, never back), must lift no later than
    the rigid body does, and a rollover must pass the tipping axis's critical angle."""
    v = table1.vehicle
    cfg = table1.with_changes(vehicle={"roll_stiffness": k * v.roll_stiffness, "roll_damping": c * v.roll_damping})
    rigid = table1.with_changes(vehicle={"roll_stiffness": math.inf})
    rank = {OUTCOME_NO_LIFT: 0, OUTCOME_LIFT: 1, OUTCOME_ROLLED: 2}

    def outcome(vehicle, A):
        p = Plant(vehicle, make_maneuver("step-steer", amplitude_deg=A, duration=5.0), seed=0)
        p.run(5.0)
        if p.rolled_over:   # critical angle atan(d / h) = 0.47 rad, less with the body rolled outward
            assert p.stats["max_roll"] >= 0.40
        return rank[p.outcome]

    amps = (1.5, 2.0, 2.5, 2.9, 3.3, 3.8)
    seen = [outcome(cfg, A) for A in amps]
    assert seen == sorted(seen) and seen[0] == 0 and seen[-1] == 2
    onset = next(A for A, o in zip(amps, seen) if o >= 1)
    assert outcome(rigid, onset) <= 1 and all(outcome(rigid, A) == 0 for A in amps if A < onset)


def test_default_dlc_lifts_and_rolls_in_the_compliant_band(table1):
    """The paper's DLC at 13.9 m/s, no controller: 2.6 deg stays down, 3.2 deg lifts a wheel
    and touches down (first the left: the first steer is to the left), 3.6 deg rolls over."""
    outcomes = {}
    for A in (2.6, 3.2, 3.6):
        p = Plant(table1, make_maneuver("dlc", amplitude_deg=A, speed=V0), seed=0)
        p.run(p.maneuver.duration)
        outcomes[A] = p
    assert outcomes[2.6].outcome == OUTCOME_NO_LIFT
    assert outcomes[3.2].outcome == OUTCOME_LIFT and outcomes[3.2].stats["first_lift_side"] == "left"
    assert 0.005 < outcomes[3.2].stats["max_lift_height"] < 0.2
    assert outcomes[3.6].outcome == OUTCOME_ROLLED


def test_derivatives_is_pure_and_accepts_sequences(table1):
    import numpy as np

    from plant_sim.dynamics import ModelParams, initial_state

    mp = ModelParams.from_config(table1)
    x = initial_state(V0, mp)
    u = Inputs(0.02, 20.0, 20.0, 0.0, 5.0, 0)
    d1 = derivatives(x, u, mp)
    d2 = derivatives(list(x), u, mp)
    assert np.array_equal(x, initial_state(V0, mp))
    assert d1 == d2 and all(math.isfinite(v) for v in d1)


def test_standstill_is_safe(table1):
    """Braking to a stop: no NaN, no reversing, wheels locked."""
    p = Plant(table1, make_maneuver("constant", amplitude_deg=0.0, speed=5.0), seed=0)
    p.apply_brake_demand(60.0, 60.0)
    p.run(4.0)
    assert all(math.isfinite(v) for v in p.x)
    assert p.speed < 0.05 and p.x[VX] >= -1e-6


def test_a_wet_road_is_invisible_in_the_first_30_ms_of_a_steer(table1):
    """Why a friction estimate cannot gate a pulse at the onset of a fishhook (docs/control.md
    section 6): the Magic Formula's cornering stiffness B C D does not depend on mu, so for
    the first 30 ms of a 45 deg/s steer at 13.9 m/s (a_y < 1.5 m/s^2) the tyres on mu 0.5
    and 0.9 give the same a_y within 3 sigma of the accelerometer's noise (0.05 m/s^2 RMS;
    within 1 sigma for 20 ms); 60 ms in, the wet road falls short by more than 10 sigma. The causal oracle's first-lobe
    pulse starts within 50 ms of the steer."""
    man = make_maneuver("fishhook", amplitude_deg=3.2, speed=V0)
    t0 = next(k * 0.001 for k in range(2000) if man.delta(k * 0.001) != 0.0)
    runs = {}
    for mu in (0.9, 0.5):
        p = Plant(table1.with_changes(tire={"mu": mu}), make_maneuver("fishhook", amplitude_deg=3.2, speed=V0),
                  seed=0)
        p.step(t0)
        ay = []
        for _ in range(6):
            p.step(0.01)
            ay.append(p.truth().ay)
        runs[mu] = ay
    early = [abs(d - w) for d, w in zip(runs[0.9][:3], runs[0.5][:3])]
    assert max(early[:2]) < 0.05 and max(early) < 3 * 0.05 and runs[0.9][2] > 1.0           # a_y well under way, the roads alike
    assert runs[0.9][5] - runs[0.5][5] > 10 * 0.05                # 60 ms in: the wet road shows
