"""Magic Formula tyres: Table I stiffness at static load, peak mu F_z, combined slip, no NaN."""
import math

from hypothesis import given, settings, strategies as st
import pytest

from plant_sim.dynamics import ModelParams
from plant_sim.tire import combined_forces, pure_lateral, pure_longitudinal, slips, wheel_forces


@pytest.fixture(scope="module")
def mp(table1):
    return ModelParams.from_config(table1)


def _slope(f, h=1e-6):
    return (f(h) - f(-h)) / (2 * h)


def test_cornering_stiffness_is_table1_at_static_load(table1, mp):
    fzf, fzl, _ = table1.vehicle.static_loads
    assert _slope(lambda a: pure_lateral(a, fzf, mp.tire_f)) == pytest.approx(120000.0, rel=1e-6)
    assert _slope(lambda a: pure_lateral(a, fzl, mp.tire_r)) == pytest.approx(155000.0 / 2, rel=1e-6)


def test_cornering_stiffness_scales_with_load(table1, mp):
    fz0 = table1.vehicle.static_loads[1]
    c = [_slope(lambda a, z=z: pure_lateral(a, z * fz0, mp.tire_r)) for z in (0.5, 1.0, 1.5, 2.0)]
    assert c[0] < c[1] < c[2] < c[3]                  # grows with load ...
    assert c[3] < 2 * c[1]                            # ... less than linearly (load sensitivity)
    q = table1.tire.load_sensitivity
    assert c[3] == pytest.approx(77500 * 2 * (1 - q), rel=1e-6)


def test_peak_force_is_mu_fz(table1, mp):
    mu = table1.tire.mu
    for fz in (500.0, 2000.0, 4000.0):
        fy = max(pure_lateral(a * 1e-3, fz, mp.tire_r) for a in range(1, 400))
        fx = max(pure_longitudinal(k * 1e-3, fz, mp.tire_r) for k in range(1, 1000))
        assert fy == pytest.approx(mu * fz, rel=2e-3)
        assert fx == pytest.approx(mu * fz, rel=2e-3)


def test_braking_eats_lateral_grip_and_lock_collapses_it(mp):
    fz, alpha = 2000.0, 0.04
    fy_free = combined_forces(0.0, alpha, fz, mp.tire_r)[1]
    fy_brake = combined_forces(-0.1, alpha, fz, mp.tire_r)[1]
    fx_lock, fy_lock = combined_forces(-1.0, alpha, fz, mp.tire_r)
    assert 0 < fy_brake < 0.8 * fy_free
    assert abs(fy_lock) < 0.15 * fy_free              # a locked wheel slides: lateral force collapses
    assert fx_lock < -0.8 * 0.9 * fz                  # ... almost all its friction is longitudinal
    assert math.hypot(fx_lock, fy_lock) <= 0.9 * fz * (1 + 1e-9)


def test_wheel_lifted_transmits_nothing(mp):
    assert combined_forces(0.1, 0.1, 0.0, mp.tire_r) == (0.0, 0.0)
    assert combined_forces(0.1, 0.1, -5.0, mp.tire_r) == (0.0, 0.0)


finite = st.floats(min_value=-100, max_value=100, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(vx=finite, vy=finite, omega=st.floats(min_value=0, max_value=500), fz=st.floats(min_value=0, max_value=2e4))
def test_no_nan_anywhere_and_friction_bounded(mp, vx, vy, omega, fz):
    k, a = slips(vx, vy, omega, 0.2, 3.0)
    fx, fy = combined_forces(k, a, fz, mp.tire_r)
    assert all(math.isfinite(v) for v in (k, a, fx, fy))
    assert math.hypot(fx, fy) <= 0.9 * fz * (1 + 1e-9) + 1e-9
    # the fused hot-path version is exactly slips() + combined_forces()
    assert wheel_forces(vx, vy, omega, fz, mp.tire_r, 0.2, 3.0) == (fx, fy, k, a)


def test_slips_at_rest_and_at_lock():
    assert slips(0.0, 0.0, 0.0, 0.2, 3.0) == (0.0, 0.0)
    k, a = slips(13.9, 0.0, 0.0, 0.2, 3.0)
    assert k == -1.0 and a == 0.0                     # locked wheel: kappa = -1
    k, a = slips(0.01, 0.5, 0.0, 0.2, 3.0)
    assert math.isfinite(k) and abs(a) < math.pi / 2


def test_forces_oppose_slip_so_tyres_only_dissipate(mp):
    for k, a in ((0.05, 0.02), (-0.3, -0.1), (-1.0, 0.3), (0.2, -0.05)):
        fx, fy = combined_forces(k, a, 2000.0, mp.tire_r)
        assert fx * k >= 0 and fy * a >= 0
