"""Test bench for the RCU: sensor/brake frames from FrameEncoder on a real python-can
``virtual`` bus, one lock-step cycle per Sync. No plant: the frames describe a steady
turn that is consistent with the calibration's own linear model (so every
plausibility check passes unless a test breaks it on purpose)."""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import can

from dbc.codec import FrameDecoder, FrameEncoder, load_contract
from dbc.secoc import CommandVerifier, Verdict, resolve_key
from firmware_py.bicycle_model import BicycleModel
from firmware_py.calibration import Calibration, load_calibration
from firmware_py.rcu import Rcu

CONTRACT = load_contract()
_ids = itertools.count()
RCU_OUT = ("BrakeCmd", "RcuStatus", "RcuEstimate")


def secoc_sync(unit: CommandVerifier, t: float = 0.0) -> can.Message:
    """The brake unit's next SecOcSync (a new SecOC epoch), as a frame."""
    return can.Message(arbitration_id=CONTRACT["SecOcSync"].frame_id, data=unit.new_epoch(), is_extended_id=False,
                       timestamp=t)


def unique_channel(prefix: str = "fwtest") -> str:
    return f"{prefix}-{next(_ids)}"


def virtual_pair(channel: str | None = None) -> tuple[can.BusABC, can.BusABC]:
    ch = channel or unique_channel()
    a = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    return a, b


@dataclass
class Scene:
    """Physical values the bench publishes (SI units, pressures in bar)."""

    v: float = 13.9
    yaw_rate: float = 0.2
    delta: float | None = None      # None: the model's steady-state angle for yaw_rate
    accel_lat: float | None = None  # None: v * yaw_rate (steady turn)
    steer_rate: float = 0.0
    accel_long: float = 0.0
    brake_echo: bool = True         # BrakeStatus reports the last demand (ideal actuator)
    brake_faults: int = 0
    status: dict = field(default_factory=dict)   # e.g. {"ImuStatus": 2}
    dither: bool = True             # one LSB of alternating "noise" on yaw rate, a_y, steering angle


class Bench:
    """RCU on one end of a virtual bus, the test's sensor node on the other."""

    def __init__(self, law: str = "paper", cal: Calibration | None = None, rate_hz: float = 100.0) -> None:
        self.cal = cal or load_calibration()
        self.rcu_bus, self.node = virtual_pair()
        self.key = resolve_key(None)          # the test key (tests/conftest.py)
        self.unit = CommandVerifier(self.key, CONTRACT)   # the brake unit's SecOC side: syncs, verification
        self.sync_every = max(1, round(CONTRACT["SecOcSync"].cycle_time * rate_hz))
        self.rcu = Rcu(self.rcu_bus, self.cal, law=law, rate_hz=rate_hz, contract=CONTRACT, key=self.key)
        self.enc = FrameEncoder(CONTRACT)
        self.dec = FrameDecoder(CONTRACT, consumed=set(RCU_OUT))
        self.model = BicycleModel(self.cal.vehicle)
        self.scene = Scene()
        self.k = 0
        self.period = 1.0 / rate_hz
        self.drop: set[str] = set()
        self.outputs: list[dict] = []       # per cycle: name -> decoded signals

    def close(self) -> None:
        self.rcu_bus.shutdown()
        self.node.shutdown()

    def __enter__(self) -> "Bench":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def frames(self) -> list[tuple[str, dict]]:
        s = self.scene
        delta = s.delta if s.delta is not None else (
            s.yaw_rate / self.model.steady_state_yaw_rate(1.0, s.v) if s.v > 0.5 else 0.0)
        ay = s.accel_lat if s.accel_lat is not None else s.v * s.yaw_rate
        left, right = self.rcu.last_demand if s.brake_echo else (0.0, 0.0)
        st = s.status
        # a real sensor is never noise-free: one LSB of dither (DBC resolution), or the
        # RCU rightly reads a bit-identical stream as frozen (redundancy.py)
        lsb = (self.k % 2) * (1 if s.dither else 0)
        return [
            ("Steering", {"SteerAngle": delta + lsb * 1e-4, "SteerRate": s.steer_rate,
                          "SasStatus": st.get("SasStatus", 0)}),
            ("Imu", {"YawRate": s.yaw_rate + lsb * 1e-4, "AccelLat": ay + lsb * 1e-3, "AccelLong": s.accel_long,
                     "ImuStatus": st.get("ImuStatus", 0)}),
            ("WheelSpeeds", {"WheelSpeedFront": s.v, "WheelSpeedRearLeft": s.v, "WheelSpeedRearRight": s.v,
                             "WssStatus": st.get("WssStatus", 0)}),
            ("BrakeStatus", {"PressureLeft": left, "PressureRight": right, "BrakeFaults": s.brake_faults}),
        ]

    def step(self, extra: list[can.Message] | None = None) -> dict:
        """Publish the scene (minus ``drop``), any ``extra`` frames, then Sync(k);
        run the RCU's lock-step service; return its decoded outputs (every BrakeCmd
        verified as the brake unit would)."""
        t = self.k * self.period
        if "SecOcSync" not in self.drop and self.k % self.sync_every == 0:
            self.node.send(can.Message(arbitration_id=CONTRACT["SecOcSync"].frame_id, data=self.unit.new_epoch(),
                                       is_extended_id=False, timestamp=t))
        for name, vals in self.frames():
            if name not in self.drop:
                self.node.send(self.enc.encode(name, vals, timestamp=t))
        for m in extra or ():
            self.node.send(m)
        if "Sync" not in self.drop:
            self.node.send(self.enc.encode("Sync", {"SyncCounter": self.k % 65536, "SimTime": t}, timestamp=t))
        self.cycles_run = self.rcu.service_sync()
        out = {}
        while (m := self.node.recv(timeout=0)) is not None:
            r = self.dec.decode(m)
            assert r.ok, r.detail
            if r.name == "BrakeCmd":
                assert self.unit.verify(bytes(m.data)) is Verdict.OK, "the RCU's BrakeCmd does not authenticate"
            out[r.name] = r.signals
        self.outputs.append(out)
        self.k += 1
        return out

    def run(self, n: int) -> list[dict]:
        return [self.step() for _ in range(n)]


def pressure_for_yaw_rate(cal: Calibration, yaw_rate: float) -> float:
    """Paper law pressure in bar for a yaw rate (before limits)."""
    p = cal.vehicle
    return abs(cal.control.paper.k * p.J * yaw_rate) / (p.b_r * cal.actuator.brake_gain)


def approx(a: float, b: float, tol: float) -> bool:
    return math.isfinite(a) and abs(a - b) <= tol
