"""The predictive law in the full closed loop (plant node, RCU, every frame on the bus):
issue 12's dlc bars that it meets, and nothing at all on a straight road."""
from dataclasses import replace

import pytest

from tools.bench.closed_loop import SimConfig, run_closed_loop

DLC = SimConfig(maneuver="dlc", speed=13.9, seed=0, law="predictive")


@pytest.fixture(scope="module")
def dlc_runs():
    return {law: run_closed_loop(replace(DLC, law=law)).metrics for law in ("predictive", "paper", "off")}


def _severity(m: dict) -> int:
    return 2 if m["rolled_over"] else (1 if m["wheel_lift_s"] > 0 else 0)


def test_dlc_better_than_open_loop_keeps_speed_at_a_fraction_of_the_paper_laws_brake_work(dlc_runs):
    """Open loop rolls over at 3.5 deg (compliant plant); the law keeps it on its wheels
    (the causal limit cannot avoid a short lift there), speed loss <= 3 m/s, at most a
    quarter of the paper law's brake work."""
    m, off = dlc_runs["predictive"], dlc_runs["off"]
    assert off["rolled_over"] and not m["rolled_over"]
    assert m["min_speed_mps"] >= 10.9                       # speed loss <= 3 m/s
    assert m["brake_work_bar_s"] <= 0.25 * dlc_runs["paper"]["brake_work_bar_s"]
    assert m["brake_work_bar_s"] > 0.0                      # it did act


@pytest.mark.slow
def test_straight_road_20_s_brake_work_exactly_zero():
    m = run_closed_loop(replace(DLC, maneuver="constant", amplitude_deg=0.0, duration=20.0)).metrics
    assert m["brake_work_bar_s"] == 0.0 and m["max_brake_demand_bar"] == 0.0


def test_gentle_lane_change_brakes_nothing():
    """A 1.5 deg dlc at 13.9 m/s (peak |RI| about 0.45 open loop): no pulse."""
    m = run_closed_loop(replace(DLC, amplitude_deg=1.5)).metrics
    assert m["brake_work_bar_s"] == 0.0


@pytest.mark.parametrize("speed,amplitude", [(13.9, 1.43), (20.0, 1.06)])
def test_sub_onset_fishhook_stays_on_its_wheels(speed, amplitude):
    """Fishhooks just below the open-loop lift onset (0.95 x): open loop keeps every wheel
    down, so must the law -- a pulse there plus the roll mode in the counter-steer lifted a
    wheel at a_y of 1-2 m/s^2 before the prediction knew the roll mode."""
    cfg = replace(DLC, maneuver="fishhook", speed=speed, amplitude_deg=amplitude)
    off = run_closed_loop(replace(cfg, law="off")).metrics
    m = run_closed_loop(cfg).metrics
    assert _severity(off) == 0 and _severity(m) == 0


@pytest.mark.parametrize("maneuver,speed,amplitude", [("fishhook", 8.0, 10.0), ("dlc", 16.0, 3.1)])
def test_a_lifted_wheel_is_brought_down_where_open_loop_rolls_over(maneuver, speed, amplitude):
    """Above open loop's rollover onset (fishhook 8 m/s: 8.02 deg; dlc 16 m/s: 2.59 deg; the plan search alone rolls over at both) a
    wheel lifts under the law too, and the lift recovery (outer wheel at 3/4 of its friction
    once |RI| >= 1) ends the lift before it becomes a rollover, keeping most of the speed
    (the paper law's 13.9 -> 2.6 m/s is what it must not do)."""
    cfg = replace(DLC, maneuver=maneuver, speed=speed, amplitude_deg=amplitude)
    off = run_closed_loop(replace(cfg, law="off")).metrics
    m = run_closed_loop(cfg).metrics
    assert off["rolled_over"] and m["wheel_lift_s"] > 0 and not m["rolled_over"]
    assert m["min_speed_mps"] >= 0.7 * speed


@pytest.mark.parametrize("speed,amplitude", [(13.9, 1.8), (8.0, 2.9)])
def test_an_onset_pulse_keeps_a_fishhook_on_its_wheels_where_open_loop_lifts(speed, amplitude):
    """Above open loop's lift onset (13.9 m/s: 1.51 deg; 8 m/s at 2.9 deg, 0.98 x its onset,
    the law without the pulse lifted there) the onset pulse on the first lobe's outer wheel
    keeps every wheel down: less yaw and roll energy for the counter-steer to swing across."""
    cfg = replace(DLC, maneuver="fishhook", speed=speed, amplitude_deg=amplitude)
    m = run_closed_loop(cfg).metrics
    assert _severity(m) == 0 and m["brake_work_bar_s"] > 0
    if speed > 10:
        assert _severity(run_closed_loop(replace(cfg, law="off")).metrics) == 1
