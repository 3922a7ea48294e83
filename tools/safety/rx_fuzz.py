"""Fuzzing the RCU's receive path: random and mutated frames on a real virtual bus.

:class:`RxBench` puts an :class:`firmware_py.rcu.Rcu` on one end of a python-can
``virtual`` channel and a sensor node on the other that publishes a steady turn the
calibration's own model agrees with (so the paper law brakes and every plausibility
check passes). Each :meth:`RxBench.cycle` sends the given frames, runs one RCU
cycle on its own timer (``Rcu.cycle``), and reads back what the RCU sent.

Frame generators, all from a ``random.Random`` (deterministic for a seed):

- :func:`random_frame`: anything a bus can carry (any ID, 11/29-bit, remote and error
  flags, DLC 0..15 with a payload of any length, as ``check=False`` allows);
- :func:`junk_frame`: traffic the RCU does not consume (unknown IDs, other nodes'
  messages, 29-bit IDs, error frames);
- :func:`mutate_invalid`: a genuine frame made invalid *without* advancing the
  receiver's counter state (CRC, 1-2 flipped bits, DLC, remote, repeated counter),
  so it must act exactly as if the frame had been lost;
- :func:`out_of_range`: a genuine frame with one value beyond the DBC range and a
  valid CRC (a sensor that computes its CRC over garbage).

:func:`counter_balance` checks the RCU's counters add up: every frame put on the bus
is counted exactly once, as accepted, superseded or one rejection kind.
"""
from __future__ import annotations

import itertools
import math
import random
from dataclasses import dataclass, field

import can

from dbc.codec import RCU_NODE, Contract, DecodeStatus, FrameDecoder, FrameEncoder, default_contract, load_contract
from dbc.e2e import crc_ok
from firmware_py.input_validation import CONSUMED, REQUIRED

from tools.safety.fault_injection import CAN_ERR_FLAG, FrameEditor

RCU_OUT = default_contract().sent_by(RCU_NODE)
INVALID_MUTATIONS = ("crc", "bit_flip", "dlc", "remote", "repeat")
# counter kinds that are events, not frames (Rcu.counters docstring)
_EVENT_KINDS = {"timeout", "exception", "send_error"}
_channels = itertools.count()


@dataclass
class CycleOut:
    """What the RCU did in one cycle, as it appeared on the bus."""

    t: float
    mode: int
    fault_bits: int
    demand: tuple[float, float]
    sent: tuple[str, ...]


@dataclass
class SteadyTurn:
    """A consistent steady turn: yaw rate r, a_y = v r, delta from the model's steady state."""

    v: float = 13.9
    yaw_rate: float = 0.2


class RxBench:
    """An Rcu fed by a sensor node on a virtual bus; the test decides every frame."""

    def __init__(self, law: str = "paper", rate_hz: float = 100.0, calibration=None,
                 contract: Contract | None = None, scene: SteadyTurn | None = None) -> None:
        from firmware_py.bicycle_model import BicycleModel
        from firmware_py.calibration import load_calibration
        from firmware_py.rcu import Rcu

        self.contract = contract or load_contract()
        self.cal = calibration or load_calibration()
        ch = f"rx-fuzz-{next(_channels)}"
        kw = dict(interface="virtual", channel=ch, receive_own_messages=False, preserve_timestamps=True)
        self.rcu_bus = can.Bus(**kw)
        self.node = can.Bus(**kw)
        from dbc.secoc import CommandVerifier, run_key

        key = run_key(None)[0]   # $TRIKE_SECOC_KEY, else a random one: the bench is the brake unit too
        self.unit = CommandVerifier(key, self.contract)   # its SecOcSync every 100 ms
        self.sync_every = max(1, round(self.contract["SecOcSync"].cycle_time * rate_hz))
        self.rcu = Rcu(self.rcu_bus, self.cal, law=law, rate_hz=rate_hz, contract=self.contract, key=key)
        self.enc = FrameEncoder(self.contract)
        self.out_dec = FrameDecoder(self.contract, consumed=RCU_OUT)
        self.period = 1.0 / rate_hz
        self.scene = scene or SteadyTurn()
        gain = BicycleModel(self.cal.vehicle).steady_state_yaw_rate(1.0, self.scene.v)
        self.delta = self.scene.yaw_rate / gain
        self.k = 0
        self.fed = 0
        self.history: list[CycleOut] = []

    def close(self) -> None:
        self.rcu_bus.shutdown()
        self.node.shutdown()

    def __enter__(self) -> "RxBench":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def t(self) -> float:
        return self.k * self.period

    def genuine(self) -> dict[str, can.Message]:
        """This cycle's sensor frames (alive counters advance); BrakeStatus echoes the
        last demand, like an ideal actuator."""
        s, t = self.scene, self.t
        left, right = self.rcu.last_demand
        lsb = self.k % 2     # one LSB of dither: a bit-identical sensor stream is frozen (redundancy.py)
        values = {
            "Steering": {"SteerAngle": self.delta + lsb * 1e-4, "SteerRate": 0.0, "SasStatus": 0},
            "Imu": {"YawRate": s.yaw_rate + lsb * 1e-4, "AccelLat": s.v * s.yaw_rate + lsb * 1e-3, "AccelLong": 0.0,
                    "ImuStatus": 0},
            "WheelSpeeds": {"WheelSpeedFront": s.v, "WheelSpeedRearLeft": s.v, "WheelSpeedRearRight": s.v,
                            "WssStatus": 0},
            "BrakeStatus": {"PressureLeft": left, "PressureRight": right, "BrakeFaults": 0},
        }
        return {n: self.enc.encode(n, v, timestamp=t) for n, v in values.items()}

    def cycle(self, frames: list[can.Message]) -> CycleOut:
        if self.k % self.sync_every == 0:
            self.node.send(can.Message(arbitration_id=self.contract["SecOcSync"].frame_id, is_extended_id=False,
                                       data=self.unit.new_epoch(), timestamp=self.t))
            self.fed += 1
        for m in frames:
            self.node.send(m)
        self.fed += len(frames)
        t = self.t
        self.rcu.cycle(t)
        sent, mode, bits, demand = [], -1, -1, (math.nan, math.nan)
        while (m := self.node.recv(timeout=0)) is not None:
            r = self.out_dec.decode(m)
            if r.name in RCU_OUT and r.status in (DecodeStatus.OK, DecodeStatus.COUNTER_REPEATED):
                sent.append(r.name)
                if r.name == "BrakeCmd":
                    demand = (r.signals["PressureDemandLeft"], r.signals["PressureDemandRight"])
                elif r.name == "RcuStatus":
                    mode, bits = int(r.signals["RcuMode"]), int(r.signals["RcuFaults"])
        out = CycleOut(t, mode, bits, demand, tuple(sent))
        self.history.append(out)
        self.k += 1
        return out

    def settle(self) -> None:
        """Let the RCU take whatever is still queued (a flood may exceed one drain)."""
        for _ in range(100):
            if self.rcu_bus.queue.empty() if hasattr(self.rcu_bus, "queue") else True:
                return
            self.cycle([])


# ---------------------------------------------------------------- generators

def random_frame(rng: random.Random) -> can.Message:
    """Any frame: ID, flags, DLC and payload drawn independently (``check=False``)."""
    ext = rng.random() < 0.2
    fid = rng.getrandbits(29) if ext else rng.getrandbits(11)
    if rng.random() < 0.1:
        fid = CAN_ERR_FLAG | rng.getrandbits(10) if ext else rng.getrandbits(10)
    n = rng.randint(0, 8)
    return can.Message(arbitration_id=fid, is_extended_id=ext, is_remote_frame=rng.random() < 0.05,
                       is_error_frame=rng.random() < 0.05, dlc=rng.randint(0, 15), data=rng.randbytes(n),
                       check=False)


def junk_frame(rng: random.Random, contract: Contract) -> can.Message:
    """A frame the RCU does not consume: it must change nothing but a counter."""
    consumed = {contract[n].frame_id for n in CONSUMED}
    r = rng.random()
    if r < 0.25:   # another node's DBC message, maybe forged with a valid CRC
        spec = rng.choice([s for s in contract.by_name.values() if s.frame_id not in consumed])
        return FrameEncoder(contract).encode(spec.name, {}, counter=rng.randrange(16))
    if r < 0.5:
        fid = rng.getrandbits(11)
        while fid in consumed:
            fid = rng.getrandbits(11)
        return can.Message(arbitration_id=fid, is_extended_id=False, data=rng.randbytes(8))
    if r < 0.75:   # a 29-bit frame whose low bits alias a consumed ID
        return can.Message(arbitration_id=rng.choice(sorted(consumed)) | (rng.getrandbits(18) << 11) or 0x800,
                           is_extended_id=True, data=rng.randbytes(8))
    return can.Message(arbitration_id=rng.getrandbits(9) | 1, is_error_frame=True, data=rng.randbytes(8))


def mutate_invalid(msg: can.Message, how: str, rng: random.Random, previous: can.Message | None,
                   contract: Contract) -> can.Message:
    """``msg`` made invalid without touching the receiver's counter state."""
    data = bytearray(msg.data)
    base = dict(arbitration_id=msg.arbitration_id, is_extended_id=False, timestamp=msg.timestamp)
    if how == "crc":
        data[0] ^= rng.randrange(1, 256)
    elif how == "bit_flip":   # E2E P2 catches every 1- and 2-bit error here (not every 3-bit one)
        for b in rng.sample(range(8, 64), rng.randint(1, 2)):
            data[b // 8] ^= 1 << (b % 8)
    elif how == "dlc":
        n = rng.choice([k for k in range(0, 9) if k != len(data)])
        data = (bytes(data) + bytes(8))[:n]
    elif how == "remote":
        return can.Message(is_remote_frame=True, dlc=len(data), **base)
    elif how == "repeat":     # the previous frame again: same counter, valid CRC
        if previous is None:
            data[0] ^= 0xFF
        else:
            return can.Message(data=bytes(previous.data), **base)
    else:
        raise ValueError(f"unknown mutation {how!r}; choose from {INVALID_MUTATIONS}")
    out = can.Message(data=bytes(data), **base)
    spec = contract.by_id[msg.arbitration_id]
    assert how == "dlc" or not crc_ok(bytes(out.data), spec.data_ids)
    return out


def out_of_range(msg: can.Message, rng: random.Random, contract: Contract) -> can.Message:
    """``msg`` with one signal beyond its DBC range, CRC and counter valid."""
    ed = FrameEditor(contract)
    spec = ed.spec_of(msg)
    assert spec is not None
    candidates = []
    for s in spec.cantools_message.signals:
        rng_ = next(((lo, hi) for n, lo, hi in spec.ranges if n == s.name), None)
        if rng_ is None:
            continue
        lo, hi = rng_
        raw_hi = ((1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1) * s.scale + s.offset
        if raw_hi > hi + s.scale:
            candidates.append((s.name, hi + (raw_hi - hi) * rng.uniform(0.2, 1.0)))
    name, value = rng.choice(candidates)
    vals = ed.values(msg)
    vals[name] = value
    return ed.reencode(msg, vals)


# ---------------------------------------------------------------- accounting

@dataclass
class Balance:
    counted: int                      # frames the counters account for
    per_message_ok: bool              # for each message: received == sum of its kinds
    mismatches: list[str] = field(default_factory=list)


def counter_balance(counters: dict[str, dict[str, int]]) -> Balance:
    """Frames accounted for by the RCU's counters, and whether each message's kinds
    sum to its ``received``.

    Two paths count frames (firmware_py/rcu.py): frames without a consumed name are
    counted once on arrival (``unknown``/``bus`` keys, and ``not_consumed`` under the
    message's name); the others are classified in the cycle (``received`` plus one
    kind). A non-consumed message whose counter or CRC is bad takes the second path,
    so one key can hold both."""
    total = 0
    bad: list[str] = []
    for key, per in counters.items():
        if key in ("rcu", "tx"):
            total += per.get("pending_overflow", 0)   # dropped before classification
            continue
        kinds = {k: v for k, v in per.items() if k not in _EVENT_KINDS}
        if key in ("unknown", "bus"):
            total += sum(kinds.values())
            continue
        direct = kinds.pop("not_consumed", 0)
        received = kinds.pop("received", 0)
        if sum(kinds.values()) != received:
            bad.append(f"{key}: received {received} != sum of kinds {sum(kinds.values())} ({per})")
        total += received + direct
    return Balance(total, not bad, bad)
