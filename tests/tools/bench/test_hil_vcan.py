"""HIL on real SocketCAN vcan0 with separate processes, and can-utils as the outside witness.

Marked ``vcan``: they run where vcan0 exists, otherwise inside the trike vcan VM
(tests/conftest.py); under REQUIRE_VCAN=1 (CI) a skip is a failure. Inside the VM
Python is 20-40x slower: nothing here asserts a time.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from tools.bench.closed_loop import SimConfig, run_closed_loop

# frames first: a frame lost by the recorder shows as itself, not as a drifted statistic
COMPARE = ("frames", "peak_abs_ri_true", "peak_abs_ri_est", "ri_rmse", "beta_rmse_rad", "wheel_lift_s", "lift_ay_mps2",
           "rolled_over", "min_speed_mps", "max_brake_bar", "max_brake_demand_bar", "brake_work_bar_s",
           "max_lateral_deviation_m")
TRIKE = [sys.executable, "-m", "tools.cli"]


def _need(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        msg = f"missing {', '.join(missing)} (Debian package can-utils)"
        if os.environ.get("REQUIRE_VCAN", "") not in ("", "0"):
            pytest.fail(msg)
        pytest.skip(msg)


# Liveness bounds only (a hung node fails the test instead of hanging it), never part of a
# result: generous, because the emulated VM on a loaded 2-core host ran one 2 s lock-step
# run in 9.5 to 19 minutes (the hil's own default --timeout of 600 s was hit there).
RUN_LIMIT_S = 3600.0


def _hil(*args: str, timeout: float = RUN_LIMIT_S) -> dict:
    r = subprocess.run(TRIKE + ["hil", "--interface", "socketcan", "--channel", "vcan0", "--json",
                                "--timeout", str(timeout - 60), *args],
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


@pytest.mark.vcan
def test_hil_lockstep_on_vcan_equals_sim(tmp_path):
    hil = _hil("--clock", "lockstep", "--duration", "2", "--seed", "3", "--law", "threshold",
               "--log", str(tmp_path / "hil.log"))
    assert hil["hil"]["nodes"] == "processes"
    cfg = SimConfig(maneuver="dlc", duration=2.0, law="threshold", seed=3)
    ref = run_closed_loop(replace(cfg, law="off"))
    sim = run_closed_loop(cfg, reference_path=(ref.series.x, ref.series.y))
    for k in COMPARE:
        assert hil[k] == sim.metrics[k], (k, hil[k], sim.metrics[k])
    assert hil["frames_rejected"] == 0


@pytest.mark.vcan
def test_hil_real_clock_runs_and_reports_timing_honestly():
    hil = _hil("--clock", "real", "--duration", "3", "--law", "paper")
    h = hil["hil"]
    assert h["clock"] == "real" and h["nodes"] == "processes"
    assert hil["frames"] > 100                      # frames flowed
    assert h["emulated"] == (os.environ.get("TRIKE_IN_VCAN_VM") == "1")
    plant, ctrl = h["plant"], h["controller"]
    # the plant either kept real time or says by how much it did not
    assert "overruns" in plant and "real_time_factor" in plant and plant["real_time_factor"] > 0
    if plant["real_time_factor"] >= 0.9:
        # a bench in real time: the always-on paper law intervened, and commands were matched
        assert hil["max_brake_bar"] > 0
        assert h["latency_sensor_to_cmd"]["samples"] > 0
    else:
        # a bench that is not (the emulated VM runs the plant at a fraction of real time): the
        # RCU's 3-cycle input timeouts and SecOC freshness age are wall-clock facts there, and it
        # must say why it did not control instead of braking on stale inputs
        why = " ".join(str(t[3]) for t in ctrl["transitions"]) + " " + " ".join(ctrl["faults"])
        assert re.search(r"timeout|not valid|SecOC", why, re.IGNORECASE), ctrl


def _forged_brake_cmd() -> str:
    """A third node's BrakeCmd in the right layout with a MAC it cannot compute (random bytes)."""
    from dbc.codec import FrameEncoder, load_contract
    msg = FrameEncoder(load_contract()).encode("BrakeCmd", {"PressureDemandLeft": 150.0})
    data = bytearray(msg.data)
    data[-3:] = os.urandom(3)                        # the 24-bit truncated MAC (SecOC profile 1)
    return f"0A0#{data.hex().upper()}"


def _spoofed_steering() -> str:
    from dbc.codec import FrameEncoder, load_contract
    # a third node's frame: valid CRC, but its own counter and a wrong angle
    msg = FrameEncoder(load_contract()).encode("Steering", {"SteerAngle": 0.5}, counter=9)
    return f"100#{bytes(msg.data).hex().upper()}"


@pytest.mark.vcan
def test_can_utils_witness(tmp_path):
    _need("candump", "cansend", "canplayer")
    dump = tmp_path / "candump.log"
    with open(dump, "wb") as f:
        candump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=f, stderr=subprocess.DEVNULL)
    try:
        hil = subprocess.Popen(TRIKE + ["hil", "--interface", "socketcan", "--channel", "vcan0", "--clock", "real",
                                        "--duration", "4", "--law", "threshold", "--json",
                                        "--timeout", str(RUN_LIMIT_S - 60)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        end = time.monotonic() + RUN_LIMIT_S
        # wait until both nodes talk: Sync from the plant, RcuStatus from the RCU
        while time.monotonic() < end:
            text = dump.read_text(errors="replace")
            if " 080#" in text and " 300#" in text:
                break
            assert hil.poll() is None, hil.communicate()[1][-3000:]
            time.sleep(0.2)
        for _ in range(3):
            subprocess.run(["cansend", "vcan0", _forged_brake_cmd()], check=True)
            subprocess.run(["cansend", "vcan0", _spoofed_steering()], check=True)
            time.sleep(0.05)
        out, err = hil.communicate(timeout=RUN_LIMIT_S)
        assert hil.returncode == 0, err[-3000:]
    finally:
        time.sleep(0.5)
        candump.terminate()
        candump.wait(timeout=10)
    rep = json.loads(out)
    brake = rep["hil"]["plant"]["brake_unit"]
    assert brake["auth_rejected"] >= 3, brake          # the brake unit rejected every forged BrakeCmd
    steer = rep["hil"]["controller"]["counters"]["Steering"]
    rejected = sum(v for k, v in steer.items() if k not in ("received", "accepted", "superseded"))
    assert rejected >= 1, steer                        # the spoofed frames broke the counter sequence

    # our analyzer reads can-utils' own file
    from tools.logs.analyze import analyze_log
    a = analyze_log(dump, options={"key": os.environ["TRIKE_SECOC_KEY"]})
    assert a["messages"]["Sync"]["count"] > 10 and a["messages"]["BrakeCmd"]["count"] > 10
    auth = a["auth_errors"]
    assert auth["checked"] and auth["verified"] > 10, auth
    assert auth["mac"] + auth["freshness"] == 3, auth        # exactly our forged frames
    assert a["unparsed_lines"]["count"] == 0

    # canplayer replays the recorded log onto vcan0 at its recorded timing (with -t it
    # floods faster than a reader in the emulated VM drains); a second candump sees it
    replayed = tmp_path / "replayed.log"
    with open(replayed, "wb") as f:
        witness = subprocess.Popen(["candump", "-L", "vcan0"], stdout=f, stderr=subprocess.DEVNULL)
        time.sleep(1.0)
        subprocess.run(["canplayer", "-I", str(dump)], check=True, timeout=RUN_LIMIT_S)
        time.sleep(1.0)
        witness.terminate()
        witness.wait(timeout=10)

    def frames(path):
        return [line.split()[2] for line in path.read_text().splitlines() if line.strip()]
    rec, rep = frames(dump), frames(replayed)
    assert rep == rec, (len(rep), len(rec))
