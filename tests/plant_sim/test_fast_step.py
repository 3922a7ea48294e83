"""The plant's fast step (plant_sim.fast_step) against the readable reference,
contact_events(rk4_step(derivatives)): per step on random and corner-case states in
every contact mode, and over whole runs through Plant(fast=True / False).

The fast path is the same Python source compiled by numba (LLVM, no fast-math: no
reassociation, no fused multiply-add contraction), so it performs the same IEEE-754
operations in the same order and calls the same libm functions; the results are
therefore compared BIT FOR BIT, per step and over whole runs (a replay log recorded with
either path must match). If a numba or libm upgrade ever changed a last bit, the
fallback bar would be 1e-12 relative per step; these tests would say so first."""
import math
import random

import numpy as np
import pytest

from plant_sim.dynamics import (CONTACT_ALL, CONTACT_LEFT_UP, CONTACT_RIGHT_UP, EVENT_NAMES, PHI, PHI_D, W_RL, W_RR,
                                Inputs, ModelParams, contact_events, derivatives, initial_state)
from plant_sim.fast_step import make_step
from plant_sim.integrator import rk4_step
from plant_sim.maneuvers import make_maneuver
from plant_sim.simulation import Plant
from plant_sim.tire import tire_constants

H = 0.001


def reference_step(x, u, p, h=H):
    return contact_events(rk4_step(derivatives, x, u, p, h), u.contact, p)


def assert_same_step(fast, ref):
    xf, cf, rf, ef, rif = fast
    xr, cr, rr, er, rir = ref
    assert (cf, bool(rf), ef) == (cr, bool(rr), er)
    assert np.array_equal(xf, xr) and rif == rir          # bit for bit


def curved_tyres(mp):
    """The same vehicle with E_y != 0 (the curvature branch of the lateral Magic Formula)."""
    def tc(t, E_y):
        return tire_constants(t.C_alpha0, t.Fz0, t.mu, t.C_y, E_y, t.B_x, t.C_x, t.E_x, t.q)
    return mp._replace(tire_f=tc(mp.tire_f, -0.5), tire_r=tc(mp.tire_r, 0.4))


@pytest.fixture(params=["table1", "loaded", "table1_curved"])
def mp(request):
    name = request.param
    cfg = request.getfixturevalue(name.replace("_curved", ""))
    p = ModelParams.from_config(cfg)
    return curved_tyres(p) if name.endswith("_curved") else p


def random_case(rng, p):
    contact = rng.choice((CONTACT_ALL, CONTACT_ALL, CONTACT_LEFT_UP, CONTACT_RIGHT_UP))
    vx = rng.choice((rng.uniform(0.0, 25.0), rng.uniform(0.0, 3.0), 0.0))     # incl. below v_low
    x = initial_state(vx, p)
    x[1] = rng.gauss(0.0, 0.5)
    x[2] = rng.gauss(0.0, 0.4)
    x[3] = rng.uniform(-4.0, 4.0)
    x[4], x[5] = rng.uniform(-100, 100), rng.uniform(-100, 100)
    for i in (6, 7, 8):                      # rolling, slipping, locked, near-locked
        x[i] = rng.choice((x[i] * rng.uniform(0.5, 1.5), 0.0, rng.uniform(0.0, 0.6)))
    if contact != CONTACT_ALL:
        x[PHI] = contact * rng.choice((rng.uniform(0.0, 0.7), rng.uniform(-1e-4, 1e-4)))
        x[PHI_D] = rng.gauss(0.0, 2.0)
    x[11], x[12] = rng.gauss(0.0, 4.0), rng.gauss(0.0, 6.0)
    x[13], x[14] = rng.gauss(0.0, 20.0), rng.gauss(0.0, 40.0)
    pl = rng.choice((0.0, 0.0, rng.uniform(0.0, 200.0)))
    pr = rng.choice((0.0, 0.0, rng.uniform(0.0, 200.0)))
    td = rng.choice((0.0, rng.uniform(0.0, 40.0)))
    u = Inputs(rng.uniform(-0.3, 0.3), td, td, pl, pr, contact)
    return x, u


def test_random_steps_agree_with_reference(mp):
    step = make_step(mp, H)
    rng = random.Random(12345)
    seen = set()
    for _ in range(1500):
        x, u = random_case(rng, mp)
        x_in = x.copy()
        fast = step(x, u)
        assert np.array_equal(x, x_in)       # the input state is not touched
        ref = reference_step(x, u, mp)
        assert_same_step(fast, ref)
        seen.add((u.contact, fast[3], fast[2]))
    # every kind of outcome occurred: lift either side, touchdown, rollover, nothing
    events = {EVENT_NAMES[e] for _, e, _ in seen}
    assert {None, "lift_left", "lift_right", "touchdown"} <= events
    assert any(rolled for _, _, rolled in seen)


@pytest.mark.parametrize("case", ["rolling_straight", "locked_braked", "thrown_up", "lam_clipped",
                                  "lifted_wheel_braked", "standstill", "touchdown_from_right",
                                  "overloaded_front", "overloaded_left", "overloaded_right"])
def test_corner_cases_agree_with_reference(mp, case):
    x = initial_state(13.9, mp)
    u = Inputs(0.0, 15.0, 15.0, 0.0, 0.0, CONTACT_ALL)
    if case == "rolling_straight":           # slips exactly 0: the rho < 1e-9 branch
        pass
    elif case == "locked_braked":            # wheels at 0 held by the brake (Coulomb)
        x[W_RL] = x[W_RR] = 0.0
        u = u._replace(p_rl=150.0, p_rr=200.0, delta=0.05)
    elif case == "thrown_up":                # g + z'' <= 0: nothing presses on the road
        x[PHI], x[PHI_D] = 0.2, 9.0
        u = u._replace(contact=CONTACT_LEFT_UP)
    elif case == "lam_clipped":              # load share along the tipping axis clipped
        x[PHI], x[11], x[12] = -0.1, 40.0, -8.0
        u = u._replace(contact=CONTACT_RIGHT_UP)
    elif case == "lifted_wheel_braked":      # the brake on a wheel in the air
        x[PHI], x[12] = 0.05, 6.0
        u = u._replace(contact=CONTACT_LEFT_UP, p_rl=80.0)
    elif case == "standstill":
        x = initial_state(0.0, mp)
        u = u._replace(p_rl=10.0, p_rr=10.0)
    elif case.startswith("overloaded"):      # load far above static: the B_y floor of each tyre
        x[11], x[12] = {"front": (-150.0, 0.0), "left": (0.0, -80.0), "right": (0.0, 80.0)}[case[11:]]
        u = u._replace(delta=0.1)
    elif case == "touchdown_from_right":
        x[PHI], x[PHI_D], x[12] = -1e-6, 0.05, -2.0
        u = u._replace(contact=CONTACT_RIGHT_UP)
    assert_same_step(make_step(mp, H)(x, u), reference_step(x, u, mp))


def run_pair(cfg, maneuver, steps, brake=None, **kw):
    """Run Plant(fast=True) and Plant(fast=False) side by side; every step identical."""
    a = Plant(cfg, make_maneuver(*maneuver, **kw), seed=0, fast=True)
    b = Plant(cfg, make_maneuver(*maneuver, **kw), seed=0, fast=False)
    assert a.fast and not b.fast
    for k in range(steps):
        if brake is not None:
            d = brake(k)
            a.apply_brake_demand(*d)
            b.apply_brake_demand(*d)
        a._substep()
        b._substep()
        assert np.array_equal(a.x, b.x) and a.contact == b.contact and a.rolled_over == b.rolled_over, f"step {k}"
        if a.rolled_over:
            break
    assert a.events == b.events and a.stats == b.stats and a.outcome == b.outcome
    assert a.truth() == b.truth()
    return a


def test_whole_runs_identical_dlc_lift_and_touchdown(table1):
    a = run_pair(table1, ("dlc",), 6000, amplitude_deg=3.2)
    assert a.outcome == "lift and touchdown" and a.stats["touchdowns"] >= 3


def test_whole_runs_identical_rollover(table1):
    a = run_pair(table1, ("step-steer",), 4000, amplitude_deg=3.3)
    assert a.rolled_over


def test_whole_runs_identical_offset_cog_and_braking_to_lock(loaded):
    # hard braking of the right rear wheel from 1.5 s, released at 3 s: locks, then spins up
    a = run_pair(loaded, ("dlc",), 4000, amplitude_deg=2.5,
                 brake=lambda k: (0.0, 150.0) if 1500 <= k < 3000 else (0.0, 0.0))
    assert a.stats["max_abs_ri"] > 0.0


def test_whole_runs_identical_closed_loop_driver(table1):
    # ISO 3888-1: the preview driver reads position and heading, which the fast path
    # integrates outside its derivative function
    run_pair(table1, ("iso3888-1",), 3000, speed=12.0)


def test_fast_can_be_switched_mid_run(table1):
    a = Plant(table1, make_maneuver("dlc", amplitude_deg=3.5), seed=0)
    b = Plant(table1, make_maneuver("dlc", amplitude_deg=3.5), seed=0, fast=False)
    a.step(1.5)
    a.fast = False
    a.step(1.0)
    a.fast = True
    a.step(1.0)
    b.step(3.5)
    assert np.array_equal(a.x, b.x) and a.stats == b.stats
    assert not math.isnan(a.x[0])


def test_other_physics_step_identical(table1):
    a = Plant(table1, make_maneuver("dlc", amplitude_deg=3.5), seed=0, physics_dt=0.0005)
    b = Plant(table1, make_maneuver("dlc", amplitude_deg=3.5), seed=0, physics_dt=0.0005, fast=False)
    a.step(2.0)
    b.step(2.0)
    assert np.array_equal(a.x, b.x) and a.events == b.events and a.stats["lift_count"] >= 1
