"""The oracle: schedules, the causal bound, and a search that cannot do worse than no braking."""
import subprocess
import sys

import pytest

from tools.bench import oracle as o

CASE = o.Case("dlc", 13.9, 3.5)


def test_schedule_is_one_rectangular_pulse_per_wheel():
    s = o.Schedule(left=(1.0, 5.0, 0.3), right=(2.0, 7.0, 0.1))
    assert s.demand(0.99) == (0.0, 0.0)
    assert s.demand(1.0) == (5.0, 0.0) and s.demand(1.29) == (5.0, 0.0) and s.demand(1.31) == (0.0, 0.0)
    assert s.demand(2.05) == (0.0, 7.0)
    assert o.Schedule.from_vector(s.as_vector()) == s


def test_steering_start_of_the_dlc():
    assert o.steering_start(CASE) == pytest.approx(1.0, abs=0.002)


def test_no_braking_is_the_open_loop_plant():
    from plant_sim.maneuvers import make_maneuver
    from plant_sim.simulation import Plant

    out = o.evaluate(CASE, o.Schedule())
    m = make_maneuver("dlc", amplitude_deg=3.5, speed=13.9)
    plant = Plant(None, m, seed=0).run(m.duration)
    assert out.lifted and out.brake_work_bar_s == 0.0         # 3.5 deg lifts open loop
    assert out.rolled_over == plant.rolled_over
    assert out.peak_abs_ri == plant.stats["max_abs_ri"]
    assert out.lift_time_s == pytest.approx(plant.stats["lift_time_total"], abs=0.011)


def test_causal_search_never_brakes_before_the_steer_and_beats_no_braking():
    best = o.optimise(CASE, "causal", max_evaluations=8)
    t0 = o.steering_start(CASE)
    assert best.schedule.left[0] >= t0 - 1e-12 and best.schedule.right[0] >= t0 - 1e-12
    assert best.cost <= o.cost(CASE, o.evaluate(CASE, o.Schedule()))
    assert best.evaluations >= 8


def test_bad_speeds_is_a_usage_error():
    r = subprocess.run([sys.executable, "-m", "tools.bench.oracle", "--speeds", "fast"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--speeds" in r.stderr and "Traceback" not in r.stderr
