"""Frame-level and cycle-level input checks, driven with decoded frames directly."""
import math

import pytest

from dbc.codec import FrameDecoder, FrameEncoder
from firmware_py.calibration import load_calibration
from firmware_py.input_validation import CONSUMED, REQUIRED, Fault, InputValidator
from fw_helpers import CONTRACT

CAL = load_calibration()
T = 0.01


class Feed:
    def __init__(self):
        self.enc, self.dec = FrameEncoder(CONTRACT), FrameDecoder(CONTRACT, consumed=CONSUMED)
        self.val = InputValidator(CAL, CONTRACT)
        self.t = 0.0

    def send(self, name, values, **kw):
        return self.val.on_frame(self.dec.decode(self.enc.encode(name, values, **kw)), self.t)

    def cycle(self, imu=None, steer=None, wss=None, brake=None, skip=()):
        self.val.start_cycle()
        kinds = {}
        frames = {"Steering": steer or {"SteerAngle": 0.0}, "Imu": imu or {"YawRate": 0.0},
                  "WheelSpeeds": wss or {k: 10.0 for k in ("WheelSpeedFront", "WheelSpeedRearLeft",
                                                           "WheelSpeedRearRight")},
                  "BrakeStatus": brake or {}}
        for n, v in frames.items():
            if n not in skip:
                kinds[n] = self.send(n, v)
        h = self.val.evaluate(self.t)
        self.t += T
        return h, kinds


def test_all_valid_after_n_valid_frames():
    f = Feed()
    for i in range(CAL.validation.e2e_n_valid):
        h, kinds = f.cycle()
        assert set(kinds.values()) == {"accepted"}
    assert h.inputs_valid and h.all_seen and not h.critical and h.faults == 0


@pytest.mark.parametrize("name", REQUIRED)
def test_timeout_in_third_missing_cycle(name):
    f = Feed()
    for _ in range(5):
        f.cycle()
    bits = []
    for _ in range(3):
        h, _ = f.cycle(skip=(name,))
        bits.append(h.valid[name])
    assert bits == [True, True, False]      # lost in the cycle of the 3rd missing frame
    assert h.critical


def test_range_and_rate_reject_frame():
    f = Feed()
    for _ in range(4):
        f.cycle()
    h, kinds = f.cycle(imu={"YawRate": 2.9})          # inside the DBC, beyond yaw_rate_max
    assert kinds["Imu"] == "range" and h.faults & Fault.RANGE and h.valid["Imu"]
    h, kinds = f.cycle(imu={"YawRate": 1.0})          # 1 rad/s in 10 ms: 100 rad/s^2 > 20
    assert kinds["Imu"] == "rate" and h.faults & Fault.RATE_OF_CHANGE
    h, kinds = f.cycle(imu={"YawRate": 0.05})
    assert kinds["Imu"] == "accepted" and not h.faults & (Fault.RANGE | Fault.RATE_OF_CHANGE)


def test_sensor_status_fault_is_critical_and_init_is_not_used():
    f = Feed()
    for _ in range(4):
        f.cycle()
    h, kinds = f.cycle(imu={"YawRate": 0.0, "ImuStatus": 2})
    assert kinds["Imu"] == "status_fault" and h.critical and not h.valid["Imu"]
    f2 = Feed()
    _, kinds = f2.cycle(steer={"SteerAngle": 0.0, "SasStatus": 1})
    assert kinds["Steering"] == "status_init"


def test_crc_errors_make_message_invalid():
    f = Feed()
    for _ in range(4):
        f.cycle()
    dec = f.dec
    for _ in range(CAL.validation.e2e_m_invalid):
        f.val.start_cycle()
        m = f.enc.encode("Imu", {"YawRate": 0.0})
        m.data[3] ^= 0x01
        assert f.val.on_frame(dec.decode(m), f.t) == "crc_error"
        h = f.val.evaluate(f.t)
    assert h.faults & Fault.IMU_E2E and h.critical


def test_stuck_yaw_rate_detected_when_witness_moves():
    f = Feed()
    n = round(CAL.validation.stuck_time / T) + 5
    h = None
    for i in range(n):
        ay = 2.0 * math.sin(i * T * 3)                 # a_y swings while psi_dot is frozen
        h, _ = f.cycle(imu={"YawRate": 0.1234, "AccelLat": ay})
    assert "YawRate" in f.val.stuck_signals and h.faults & Fault.STUCK_SIGNAL and h.critical


def test_constant_signals_without_witness_are_not_stuck():
    f = Feed()
    for _ in range(round(2 * CAL.validation.stuck_time / T)):
        h, _ = f.cycle(imu={"YawRate": 0.0, "AccelLat": 0.0})   # straight, noiseless road
    assert not f.val.stuck_signals and not h.critical


def test_speed_from_front_wheel_or_median():
    f = Feed()
    # a locked right rear and a lifted, spinning-down left rear do not pull the speed down
    f.cycle(wss={"WheelSpeedFront": 13.9, "WheelSpeedRearLeft": 2.0, "WheelSpeedRearRight": 0.0})
    assert f.val.speed() == pytest.approx(13.9)
    f.cycle(wss={"WheelSpeedFront": 1.0, "WheelSpeedRearLeft": 12.0, "WheelSpeedRearRight": 12.2})
    assert f.val.speed() == pytest.approx(12.0)     # front braked by the rider: median


def test_evaluate_returns_the_validated_values():
    f = Feed()
    imu = {"YawRate": 0.12, "AccelLat": 1.5, "AccelLong": -0.4}
    steer = {"SteerAngle": 0.03, "SteerRate": 0.0}
    wss = {"WheelSpeedFront": 10.0, "WheelSpeedRearLeft": 9.5, "WheelSpeedRearRight": 10.25}
    brake = {"PressureLeft": 0.0, "PressureRight": 12.5}
    h, _ = f.cycle(imu=imu, steer=steer, wss=wss, brake=brake)
    inp = h.inputs
    assert inp.yaw_rate == pytest.approx(0.12, abs=1e-3) and inp.accel_lat == pytest.approx(1.5, abs=0.01)
    assert inp.accel_long == pytest.approx(-0.4, abs=0.01) and inp.steer_angle == pytest.approx(0.03, abs=1e-3)
    assert (inp.wheel_front, inp.wheel_rear_left, inp.wheel_rear_right) == pytest.approx((10.0, 9.5, 10.25), abs=0.01)
    assert (inp.pressure_left, inp.pressure_right) == pytest.approx((0.0, 12.5), abs=0.1)
    assert inp.speed == f.val.speed() == pytest.approx(10.0, abs=0.01) and inp.imu_fresh
    # no IMU frame this cycle: the last accepted values stay, but they are not fresh
    h, _ = f.cycle(steer=steer, wss=wss, brake=brake, skip=("Imu",))
    assert h.inputs.yaw_rate == inp.yaw_rate and not h.inputs.imu_fresh
