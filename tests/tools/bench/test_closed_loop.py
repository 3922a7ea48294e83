"""Closed loop on the virtual bus: the demo scenario, determinism, hil with threads."""
import json
import subprocess
import sys
from dataclasses import replace

import pytest

from tools.bench.closed_loop import SimConfig, run_closed_loop
from tools.logs.logio import format_candump_line

DEMO = SimConfig(maneuver="dlc", speed=13.9, seed=0)
COMPARE = ("peak_abs_ri_true", "peak_abs_ri_est", "ri_rmse", "beta_rmse_rad", "wheel_lift_s", "rolled_over",
           "min_speed_mps", "max_brake_bar", "brake_work_bar_s", "max_lateral_deviation_m", "deadline_misses",
           "frames_rejected")


@pytest.fixture(scope="module")
def demo_runs():
    off = run_closed_loop(replace(DEMO, law="off"))
    ref = (off.series.x, off.series.y)
    return {"off": off,
            "paper": run_closed_loop(replace(DEMO, law="paper"), reference_path=ref),
            "threshold": run_closed_loop(replace(DEMO, law="threshold"), reference_path=ref)}


def test_uncontrolled_demo_lifts_a_wheel(demo_runs):
    m = demo_runs["off"].metrics
    assert m["peak_abs_ri_true"] >= 1.0
    assert m["wheel_lift_s"] > 0.1
    assert m["max_brake_bar"] == 0.0 and m["brake_work_bar_s"] == 0.0


def test_a_law_prevents_the_lift(demo_runs):
    ok = [law for law in ("paper", "threshold")
          if demo_runs[law].metrics["wheel_lift_s"] == 0.0 and demo_runs[law].metrics["peak_abs_ri_true"] <= 0.9]
    assert ok, {law: (r.metrics["wheel_lift_s"], r.metrics["peak_abs_ri_true"]) for law, r in demo_runs.items()}


def test_controlled_runs_brake_and_status_flows(demo_runs):
    for law in ("paper", "threshold"):
        r = demo_runs[law]
        assert r.metrics["max_brake_bar"] > 1.0, law
        # one RcuStatus per Sync: the RCU ran every cycle
        assert len(r.series.ri_control) == len(r.series.t), law


def test_estimate_tracks_truth_in_the_uncontrolled_run(demo_runs):
    m = demo_runs["off"].metrics
    assert m["ri_rmse"] < 0.15
    assert m["beta_rmse_rad"] < 0.01  # about 0.6 deg, on the ground


def _log_bytes(res) -> bytes:
    return "".join(format_candump_line(f) for f in res.frames).encode()


def test_same_seed_same_frames_different_seed_different_noise():
    cfg = SimConfig(maneuver="dlc", duration=2.0, law="threshold", seed=5)
    a, b = run_closed_loop(cfg), run_closed_loop(cfg)
    assert _log_bytes(a) == _log_bytes(b)
    c = run_closed_loop(replace(cfg, seed=6))
    assert _log_bytes(a) != _log_bytes(c)


def test_sim_cli_log_is_byte_identical(tmp_path):
    def sim(name):
        p = tmp_path / name
        subprocess.run([sys.executable, "-m", "tools.cli", "sim", "--duration", "1.5", "--seed", "2",
                        "--log", str(p), "--json"], check=True, capture_output=True)
        return p.read_bytes()
    assert sim("a.log") == sim("b.log")


def test_hil_on_virtual_threads_lockstep_equals_sim():
    cfg = SimConfig(maneuver="dlc", duration=2.5, law="paper", seed=1)
    sim = run_closed_loop(cfg)
    out = subprocess.run([sys.executable, "-m", "tools.cli", "hil", "--interface", "virtual", "--clock", "lockstep",
                          "--duration", "2.5", "--law", "paper", "--seed", "1", "--json"],
                         check=True, capture_output=True, text=True, timeout=300)
    hil = json.loads(out.stdout)
    assert hil["hil"]["nodes"] == "threads"
    ref = run_closed_loop(replace(cfg, law="off"))
    sim_ref = run_closed_loop(cfg, reference_path=(ref.series.x, ref.series.y))
    for k in COMPARE:
        assert hil[k] == sim_ref.metrics[k], k
    assert sim.metrics["frames"] == hil["frames"]


def test_mu_is_the_road_under_the_plant_not_the_rcus_calibration():
    # a wet road (mu 0.5) caps a_y near mu g: the open-loop dlc that lifts a wheel on the dry
    # road slides instead; the RCU's calibration keeps its own mu (it is not told the road)
    dry = run_closed_loop(SimConfig(maneuver="dlc", amplitude_deg=3.5, duration=3.0, law="off"))
    wet = run_closed_loop(SimConfig(maneuver="dlc", amplitude_deg=3.5, duration=3.0, law="off", mu=0.5))
    assert dry.metrics["wheel_lift_s"] > 0
    assert wet.metrics["wheel_lift_s"] < dry.metrics["wheel_lift_s"]
    from plant_sim.params import load_vehicle
    assert load_vehicle(None, 0.5).tire.mu == 0.5 and load_vehicle(None, 0.5).source == load_vehicle().source
