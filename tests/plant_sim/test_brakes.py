"""Hydraulics: dead time, ~50 ms lag, rate and pressure limits; stuck-actuator hook."""
import math

import pytest

from plant_sim.brakes import BrakeHydraulics, brake_torque
from plant_sim.params import BrakeParams

DT = 0.001


def _step_response(params, demand, t_end):
    h = BrakeHydraulics(params, DT)
    h.demand(demand, 0.0)
    out = []
    for _ in range(int(round(t_end / DT))):
        out.append(h.step()[0])
    return out


def test_dead_time_then_first_order_lag():
    p = BrakeParams(dead_time=0.02, tau=0.05, rate_limit=1e5, p_max=200)
    y = _step_response(p, 10.0, 0.5)
    assert max(y[:20]) == 0.0 and y[20] > 0.0                       # nothing for 20 ms
    # 63 % one tau after the dead time
    assert y[20 + 50 - 1] == pytest.approx(10 * (1 - math.exp(-1)), rel=0.02)
    assert y[-1] == pytest.approx(10.0, rel=1e-3)


def test_rate_and_pressure_limit():
    p = BrakeParams(dead_time=0.0, tau=0.01, rate_limit=500.0, p_max=120.0)
    y = _step_response(p, 300.0, 0.5)
    assert max(b - a for a, b in zip([0.0] + y, y)) <= 500.0 * DT + 1e-12
    assert y[-1] == pytest.approx(120.0)
    assert max(y) <= 120.0


def test_release_follows_the_same_dynamics_and_never_goes_negative():
    h = BrakeHydraulics(BrakeParams(), DT)
    h.demand(50, 50)
    for _ in range(500):
        h.step()
    h.demand(0, 0)
    ys = [h.step()[0] for _ in range(600)]
    ys = ys[20:]                                   # after the dead time
    assert all(b <= a + 1e-12 for a, b in zip(ys, ys[1:])) and min(ys) >= 0.0
    assert ys[-1] < 0.1


def test_stuck_side():
    h = BrakeHydraulics(BrakeParams(), DT)
    h.demand(30, 30)
    for _ in range(300):
        h.step()
    h.stick("left")
    stuck_at = h.left
    h.demand(0, 0)
    for _ in range(500):
        h.step()
    assert h.left == stuck_at and h.right < 0.1
    with pytest.raises(ValueError):
        h.stick("middle")


def test_brake_torque_is_380_P_R():
    assert brake_torque(10.0, 380.0, 0.2) == pytest.approx(760.0)
    assert brake_torque(-3.0, 380.0, 0.2) == 0.0
