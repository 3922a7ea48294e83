"""Hot-path shortcuts agree with the readable reference functions."""
import pytest

from plant_sim.brake_unit import FAULT_ACTUATOR_LEFT, BrakeUnit
from plant_sim.brakes import BrakeHydraulics
from plant_sim.dynamics import Inputs, ModelParams, evaluate, initial_state
from plant_sim.params import BrakeParams
from plant_sim.vertical_loads import ground_loads


@pytest.mark.parametrize("veh", ["table1", "loaded"])
@pytest.mark.parametrize("ax,roll,roll_rate", [(0.0, 0.0, 0.0), (-2.0, 0.01, 0.1), (1.0, -0.02, -0.3)])
def test_loads_in_the_derivatives_are_ground_loads_of_the_roll_moment(request, veh, ax, roll, roll_rate):
    cfg = request.getfixturevalue(veh)
    mp = ModelParams.from_config(cfg)
    x = initial_state(13.9, mp)
    x[11], x[12], x[14] = ax, roll, roll_rate
    aux = evaluate(x, Inputs(), mp)[1]
    mx = mp.roll_K * roll + mp.roll_C * roll_rate
    ref = [max(v, 0.0) for v in ground_loads(ax, mx, mp.geo)]
    assert [aux.fz_f, aux.fz_rl, aux.fz_rr] == pytest.approx(ref, rel=1e-12)


def test_idle_fast_path_of_the_hydraulics_changes_nothing():
    p = BrakeParams()
    a, b = BrakeHydraulics(p, 0.001), BrakeHydraulics(p, 0.001)
    b._idle_steps = -10**9          # never take the fast path
    seq = [0.0] * 50 + [20.0] * 100 + [0.0] * 300 + [5.0] * 3 + [0.0] * 200
    for d in seq:
        a.demand(d, d / 2)
        b.demand(d, d / 2)
        assert a.step() == b.step()


def test_stuck_actuator_raises_its_fault_bit():
    h = BrakeHydraulics(BrakeParams(), 0.001)

    class Dec:  # no frames needed here
        pass

    bu = BrakeUnit(BrakeParams(), h, decoder=Dec())
    bu.last_valid_t = 10.0          # pretend commands keep arriving
    bu.cmd_left = bu.cmd_right = 30.0
    t = 0.0
    for _ in range(300):
        bu.update(t)
        h.step()
        t += 0.001
    bu.inject_stuck("left")
    bu.cmd_left = bu.cmd_right = 0.0
    for _ in range(800):
        bu.update(t)
        h.step()
        t += 0.001
    assert bu.faults(t) & FAULT_ACTUATOR_LEFT and not bu.faults(t) & 0x8
    assert h.left > 20.0 and h.right < 0.5
