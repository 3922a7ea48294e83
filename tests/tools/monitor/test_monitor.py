"""``trike monitor`` headless: a bus fed by a lock-step run, the screen checked against the frames."""
from __future__ import annotations

import itertools
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from dbc.codec import default_contract
from tools.bench.closed_loop import SimConfig, run_closed_loop
from tools.monitor.cli import Monitor, listen, log_frames, play_log
from tools.monitor.state import MonitorState
from tools.monitor.view import plain_text

ROOT = Path(__file__).resolve().parents[3]
C = default_contract()
_chan = itertools.count()


@pytest.fixture(scope="module")
def run_frames():
    """2 s of the paper's dlc in lock-step: the plant's, the RCU's and the truth frames."""
    return run_closed_loop(SimConfig(maneuver="dlc", duration=2.0)).frames


def _last(frames, name, signal):
    spec = C[name]
    m = next(f for f in reversed(frames) if f.arbitration_id == spec.frame_id)
    return spec.cantools_message.decode(bytes(m.data), decode_choices=False)[signal]


def _screen_from_bus(frames, interface, channel, pace: float = 0.0, **kw):
    from dbc.bus import open_bus
    mon = Monitor(MonitorState(C), f"{interface}:{channel}")
    rx = open_bus(interface, channel, **kw)          # as trike monitor -i/-c opens it
    tx = can.Bus(interface=interface, channel=channel, **kw)
    try:
        time.sleep(0.1)
        for k, f in enumerate(frames):
            tx.send(f)
            if pace and k % 11 == 10:
                time.sleep(pace)            # one tick of frames at a time: UDP drops a burst
                listen(mon, rx, pace, lambda now: None)
        listen(mon, rx, 1.0, lambda now: None)
    finally:
        tx.shutdown()
        rx.shutdown()
    return mon, plain_text(mon.screen(), 120)


def _check_screen(text, frames, mon, silent_for_s: float = 0.0):
    """``silent_for_s``: the bus stamps frames on reception (wall time) and has been silent
    that long: rates have fallen to 0 and every E2E-protected message has timed out."""
    lines = text.splitlines()
    assert "RCU mode ACTIVE" in text and "faults: none" in text
    for label, (msg, sig) in (("RI estimated", ("RcuEstimate", "RiModel")), ("RI true", ("PlantTruthA", "RiTrue")),
                              ("RI control", ("RcuStatus", "RiControl"))):
        row = next(x for x in lines if label in x)
        assert f"{_last(frames, msg, sig):+.3f}" in row, (label, row)
    for side in ("Left", "Right"):
        row = next(x for x in lines if f"rear {side.lower()}" in x)
        assert f"demand {_last(frames, 'BrakeCmd', 'PressureDemand' + side):6.1f} bar" in row
        assert f"measured {_last(frames, 'BrakeStatus', 'Pressure' + side):6.1f} bar" in row
    for name, spec in C.by_name.items():
        n = sum(1 for f in frames if f.arbitration_id == spec.frame_id)
        row = next(x for x in lines if x.strip("│ ").startswith(name + " "))
        cells = [c.strip() for c in row.strip("│").split("│")]
        assert cells[0] == name and int(cells[1]) == n
        if not silent_for_s:   # in the frames' own time (the virtual bus keeps the sim's stamps)
            assert abs(float(cells[2]) - 1 / spec.cycle_time) <= 1
        else:
            assert float(cells[2]) == 0 and float(cells[4]) >= 1e3 * silent_for_s
        assert cells[5] == ("-" if not spec.protected else "timeout" if silent_for_s else "valid") and cells[6] == "0"
    assert mon.state.rejected_total() == 0


def test_screen_on_a_virtual_bus_fed_by_a_lock_step_run(run_frames):
    mon, text = _screen_from_bus(run_frames, "virtual", f"monitor-test-{next(_chan)}", preserve_timestamps=True)
    _check_screen(text, run_frames, mon)


def test_screen_on_udp_multicast(run_frames):
    from can.interfaces.udp_multicast import UdpMulticastBus
    frames = run_frames[-1100:]          # the last second: the same last values, fewer datagrams
    mon, text = _screen_from_bus(frames, "udp_multicast", UdpMulticastBus.DEFAULT_GROUP_IPv4, pace=0.002)
    _check_screen(text, frames, mon, silent_for_s=1.0)


def test_rejected_frames_and_keys(run_frames):
    imu = C["Imu"].frame_id
    bad = []
    n_bad, k = 0, 0
    for f in run_frames:
        k += f.arbitration_id == imu
        # every other Imu frame from 1 s on: each loss stays within the receiver's tolerated jump
        if f.arbitration_id == imu and n_bad < 4 and f.timestamp > 1.0 and k % 2:
            f = can.Message(timestamp=f.timestamp, arbitration_id=imu, is_extended_id=False,
                            data=bytes([f.data[0] ^ 0xFF]) + bytes(f.data[1:]))
            n_bad += 1
        bad.append(f)
    bad.append(can.Message(timestamp=bad[-1].timestamp, arbitration_id=0x555, is_extended_id=False, data=b"\1"))
    mon = Monitor(MonitorState(C), "test")
    end = play_log(mon, iter(bad), 0.0, lambda now: None)
    text = plain_text(mon.screen(end), 120)
    row = next(x for x in text.splitlines() if x.strip("│ ").startswith("Imu "))
    assert "crc_error 4" in row and mon.state.rejected_total() == 5
    assert "unknown_id 1" in text
    mon.key("p")
    assert mon.paused and "PAUSED" in plain_text(mon.screen(end))
    mon.key("r")
    assert mon.state.rejected_total() == 0 and mon.state.frames == 0
    assert "RCU mode ACTIVE" in plain_text(mon.screen(end))       # the last values stay
    mon.key("q")
    assert mon.quit


def test_snapshot_cli_on_a_log_and_bad_input(tmp_path, run_frames):
    from tools.logs.logio import write_candump
    log = tmp_path / "run.log"
    write_candump(log, run_frames)
    r = subprocess.run([sys.executable, "-m", "tools.cli", "monitor", str(log), "--snapshot"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "RCU mode ACTIVE" in r.stdout and f"{_last(run_frames, 'RcuEstimate', 'RiModel'):+.3f}" in r.stdout
    assert sum(1 for _ in log_frames(log)) == len(run_frames)
    r = subprocess.run([sys.executable, "-m", "tools.cli", "monitor", str(tmp_path / "nope.log"), "--snapshot"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "nope.log" in r.stderr and "Traceback" not in r.stderr


TEST_KEY = ROOT / "tests" / "data" / "secoc_TEST_KEY_not_secret.key"
FORGED_LEFT_BAR = 150.0        # what the forged last command demands on the left


def _attacked(frames):
    """The run with three forged BrakeCmds (a bit pattern changed, MAC as sent; the last
    command demands FORGED_LEFT_BAR) and one replayed right after its original."""
    cmd_id = C["BrakeCmd"].frame_id
    cmds = [i for i, f in enumerate(frames) if f.arbitration_id == cmd_id]
    forge, replay = {cmds[40], cmds[90], cmds[-1]}, {cmds[120]}
    raw = int(round(FORGED_LEFT_BAR / 0.05))          # PressureDemandLeft: 12 bits at 0.05 bar from bit 0
    out = []
    for i, f in enumerate(frames):
        if i in forge:
            d = bytearray(f.data)
            if i == cmds[-1]:
                d[0], d[1] = raw & 0xFF, (d[1] & 0xF0) | (raw >> 8)
            else:
                d[3] ^= 0x5A          # SyncEcho: any value is in range, so only the MAC can tell
            f = can.Message(timestamp=f.timestamp, arbitration_id=cmd_id, is_extended_id=False, data=bytes(d))
        out.append(f)
        if i in replay:
            out.append(f)
    first_sync = next(i for i, f in enumerate(frames) if f.arbitration_id == C["SecOcSync"].frame_id)
    before_sync = sum(1 for i in cmds if i < first_sync)
    return out, len(cmds), before_sync, len(forge), len(replay)


def _row(text, start):
    return next(x for x in text.splitlines() if x.strip("│ ").startswith(start))


def test_brakecmd_authentication_on_screen_with_and_without_a_key(run_frames):
    from dbc.secoc import Key
    frames, n_cmd, before_sync, n_forged, n_replayed = _attacked(run_frames)
    last_cmd = max(i for i, f in enumerate(run_frames) if f.arbitration_id == C["BrakeCmd"].frame_id)
    authentic_left = _last(run_frames[:last_cmd], "BrakeCmd", "PressureDemandLeft")   # the command before it
    assert abs(authentic_left - FORGED_LEFT_BAR) > 1          # the forged demand would show

    mon = Monitor(MonitorState(C, Key.load(TEST_KEY)), "test")
    end = play_log(mon, iter(frames), 0.0, lambda now: None)
    text = plain_text(mon.screen(end), 160)
    auth = _row(text, "SecOC BrakeCmd")
    assert f"verified {n_cmd - n_forged - before_sync} " in auth, auth
    assert f"MAC failures {n_forged}  freshness failures {n_replayed}" in auth
    t_last = run_frames[last_cmd].timestamp - run_frames[0].timestamp
    assert f"last: mac at {t_last:.3f} s" in auth                                    # the last command is forged
    assert f"commands before any sync {before_sync}" in text and "SecOcSync accepted " in text
    assert "brake unit reports: AuthRejected 0, AuthFault 0" in text                  # the sim's brake unit saw none
    cmd_row = next(x for x in text.splitlines() if "auth_mac" in x)           # the message table
    assert cmd_row.strip("│ ").startswith("BrakeCmd ")
    assert f"auth_freshness {n_replayed}, auth_mac {n_forged}" in cmd_row, cmd_row
    assert mon.state.rejected_total() == n_forged + n_replayed
    assert f"demand {authentic_left:6.1f} bar" in _row(text, "rear left")          # a forged demand is not shown
    mon.key("r")
    assert "verified 0 " in _row(plain_text(mon.screen(end), 160), "SecOC BrakeCmd")

    bare = Monitor(MonitorState(C), "test")                  # no key: said plainly, nothing rejected
    end = play_log(bare, iter(frames), 0.0, lambda now: None)
    text = plain_text(bare.screen(end), 160)
    assert "MACs NOT verified (no --key)" in _row(text, "SecOC BrakeCmd")
    assert f"demand {FORGED_LEFT_BAR:6.1f} bar" in _row(text, "rear left")
    assert bare.state.rejected_total() == 0


def test_snapshot_cli_with_a_key(tmp_path, run_frames):
    from tools.logs.logio import write_candump
    frames, n_cmd, before_sync, n_forged, n_replayed = _attacked(run_frames)
    log = tmp_path / "attacked.log"
    write_candump(log, frames)
    r = subprocess.run([sys.executable, "-m", "tools.cli", "monitor", str(log), "--snapshot", "--width", "160",
                        "--key", str(TEST_KEY)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert f"MAC failures {n_forged}  freshness failures {n_replayed}" in _row(r.stdout, "SecOC BrakeCmd")
    r = subprocess.run([sys.executable, "-m", "tools.cli", "monitor", str(log), "--snapshot",
                        "--key", str(tmp_path / "nope.key")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "nope.key" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
