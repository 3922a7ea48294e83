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


def test_targets_judge_lift_and_rollover_apart_and_both_the_speed_loss():
    lifted = o.Outcome(1.0, 0.3, False, 13.0, 2.0)
    rolled = o.Outcome(1.0, 1.2, True, 13.0, 2.0)
    slow = o.Outcome(0.8, 0.0, False, CASE.speed - CASE.speed_loss_max - 0.1, 30.0)
    assert not o.holds(CASE, lifted, "lift") and o.holds(CASE, lifted, "rollover")
    assert not o.holds(CASE, rolled, "lift") and not o.holds(CASE, rolled, "rollover")
    assert not o.holds(CASE, slow, "lift") and not o.holds(CASE, slow, "rollover")
    with pytest.raises(ValueError, match="target"):
        o.holds(CASE, lifted, "tip")


def test_search_stops_at_the_first_schedule_that_holds():
    """Below the open-loop lift onset no braking already holds: one run, no brake."""
    gentle = o.Case("dlc", 13.9, 2.0)
    best = o.optimise(gentle, "causal", max_evaluations=40, stop_at="lift")
    assert best.evaluations == 1 and best.schedule == o.Schedule() and not best.outcome.lifted
    # 3.5 deg rolls over open loop; the first schedule found that prevents it ends the search
    best = o.optimise(CASE, "causal", max_evaluations=60, stop_at="rollover")
    assert not best.outcome.rolled_over and best.outcome.brake_work_bar_s > 0
    assert o.holds(CASE, best.outcome, "rollover")


def test_open_loop_rollover_onset_is_above_the_lift_onset():
    a_lift = o.open_loop_onset(CASE, lo=2.0, hi=5.0, tol=0.05)
    a_roll = o.open_loop_onset(CASE, lo=2.0, hi=5.0, tol=0.05, target="rollover")
    assert 2.7 < a_lift < 3.0 and a_lift < a_roll < 3.55     # compliant plant (plant_sim.maneuvers)


def test_bad_targets_is_a_usage_error():
    r = subprocess.run([sys.executable, "-m", "tools.bench.oracle", "--targets", "lift,tip"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--targets" in r.stderr and "Traceback" not in r.stderr


def test_two_pulses_per_wheel_hold_six_numbers_a_side_and_overlap_at_the_higher_level():
    s = o.Schedule(left=(1.0, 5.0, 0.3, 2.0, 7.0, 0.1), right=(1.2, 3.0, 0.2, 1.25, 6.0, 0.5))
    assert s.demand(1.1) == (5.0, 0.0) and s.demand(1.5) == (0.0, 6.0) and s.demand(1.31) == (0.0, 6.0)
    assert s.demand(1.22) == (5.0, 3.0) and s.demand(1.27) == (5.0, 6.0)   # both right pulses on: the higher
    assert s.demand(2.05) == (7.0, 0.0) and s.demand(2.11) == (0.0, 0.0)
    assert o.Schedule.from_vector(s.as_vector(), pulses=2) == s


def test_the_dlc_loads_each_side_once_before_it_rolls_and_two_pulse_starts_follow_its_peaks():
    """3.5 deg at 13.9 m/s open loop: right wheel loaded in the first lobe (RI < 0), left
    in the second, then the rollover; a wheel with no second peak starts its second pulse
    at level 0 after the first (the search may use it, it need not)."""
    peaks = o._side_peaks(CASE)
    assert len(peaks[-1]) == 1 and len(peaks[1]) == 1 and 1.0 < peaks[-1][0] < peaks[1][0] < 3.0
    assert o._first_peaks(CASE) == {-1: peaks[-1][0], 1: peaks[1][0]}
    t0 = o.steering_start(CASE)
    starts = o._starts(CASE, "causal", t0, pulses=2)
    assert len(starts) == 4 and [x[4] for x in starts] == [0.0, o.SECOND_PULSE_BAR] * 2
    for x in starts:
        assert len(x) == 12 and all(x[i] >= t0 - 1e-12 for i in range(0, 12, 3))
        assert x[4] == x[10] and x[1] > 0 and x[7] > 0
        assert x[3] > x[0] and x[9] > x[6]                      # the second pulse follows the first
    assert [x[:3] + x[6:9] for x in starts[::2]] == o._starts(CASE, "causal", t0)   # one pulse: as before


def test_bad_pulses_is_a_usage_error():
    r = subprocess.run([sys.executable, "-m", "tools.bench.oracle", "--pulses", "0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--pulses" in r.stderr and "Traceback" not in r.stderr
