"""run_controller in both clock modes and the ``trike controller`` entry point."""
import argparse
import json
import threading
import time

import pytest

from dbc.codec import FrameDecoder, FrameEncoder
from firmware_py import cli
from firmware_py.calibration import load_calibration
from firmware_py.rcu import run_controller
from dbc.secoc import CommandVerifier, resolve_key
from fw_helpers import CONTRACT, secoc_sync, unique_channel, virtual_pair

CAL = load_calibration()
KEY = resolve_key(None)   # the test key (tests/conftest.py)


def _count_status(bus):
    dec = FrameDecoder(CONTRACT, consumed={"RcuStatus", "BrakeCmd", "RcuEstimate"})
    n = 0
    while (m := bus.recv(timeout=0)) is not None:
        n += dec.decode(m).name == "RcuStatus"
    return n



def _sensor_frames(k: int) -> tuple:
    """Quiet sensor frames, with one LSB of alternating dither: a real sensor is never
    noise-free, and a bit-identical stream is rightly read as frozen (redundancy.py)."""
    lsb = k % 2
    return (("Steering", {"SteerAngle": lsb * 1e-4}), ("Imu", {"YawRate": lsb * 1e-4, "AccelLat": lsb * 1e-3}),
            ("WheelSpeeds", {"WheelSpeedFront": 10.0, "WheelSpeedRearLeft": 10.0, "WheelSpeedRearRight": 10.0}),
            ("BrakeStatus", {}))

def test_real_clock_sends_status_every_cycle_without_inputs():
    rcu_bus, node = virtual_pair()
    try:
        out = run_controller(rcu_bus, CAL, law="paper", rate_hz=100.0, clock="real", duration=0.3)
        n = _count_status(node)
        assert out["mode"] == "INIT" and out["cycles"] == n
        assert 5 <= n <= 31     # deadlines are skipped, not bursted, on a loaded machine
        assert out["cycle_cpu_us"]["p50"] is not None and "lateness_us" in out
        json.dumps(out)
    finally:
        rcu_bus.shutdown()
        node.shutdown()


def test_sync_clock_runs_one_cycle_per_sync_and_stops_at_sim_duration():
    rcu_bus, node = virtual_pair()
    enc = FrameEncoder(CONTRACT)
    stop = threading.Event()

    unit = CommandVerifier(KEY, CONTRACT)

    def plant():
        for k in range(200):
            if stop.is_set():
                return
            t = 5.0 + k * 0.01
            if k % 10 == 0:
                node.send(secoc_sync(unit, t))
            for name, vals in _sensor_frames(k):
                node.send(enc.encode(name, vals))
            node.send(enc.encode("Sync", {"SyncCounter": k, "SimTime": t}))
            time.sleep(0.001)

    th = threading.Thread(target=plant, daemon=True)
    th.start()
    try:
        out = run_controller(rcu_bus, CAL, law="threshold", clock="sync", duration=0.3, stop_event=None, key=KEY)
        assert out["cycles"] == 31 and out["mode"] == "ACTIVE", out["transitions"]
        assert out["fault_bits"] == 0
    finally:
        stop.set()
        th.join(2)
        rcu_bus.shutdown()
        node.shutdown()


def test_sync_clock_has_no_wall_clock_decision_a_slow_plant_changes_nothing():
    """Lock-step time is the Sync's SimTime only: a plant that stalls 0.7 wall seconds
    between two Syncs (the old 0.5 s watchdog then ran extrapolated cycles, flagged Sync
    lost and went FAILSAFE) gives exactly one cycle per Sync and no fault."""
    rcu_bus, node = virtual_pair()
    enc = FrameEncoder(CONTRACT)
    idle: list[float] = []

    unit = CommandVerifier(KEY, CONTRACT)

    def plant():
        for k in range(11):
            if k % 10 == 0:
                node.send(secoc_sync(unit, k * 0.01))
            for name, vals in _sensor_frames(k):
                node.send(enc.encode(name, vals))
            node.send(enc.encode("Sync", {"SyncCounter": k, "SimTime": k * 0.01}))
            time.sleep(0.7 if k == 5 else 0.001)

    th = threading.Thread(target=plant, daemon=True)
    th.start()
    try:
        out = run_controller(rcu_bus, CAL, law="threshold", clock="sync", duration=0.1, on_idle=idle.append,
                             key=KEY)
        th.join(5)
        assert out["cycles"] == 11 and _count_status(node) == 11
        assert out["fault_bits"] == 0 and out["mode"] == "ACTIVE", out["transitions"]
        assert idle and max(idle) > 0.5          # the stall did happen, and only the hint saw it
    finally:
        rcu_bus.shutdown()
        node.shutdown()


def test_sync_wait_hint_says_once_per_silence_that_a_plant_is_needed(capsys):
    hint = cli._sync_wait_hint("virtual bus")
    for s in (0.1, 1.0, 2.5, 3.0, 0.0, 2.1):
        hint(s)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all("trike plant --clock lockstep" in line for line in err)


def test_cli_controller_json(capsys):
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    args = p.parse_args(["--interface", "virtual", "--channel", unique_channel(), "--duration", "0.1",
                         "--law", "off", "--rate", "200", "--json"])
    assert cli.run(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["law"] == "off" and out["rate_hz"] == 200 and 3 <= out["cycles"] <= 21  # fewer if the machine is loaded


def test_cli_rejects_bad_rate_and_calibration(tmp_path):
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    with pytest.raises(ValueError, match="--rate"):
        cli.run(p.parse_args(["-i", "virtual", "-c", unique_channel(), "--rate", "5000"]))
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "paper_table1.toml"\n[actuator]\npressure_max_bar = 500.0\n')
    with pytest.raises(ValueError, match="actuator.pressure_max_bar"):
        cli.run(p.parse_args(["-i", "virtual", "-c", unique_channel(), "--calibration", str(bad)]))


def test_cli_controller_without_a_key_does_not_start(monkeypatch, tmp_path):
    monkeypatch.delenv("TRIKE_SECOC_KEY")
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    with pytest.raises(ValueError, match="no SecOC key"):
        cli.run(p.parse_args(["-i", "virtual", "-c", unique_channel(), "--duration", "0.1"]))
    with pytest.raises(ValueError, match="not found"):
        cli.run(p.parse_args(["-i", "virtual", "-c", unique_channel(), "--key", str(tmp_path / "none.key")]))


def test_help_has_examples():
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    assert "examples:" in p.format_help() and "--clock sync" in p.format_help()
