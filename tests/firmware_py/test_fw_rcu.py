"""The RCU loop on a real python-can virtual bus: lock-step cycles, timeouts ->
FAILSAFE within 3 cycles, ramp to zero, status always sent, recovery after a valid run."""
import ast
import math
import subprocess
import sys
from pathlib import Path

import can
import pytest

from dbc.codec import FrameEncoder
from firmware_py.input_validation import REQUIRED, TIMEOUT_BIT, Fault
from firmware_py.rcu import Rcu
from firmware_py.state_estimator import FilterState
from firmware_py.supervisor import Mode
from fw_helpers import CONTRACT, Bench, pressure_for_yaw_rate, secoc_sync, virtual_pair

N_VALID = 3


def warm(b: Bench, n: int = 30) -> None:
    b.run(n)
    assert b.rcu.mode is Mode.ACTIVE, (b.rcu.mode, b.rcu.reasons)


def test_active_paper_law_brakes_right_in_left_turn():
    with Bench("paper") as b:
        warm(b, 60)
        out = b.outputs[-1]
        assert set(out) == {"BrakeCmd", "RcuStatus", "RcuEstimate"}
        cmd = out["BrakeCmd"]
        expect = pressure_for_yaw_rate(b.cal, b.scene.yaw_rate)
        assert cmd["PressureDemandLeft"] == 0
        assert cmd["PressureDemandRight"] == pytest.approx(expect, abs=1.0)
        assert cmd["SyncEcho"] == (b.k - 1) % 256 and out["RcuStatus"]["RcuMode"] == Mode.ACTIVE
        st = out["RcuStatus"]
        assert st["FilterState"] == FilterState.RUNNING and st["ControlLaw"] == 1 and st["RcuFaults"] == 0
        ri = -b.rcu.estimate.ri_measured
        assert out["RcuStatus"]["RiControl"] == pytest.approx(-ri, abs=2e-3)
        assert b.rcu.estimate.ri_measured == pytest.approx(-0.1925 * 13.9 * 0.2, abs=1e-3)
        assert b.rcu.counters["Imu"]["accepted"] == b.k and b.rcu.frames_rejected == 0


def test_startup_sequence_init_then_active():
    with Bench("paper") as b:
        modes = [b.step()["RcuStatus"]["RcuMode"] for _ in range(6)]
        assert modes[0] == Mode.INIT and modes[-1] == Mode.ACTIVE
        assert all(o["BrakeCmd"]["PressureDemandRight"] == 0 for o in b.outputs[:N_VALID - 1])


def test_low_speed_is_standby():
    with Bench("paper") as b:
        b.scene.v = 2.0
        b.run(20)
        assert b.rcu.mode is Mode.STANDBY and b.rcu.last_demand == (0.0, 0.0)
        assert b.rcu.fault_bits & Fault.LOW_SPEED
        assert b.rcu.filter_state is FilterState.HOLD_LOW_SPEED


@pytest.mark.parametrize("name", REQUIRED)
def test_timeout_each_input_failsafe_ramp_and_recovery(name):
    with Bench("paper") as b:
        warm(b, 60)
        p0 = b.rcu.last_demand[1]
        assert p0 > 50
        b.drop = {name}
        modes, demands = [], []
        for _ in range(20):
            out = b.step()
            assert set(out) == {"BrakeCmd", "RcuStatus", "RcuEstimate"}   # status keeps flowing
            modes.append(out["RcuStatus"]["RcuMode"])
            demands.append(out["BrakeCmd"]["PressureDemandRight"])
        first_fs = modes.index(Mode.FAILSAFE)
        assert first_fs <= 2, modes                      # within 3 cycles of the loss
        assert int(b.outputs[-1]["RcuStatus"]["RcuFaults"]) & TIMEOUT_BIT[name]
        # from the fault on, the demand only goes down, at the fail-safe ramp, to zero
        ramp = b.cal.actuator.failsafe_ramp_bar_per_s * b.period
        seq = [p0] + demands
        for a, c in zip(seq[first_fs:], seq[first_fs + 1:]):
            assert c <= a + 0.01 and a - c <= ramp + 0.02
        assert demands[-1] == 0
        assert b.rcu.counters[name]["timeout"] == 1
        # recovery: only after the valid run
        b.drop = set()
        n_rec = round(b.cal.supervisor.recovery_time / b.period)
        back = []
        for _ in range(n_rec + N_VALID + 5):
            back.append(b.step()["RcuStatus"]["RcuMode"])
        first_ok = next(i for i, m in enumerate(back) if m != Mode.FAILSAFE)
        assert n_rec - 1 <= first_ok <= n_rec + N_VALID + 1, back
        assert back[-1] == Mode.ACTIVE and b.rcu.last_demand[1] > 0


def test_sync_mode_counts_frames_before_sync_only():
    with Bench("paper") as b:
        warm(b)
        # sensors after the Sync belong to the next cycle; a lone Sync cycle sees no IMU frame
        b.node.send(b.enc.encode("Sync", {"SyncCounter": b.k, "SimTime": b.k * b.period}))
        b.k += 1
        for name, vals in b.frames():
            b.node.send(b.enc.encode(name, vals))
        assert b.rcu.service_sync() == 1
        assert not b.rcu._val.monitors["Imu"].fresh
        assert b.step() and b.cycles_run == 1 and b.rcu.mode is Mode.ACTIVE


def test_no_sync_no_cycle_and_invalid_sync_ignored():
    with Bench("paper") as b:
        warm(b)
        b.drop = {"Sync"}
        n = b.rcu.cycles
        b.step()
        assert b.cycles_run == 0 and b.rcu.cycles == n
        bad = b.enc.encode("Sync", {"SyncCounter": b.k, "SimTime": 1.0})
        bad.data[2] ^= 0xFF
        b.node.send(bad)
        assert b.rcu.service_sync() == 0
        b.drop = set()
        b.step()    # frames are accounted in the cycle that the next valid Sync runs
        assert b.rcu.counters["Sync"]["crc_error"] == 1


def test_sync_counter_jump_flags_sync_lost():
    with Bench("paper") as b:
        warm(b)
        b.k += 5                          # five Sync ticks never arrive
        b.step()
        assert b.rcu.fault_bits & Fault.SYNC_LOST and b.rcu.mode is Mode.DEGRADED


def test_real_mode_cycle_and_frames_ages_by_cycle_time():
    rcu_bus, node = virtual_pair()
    try:
        from firmware_py.calibration import load_calibration
        from dbc.secoc import CommandVerifier, resolve_key
        key = resolve_key(None)
        rcu = Rcu(rcu_bus, load_calibration(), law="threshold", rate_hz=100.0, contract=CONTRACT, key=key)
        enc = FrameEncoder(CONTRACT)
        node.send(can.Message(arbitration_id=CONTRACT["SecOcSync"].frame_id, is_extended_id=False,
                              data=CommandVerifier(key, CONTRACT).new_epoch()))
        for k in range(10):
            for name, vals in Bench.frames(_FakeBench(rcu, k)):
                # hardware timestamps are nonsense: ages use the cycle's now
                node.send(enc.encode(name, vals, timestamp=1e9 - k))
            rcu.cycle(100.0 + k * 0.01)
        assert rcu.mode is Mode.ACTIVE and rcu.last_demand == (0.0, 0.0)   # |RI| low: threshold idle
        rcu.cycle(100.1)
        rcu.cycle(100.11)
        assert rcu.mode is Mode.ACTIVE
        rcu.cycle(100.12)   # third missing cycle of every input
        assert rcu.mode is Mode.FAILSAFE
    finally:
        rcu_bus.shutdown()
        node.shutdown()


class _FakeBench:
    """Bench.frames() without a bus, for the real-mode test."""

    def __init__(self, rcu, k: int = 0):
        from fw_helpers import Scene
        from firmware_py.bicycle_model import BicycleModel
        self.rcu, self.scene, self.model = rcu, Scene(yaw_rate=0.05), BicycleModel(rcu.cal.vehicle)
        self.k = k      # the frame count (the scene's one-LSB dither alternates with it)


def test_internal_error_fails_safe_and_keeps_sending(monkeypatch):
    with Bench("paper") as b:
        warm(b, 60)
        def boom(*a, **k):
            raise RuntimeError("injected")
        monkeypatch.setattr(b.rcu._est, "step", boom)
        out = b.step()
        assert set(out) == {"BrakeCmd", "RcuStatus", "RcuEstimate"}
        assert out["RcuStatus"]["RcuMode"] == Mode.FAILSAFE and b.rcu.counters["rcu"]["exception"] == 1
        assert b.rcu.last_error.startswith("RuntimeError")


def test_bus_send_error_counted_not_raised():
    class Broken(can.BusABC):
        def __init__(self):
            super().__init__(channel="x")
        def send(self, msg, timeout=None):
            raise can.CanOperationError("tx full")
        def _recv_internal(self, timeout):
            return None, False
    from firmware_py.calibration import load_calibration
    rcu = Rcu(Broken(), load_calibration())
    rcu.cycle(0.0)
    # RcuStatus, RcuEstimate; no BrakeCmd without a key (nothing could verify it)
    assert rcu.counters["tx"]["send_error"] == 2 and rcu.counters["tx"]["secoc_not_ready"] == 1


def test_actuator_fault_failsafe_and_cmd_problem_degraded():
    with Bench("paper") as b:
        warm(b)
        b.scene.brake_faults = 0b0100
        b.step()
        assert b.rcu.mode is Mode.FAILSAFE and b.rcu.fault_bits & Fault.ACTUATOR_FAULT
    with Bench("paper") as b:
        warm(b)
        b.scene.brake_faults = 0b0001
        b.step()
        assert b.rcu.mode is Mode.DEGRADED


def test_threshold_law_brakes_outer_wheel_at_high_ri():
    with Bench("threshold") as b:
        b.scene.yaw_rate = 0.3          # a_y = 4.17 m/s^2 -> RI = -0.80
        b.run(40)
        l, r = b.rcu.last_demand
        assert b.rcu.mode is Mode.ACTIVE and l > 0 and r > 0 and r > l   # outer + speed reduction
        assert b.rcu.estimate.ri_control == pytest.approx(-0.803, abs=0.01)


def test_steering_model_disagreement_degrades_and_uses_measured():
    with Bench("off") as b:
        warm(b, 20)
        b.scene.delta = 0.0            # yaw rate 0.2 with straight wheels (e.g. ice)
        b.scene.yaw_rate = 0.2
        for _ in range(80):
            b.step()
        assert b.rcu.mode is Mode.DEGRADED and b.rcu.fault_bits & Fault.YAW_PLAUSIBILITY


def test_firmware_never_imports_plant_sim():
    root = Path(__file__).resolve().parents[2] / "firmware_py"
    for py in root.rglob("*.py"):
        tree = ast.parse(py.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            assert not any(n.split(".")[0] == "plant_sim" for n in names), f"{py} imports plant_sim"
    code = ("import sys, firmware_py.rcu, firmware_py.cli, firmware_py.stability;"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('plant_sim', 'tools')];"
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code], cwd=root.parent).returncode == 0


def test_frames_rejected_counts_consumed_frames_not_used_only():
    """One definition (firmware_py.rcu.frames_rejected): a CRC error and an
    out-of-range frame of a consumed message are rejections; a frame of a message the
    RCU does not consume (the bench's PlantTruth) and a superseded frame are not."""
    from firmware_py.rcu import frames_rejected
    enc = FrameEncoder(CONTRACT)
    truth_name = "PlantTruthC"
    truth = enc.encode(truth_name, {"PosX": 1.0, "PosY": 0.0, "AccelLatTrue": 0.0}, timestamp=0.0)
    with Bench("paper") as b:
        warm(b, 30)
        b.step(extra=[truth] * 3)
        assert b.rcu.counters[truth_name]["not_consumed"] == 3 and b.rcu.frames_rejected == 0
        bad = enc.encode("Imu", {"YawRate": 0.2, "AccelLat": 2.78, "AccelLong": 0.0, "ImuStatus": 0}, timestamp=0.0)
        bad.data = bytearray(bad.data)
        bad.data[0] ^= 0xFF          # CRC broken
        b.step(extra=[bad])
        assert b.rcu.frames_rejected == 1 == frames_rejected(b.rcu.summary()["counters"])
        assert b.rcu.summary()["frames_rejected"] == 1


class _RealClockBench:
    """An RCU on the real-clock path (``Rcu.cycle(now)`` at 100 Hz, times given, so the
    test is deterministic) and a sensor node that may start late, skip ticks or omit
    messages: a bench whose plant boots after the controller."""

    def __init__(self):
        from firmware_py.calibration import load_calibration
        from dbc.secoc import CommandVerifier, resolve_key
        self.rcu_bus, self.node = virtual_pair()
        key = resolve_key(None)
        self.unit = CommandVerifier(key, CONTRACT)
        self.rcu = Rcu(self.rcu_bus, load_calibration(), law="threshold", rate_hz=100.0, contract=CONTRACT, key=key)
        self.enc, self.k, self.t = FrameEncoder(CONTRACT), 0, 0.0

    def cycle(self, publish: bool = True, omit: tuple[str, ...] = ()) -> None:
        """One 10 ms cycle; with ``publish`` the node's frames of one plant tick come first."""
        if publish:
            if self.k % 10 == 0:
                self.node.send(secoc_sync(self.unit, self.t))
            for name, vals in Bench.frames(_FakeBench(self.rcu, self.k)):
                if name not in omit:
                    self.node.send(self.enc.encode(name, vals, timestamp=self.t))
            self.node.send(self.enc.encode("Sync", {"SyncCounter": self.k, "SimTime": self.k * 0.01}))
            self.k += 1
        self.rcu.cycle(self.t)
        self.t = round(self.t + 0.01, 9)

    def close(self) -> None:
        self.rcu_bus.shutdown()
        self.node.shutdown()


def test_real_clock_rcu_waits_in_init_for_a_plant_that_boots_late():
    """`trike hil --clock real` starts the RCU before the plant (a process that still
    imports, or a thread that still compiles): 3 s of silence, then a first plant tick
    that is 40 ms late. The RCU waits in INIT - no init_timeout FAILSAFE, no timeout,
    no fault, no rejected frame - and goes straight to ACTIVE."""
    b = _RealClockBench()
    try:
        for _ in range(300):                       # 3 s > init_timeout (1 s) with nothing on the bus
            b.cycle(publish=False)
        assert b.rcu.mode is Mode.INIT and b.rcu.fault_bits == 0 and b.rcu.transitions == []
        b.cycle()                                  # the plant's first tick ...
        for _ in range(4):                         # ... and a slow second one (first-call costs)
            b.cycle(publish=False)
        for _ in range(20):
            b.cycle()
        assert b.rcu.mode is Mode.ACTIVE, b.rcu.transitions
        assert [t[1:3] for t in b.rcu.transitions] == [("INIT", "ACTIVE")]
        assert b.rcu.frames_rejected == 0 and b.rcu.fault_bits == 0
        assert not any("timeout" in per for per in b.rcu.counters.values()), b.rcu.counters
    finally:
        b.close()


def test_init_timeout_counts_from_the_first_input_frame():
    """A sensor that never comes is still a fault: init_timeout after the others first talk
    (not after power-up), INIT -> FAILSAFE. An input that was never valid is not 'lost'."""
    from firmware_py.calibration import load_calibration
    init_timeout = load_calibration().supervisor.init_timeout
    b = _RealClockBench()
    try:
        for _ in range(200):
            b.cycle(publish=False)
        t_first = b.t
        while b.rcu.mode is Mode.INIT and b.t < t_first + 2 * init_timeout:
            b.cycle(omit=("Steering",))
        ((t, old, new, reason),) = b.rcu.transitions
        assert (old, new) == ("INIT", "FAILSAFE") and "init_timeout" in reason
        assert t_first + init_timeout - 1e-9 <= t <= t_first + init_timeout + 0.01
        assert not b.rcu.fault_bits & TIMEOUT_BIT["Steering"]
    finally:
        b.close()
