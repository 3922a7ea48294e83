"""Fault injection on the bus path: a ``can.BusABC`` wrapper driven by scenarios.

A :class:`FaultScenario` says *what* goes wrong (``kind``), *where* (``target``: a
message, ``Message.Signal``, a DBC node, or a side), *when* (``onset``,
``duration`` in s of the injector's clock) and *how* (``params``). A
:class:`FaultInjector` holds the scenarios and their state; ``injector.wrap(bus,
side)`` returns a :class:`FaultyBus` that the node uses instead of its bus. Every
frame the node receives passes through the active faults; frames it sends pass
through the transmit faults (bus-off, babbling node).

E2E stays honest. A faulty sensor or a malicious node computes the CRC like any
other node, so value faults (stuck, out-of-range, bias, drift, noise spike, spoof)
and counter faults (frozen, jump) re-encode the frame with a *valid* Profile 2
CRC: only plausibility checks can catch them. Transport faults (corrupt CRC, bit
flip, wrong DLC) break the frame the way a wire or a gateway would.

The bench's own frames are not vehicle traffic and no fault touches them: ``Sync``
(in lock-step the RCU's timer, like a CANopen SYNC) and the ``PlantTruth*``
frames (instrumentation for the logger) -- everything the PLANT node sends. The
one exception is ``controller_overrun``, which withholds Sync to model RCU cycles
that did not run.

``mask=True`` builds the *twin* of a run: every frame a fault changed, injected or
held back is dropped instead of delivered (losses, starvation and transmit faults
stay); a frame the fault re-encoded bit-identically counts as unchanged.
A receiver that treats invalid frames exactly as lost ones behaves identically in
both runs until it reports the difference; the campaign checks that (SG1).

Determinism: every random choice comes from ``random.Random(scenario.seed)``, and
time comes from the injector's clock (the campaign sets it to simulated time each
tick), never from the wall.
"""
from __future__ import annotations

import collections
import enum
import errno
import json
import math
import random
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import can

from dbc import CAN_ERR_FLAG
from dbc.codec import Contract, MessageSpec, load_contract
from dbc.e2e import COUNTER_MODULO, protect
from dbc.secoc import SECURED, SYNC as SECOC_SYNC, Key, SecuredMessage, freshness_value

SYNC = "Sync"
BENCH_NODE = "PLANT"
SIDES = ("rcu", "plant")

# SocketCAN error classes (linux/can/error.h); an error frame's ID is CAN_ERR_FLAG | classes.
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
CRTL_RX_WARNING, CRTL_TX_WARNING, CRTL_RX_PASSIVE, CRTL_TX_PASSIVE, CRTL_ACTIVE = 0x04, 0x08, 0x10, 0x20, 0x40
PROT_STUFF, PROT_LOC_CRC_SEQ = 0x04, 0x08


class FaultKind(str, enum.Enum):
    DROP_MESSAGE = "drop_message"
    DROP_NODE = "drop_node"
    DROP_ALL = "drop_all"
    BURST_LOSS = "burst_loss"
    DELAY = "delay"
    DUPLICATE = "duplicate"
    REORDER = "reorder"
    CORRUPT_CRC = "corrupt_crc"
    BIT_FLIP = "bit_flip"
    COUNTER_FROZEN = "counter_frozen"
    COUNTER_JUMP = "counter_jump"
    WRONG_DLC = "wrong_dlc"
    STUCK_SIGNAL = "stuck_signal"
    OUT_OF_RANGE = "out_of_range"
    BIAS_STEP = "bias_step"
    DRIFT = "drift"
    NOISE_SPIKE = "noise_spike"
    BABBLING_NODE = "babbling_node"
    SPOOFED_FRAME = "spoofed_frame"
    BRAKE_STUCK = "brake_stuck"
    CONTROLLER_OVERRUN = "controller_overrun"
    ERROR_FRAMES = "error_frames"
    BUS_OFF = "bus_off"
    # SecOC attacks on BrakeCmd and its freshness (the "SecOC attacks" classes below)
    FORGED_CMD = "forged_cmd"
    WRONG_KEY_CMD = "wrong_key_cmd"
    REPLAY = "replay"
    FRESHNESS_ROLLBACK = "freshness_rollback"
    WRONG_KEY_UNIT = "wrong_key_unit"
    TAMPERED_SYNC = "tampered_sync"


class TargetType(enum.Enum):
    MESSAGE = "message"     # a DBC message name, e.g. "Imu"
    SIGNAL = "signal"       # "Message.Signal", e.g. "Imu.YawRate"
    NODE = "node"           # a DBC node (BU_), e.g. "IMU"
    SIDE = "side"           # a wrapped node: "rcu" or "plant"
    BRAKE_SIDE = "brake_side"  # "left" or "right"
    NONE = "none"


@dataclass(frozen=True)
class KindInfo:
    target: TargetType
    summary: str
    defaults: Mapping[str, Any]
    e2e_valid: bool           # frames the fault produces still pass the E2E check


KINDS: dict[FaultKind, KindInfo] = {
    FaultKind.DROP_MESSAGE: KindInfo(TargetType.MESSAGE, "every frame of one message is lost", {}, False),
    FaultKind.DROP_NODE: KindInfo(TargetType.NODE, "every message a node sends is lost (node dead)", {}, False),
    FaultKind.DROP_ALL: KindInfo(TargetType.NONE, "everything is lost on every wrapped side (harness cut)", {}, False),
    FaultKind.BURST_LOSS: KindInfo(TargetType.MESSAGE, "`count` consecutive frames of a message are lost",
                                   {"count": 5}, False),
    FaultKind.DELAY: KindInfo(TargetType.MESSAGE, "frames arrive `delay` s late (a gateway queue)",
                              {"delay": 0.05}, True),
    FaultKind.DUPLICATE: KindInfo(TargetType.MESSAGE, "every frame arrives `copies` extra times",
                                  {"copies": 1}, True),
    FaultKind.REORDER: KindInfo(TargetType.MESSAGE, "consecutive frames arrive swapped in pairs", {}, True),
    FaultKind.CORRUPT_CRC: KindInfo(TargetType.MESSAGE, "the CRC byte is wrong", {"xor": 0x5A}, False),
    FaultKind.BIT_FLIP: KindInfo(TargetType.MESSAGE, "`bits` random payload bits flip (CRC left as sent)",
                                 {"bits": 1}, False),
    FaultKind.COUNTER_FROZEN: KindInfo(TargetType.MESSAGE, "the alive counter stops (valid CRC)", {}, True),
    FaultKind.COUNTER_JUMP: KindInfo(TargetType.MESSAGE, "the alive counter advances by `step` per frame (valid CRC)",
                                     {"step": 4}, True),
    FaultKind.WRONG_DLC: KindInfo(TargetType.MESSAGE, "frames arrive with `dlc` bytes", {"dlc": 6}, False),
    FaultKind.STUCK_SIGNAL: KindInfo(TargetType.SIGNAL, "a signal keeps its value at onset, or `value` (valid CRC)",
                                     {"value": None}, True),
    FaultKind.OUT_OF_RANGE: KindInfo(TargetType.SIGNAL, "a signal reads `value` beyond its DBC range (valid CRC)",
                                     {"value": None}, True),
    FaultKind.BIAS_STEP: KindInfo(TargetType.SIGNAL, "a signal reads `bias` too high from onset (valid CRC)",
                                  {"bias": None}, True),
    FaultKind.DRIFT: KindInfo(TargetType.SIGNAL, "a signal drifts at `rate` units/s from onset (valid CRC)",
                              {"rate": None}, True),
    FaultKind.NOISE_SPIKE: KindInfo(TargetType.SIGNAL, "`frames` frames carry a spike of ±`amplitude` (valid CRC)",
                                    {"amplitude": None, "frames": 1}, True),
    FaultKind.BABBLING_NODE: KindInfo(TargetType.NONE,
                                      "a node floods ID `id` at `rate` frames/s; with `starve`, every lower-priority "
                                      "frame (both ways) loses arbitration",
                                      {"id": 0x000, "rate": 3700.0, "starve": True}, False),
    FaultKind.SPOOFED_FRAME: KindInfo(TargetType.SIGNAL,
                                      "a third node sends the message with `value` (or `offset`), valid CRC and the "
                                      "next counter, just before each genuine frame",
                                      {"value": None, "offset": None}, True),
    FaultKind.BRAKE_STUCK: KindInfo(TargetType.BRAKE_SIDE,
                                    "one rear brake actuator sticks at its pressure, or `pressure` (brake unit hook)",
                                    {"pressure": None}, True),
    FaultKind.CONTROLLER_OVERRUN: KindInfo(TargetType.NONE,
                                           "the RCU's cycles do not run (Sync withheld, RX queued) for the duration",
                                           {}, True),
    FaultKind.ERROR_FRAMES: KindInfo(TargetType.SIDE,
                                     "bus errors: error frames at `rate`/s and a fraction `loss` of frames destroyed",
                                     {"rate": 100.0, "loss": 0.2, "form": "both"}, False),
    FaultKind.BUS_OFF: KindInfo(TargetType.SIDE,
                                "the node goes bus-off: error frames, no RX, TX fails (`tx`: raise|drop), restart",
                                {"tx": "raise"}, False),
    # SecOC: BrakeCmd has no E2E (its MAC replaces it); "valid" below means plausible freshness
    FaultKind.FORGED_CMD: KindInfo(TargetType.MESSAGE,
                                   "a third node sends BrakeCmd with `left`/`right` bar, the genuine frame's "
                                   "freshness byte and a random MAC, just before each genuine frame",
                                   {"left": 150.0, "right": 0.0}, True),
    FaultKind.WRONG_KEY_CMD: KindInfo(TargetType.MESSAGE,
                                      "as forged_cmd, but the MAC is a real CMAC under a wrong key over the full "
                                      "freshness value (read from the bus's SecOcSync)", {"left": 150.0, "right": 0.0},
                                      True),
    FaultKind.REPLAY: KindInfo(TargetType.MESSAGE,
                               "recorded authentic frames again: `after` s later (0: right after the original); "
                               "`new_trip`: the brake unit starts a new trip at onset and the frames of the old "
                               "trip are replayed from its start", {"after": 0.0, "new_trip": False}, True),
    FaultKind.FRESHNESS_ROLLBACK: KindInfo(TargetType.MESSAGE,
                                           "an authentic SecOcSync recorded `age` s earlier is sent after each "
                                           "genuine one: the RCU must not move back to an old epoch",
                                           {"age": 0.5}, True),
    FaultKind.WRONG_KEY_UNIT: KindInfo(TargetType.NONE,
                                       "the brake unit verifies and signs its syncs with a wrong key (brake unit "
                                       "hook)", {}, True),
    FaultKind.TAMPERED_SYNC: KindInfo(TargetType.MESSAGE,
                                      "SecOcSync arrives with its ResetCounter changed by `jump` (MAC as sent)",
                                      {"jump": 1000}, True),
}


@dataclass(frozen=True)
class FaultScenario:
    """One fault: kind, target, onset and duration (s), parameters, seed."""

    kind: FaultKind
    target: str = ""
    onset: float = 1.0
    duration: float = math.inf
    params: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    name: str = ""

    def __post_init__(self) -> None:
        try:
            kind = FaultKind(self.kind)
        except ValueError:
            raise ValueError(f"unknown fault kind {self.kind!r}; known: {', '.join(k.value for k in FaultKind)}") from None
        object.__setattr__(self, "kind", kind)
        info = KINDS[kind]
        unknown = set(self.params) - set(info.defaults)
        if unknown:
            raise ValueError(f"fault {kind.value}: unknown parameter(s) {sorted(unknown)}; "
                             f"allowed: {sorted(info.defaults) or 'none'}")
        if not (self.duration > 0) or not math.isfinite(self.onset) or self.onset < 0:
            raise ValueError(f"fault {kind.value}: onset must be >= 0 and duration > 0 "
                             f"(got onset {self.onset}, duration {self.duration})")
        if info.target is TargetType.SIDE and not self.target:
            object.__setattr__(self, "target", "rcu")
        if not self.name:
            object.__setattr__(self, "name", kind.value + (f"@{self.target}" if self.target else ""))

    def param(self, key: str) -> Any:
        return self.params.get(key, KINDS[self.kind].defaults[key])

    @property
    def end(self) -> float:
        return self.onset + self.duration

    def active(self, t: float) -> bool:
        # a small epsilon: simulated tick times are sums of float periods
        return self.onset - 1e-9 <= t < self.end - 1e-9

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind.value, "target": self.target, "onset": self.onset,
                "duration": None if math.isinf(self.duration) else self.duration,
                "params": dict(self.params), "seed": self.seed}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FaultScenario":
        known = {"kind", "target", "onset", "duration", "params", "seed", "name"}
        extra = set(d) - known
        if extra:
            raise ValueError(f"fault scenario: unknown key(s) {sorted(extra)}; allowed: {sorted(known)}")
        if "kind" not in d:
            raise ValueError("fault scenario: 'kind' is required")
        dur = d.get("duration", math.inf)
        return cls(kind=d["kind"], target=str(d.get("target", "")), onset=float(d.get("onset", 1.0)),
                   duration=math.inf if dur is None else float(dur), params=dict(d.get("params", {})),
                   seed=int(d.get("seed", 0)), name=str(d.get("name", "")))


def load_scenarios(path: str | Path) -> list[FaultScenario]:
    """Scenarios from TOML (``[[fault]]`` tables) or JSON (a list, one object, or ``{"faults": [...]}``)."""
    p = Path(path)
    text = p.read_text()
    if p.suffix.lower() == ".toml":
        data: Any = tomllib.loads(text)
        items = data.get("fault", data.get("faults"))
        if items is None:
            raise ValueError(f"{p}: no [[fault]] tables")
    else:
        data = json.loads(text)
        items = data.get("faults", [data]) if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise ValueError(f"{p}: expected a list of fault scenarios")
    return [FaultScenario.from_dict(d) for d in items]


class SteppedClock:
    """A clock the simulation sets (``set``); the injector reads it (``__call__``)."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def set(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@dataclass
class Delivery:
    """One frame handed to a node (or taken from it) by the injector: the oracle's record."""

    t: float
    side: str
    msg: can.Message
    origin: str        # genuine | modified | lost | injected | tx | tx_blocked | tx_failed


def error_frame(classes: int, data: bytes = bytes(8), timestamp: float = 0.0, form: str = "socketcan") -> can.Message:
    """An error frame as a node receives it.

    ``socketcan``: as python-can's socketcan backend delivers it (ID = the class bits,
    11-bit, ``is_error_frame``). ``candump``: as read back from a candump log,
    ``0x20000000 | classes`` as a 29-bit ID.
    """
    if form == "candump":
        return can.Message(arbitration_id=CAN_ERR_FLAG | classes, is_extended_id=True, is_error_frame=True,
                           dlc=8, data=bytes(data), timestamp=timestamp)
    return can.Message(arbitration_id=classes & 0x7FF, is_extended_id=False, is_error_frame=True,
                       dlc=8, data=bytes(data), timestamp=timestamp)


class FrameEditor:
    """Decode a frame's physical values and re-encode them with a valid E2E CRC,
    as a faulty sensor or an attacker that knows the DBC would."""

    def __init__(self, contract: Contract) -> None:
        self.contract = contract

    def spec_of(self, msg: can.Message) -> MessageSpec | None:
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return None
        return self.contract.by_id.get(msg.arbitration_id)

    def values(self, msg: can.Message) -> dict[str, float]:
        spec = self.spec_of(msg)
        assert spec is not None
        return dict(spec.cantools_message.decode(bytes(msg.data), decode_choices=False, scaling=True))

    def reencode(self, msg: can.Message, values: Mapping[str, float], counter: int | None = None) -> can.Message:
        """``msg`` with ``values`` (physical) and ``counter`` (default: its own), CRC recomputed.

        Values are clamped only to what the raw field can hold, not to the DBC range:
        out-of-range values must reach the wire."""
        spec = self.spec_of(msg)
        assert spec is not None
        cm = spec.cantools_message
        data: dict[str, float] = {}
        for s in cm.signals:
            v = float(values.get(s.name, 0.0))
            raw_lo, raw_hi = _raw_limits(s)
            phys_lo, phys_hi = sorted((raw_lo * s.scale + s.offset, raw_hi * s.scale + s.offset))
            data[s.name] = min(max(v, phys_lo), phys_hi)
        payload = bytearray(cm.encode(data, scaling=True, padding=False, strict=False))
        if spec.data_ids is not None:
            c = (bytes(msg.data)[1] & 0x0F) if counter is None else counter
            protect(payload, c % COUNTER_MODULO, spec.data_ids)
        return _copy(msg, data=bytes(payload))

    def counter_of(self, msg: can.Message) -> int:
        return bytes(msg.data)[1] & 0x0F if len(msg.data) >= 2 else 0


def _raw_limits(sig) -> tuple[int, int]:
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def _copy(msg: can.Message, **changes: Any) -> can.Message:
    data = changes.pop("data", bytes(msg.data))
    kw = dict(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
              is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
              timestamp=msg.timestamp, channel=msg.channel, is_rx=msg.is_rx, dlc=len(data), data=data)
    kw.update(changes)
    return can.Message(**kw)


class Fault:
    """The behaviour of one scenario on the bus path (subclassed per kind).

    ``rx`` maps one received frame to the frames the node gets now; ``tx`` maps a
    frame the node sends to what reaches the bus (None = blocked; may raise like a
    real interface); ``spontaneous`` returns frames that appear without a genuine
    one (released, flooded, error frames); ``on_tick`` acts on the nodes (actuator
    faults)."""

    def __init__(self, scenario: FaultScenario, contract: Contract) -> None:
        self.s = scenario
        self.contract = contract
        self.editor = FrameEditor(contract)
        self.rng = random.Random(scenario.seed)
        self.affected = 0          # frames this fault changed, dropped or injected
        self.first_effect: float | None = None
        self._ids = self._target_ids()

    # -- targeting -----------------------------------------------------------------
    def _target_ids(self) -> set[int] | None:
        info = KINDS[self.s.kind]
        t = self.s.target
        if info.target is TargetType.MESSAGE:
            return {self.contract[self._message_name(t)].frame_id}
        if info.target is TargetType.SIGNAL:
            msg, _, sig = t.partition(".")
            spec = self.contract[self._message_name(msg)]
            names = [s.name for s in spec.cantools_message.signals]
            if sig not in names or sig in ("CRC", "Counter"):
                raise ValueError(f"fault {self.s.kind.value}: target {t!r} needs Message.Signal, signals of {msg}: "
                                 f"{[n for n in names if n not in ('CRC', 'Counter')]}")
            return {spec.frame_id}
        if info.target is TargetType.NODE:
            nodes = {n.name for n in self.contract.db.nodes}
            if t not in nodes:
                raise ValueError(f"fault {self.s.kind.value}: target {t!r} is not a DBC node; nodes: {sorted(nodes)}")
            if t == BENCH_NODE:
                raise ValueError(f"fault {self.s.kind.value}: {BENCH_NODE} is the bench, never faulted")
            return {s.frame_id for s in self.contract.by_name.values() if t in s.senders}
        if info.target is TargetType.SIDE and t not in SIDES:
            raise ValueError(f"fault {self.s.kind.value}: target {t!r} must be one of {SIDES}")
        if info.target is TargetType.BRAKE_SIDE and t not in ("left", "right"):
            raise ValueError(f"fault {self.s.kind.value}: target {t!r} must be 'left' or 'right'")
        return None

    def _message_name(self, name: str) -> str:
        if BENCH_NODE in self.contract[name].senders:
            raise ValueError(f"fault {self.s.kind.value}: {name} is a bench frame (Sync is the bench's time base, "
                             "PlantTruth* its instrumentation) and is never faulted; "
                             "use controller_overrun to skip RCU cycles")
        return name

    def targets(self, msg: can.Message) -> bool:
        return self._ids is None or (not msg.is_error_frame and not msg.is_extended_id
                                     and msg.arbitration_id in self._ids)

    @property
    def signal(self) -> str:
        return self.s.target.partition(".")[2]

    def _effect(self, t: float, n: int = 1) -> None:
        self.affected += n
        if self.first_effect is None:
            self.first_effect = t

    # -- behaviour (defaults: pass through) ------------------------------------------
    def rx(self, msg: can.Message, t: float, side: str) -> list[can.Message]:
        return [msg]

    def tx(self, msg: can.Message, t: float, side: str) -> can.Message | None:
        return msg

    def spontaneous(self, t: float, side: str) -> list[can.Message]:
        return []

    def on_tick(self, plant: object, rcu: object, t: float) -> None:
        pass


class Drop(Fault):
    """drop_message / drop_node / drop_all: the frames never arrive."""

    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg) and not is_bench_frame(self.contract, msg):
            self._effect(t)
            return []
        return [msg]


class BurstLoss(Fault):
    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.left = int(scenario.param("count"))
        if self.left < 1:
            raise ValueError("burst_loss: count must be >= 1")

    def rx(self, msg, t, side):
        if self.left > 0 and t >= self.s.onset - 1e-9 and self.targets(msg):
            self.left -= 1
            self._effect(t)
            return []
        return [msg]


class Delay(Fault):
    """Frames are held and handed over ``delay`` s later, restamped with their arrival time."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.delay = float(scenario.param("delay"))
        if self.delay <= 0:
            raise ValueError("delay: delay must be > 0 s")
        self.held: dict[str, collections.deque] = collections.defaultdict(collections.deque)

    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg):
            self._effect(t)
            self.held[side].append((t + self.delay, msg))
            return []
        return [msg]

    def spontaneous(self, t, side):
        out = []
        q = self.held[side]
        while q and q[0][0] <= t + 1e-9:
            due, m = q.popleft()
            out.append(_copy(m, timestamp=max(float(m.timestamp or 0.0), due)))
        return out


class Duplicate(Fault):
    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg):
            n = int(self.s.param("copies"))
            self._effect(t, n)
            return [msg] + [_copy(msg) for _ in range(n)]
        return [msg]


class Reorder(Fault):
    """Hold one frame, then hand over the next one before it."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.held: dict[str, can.Message | None] = {}

    def rx(self, msg, t, side):
        if not self.targets(msg):
            return [msg]
        held = self.held.get(side)
        if held is not None:
            self.held[side] = None
            self._effect(t)
            return [msg, held]
        if self.s.active(t):
            self.held[side] = msg
            return []
        return [msg]


class CorruptCrc(Fault):
    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg) and len(msg.data) >= 1:
            x = int(self.s.param("xor")) & 0xFF or 0x01
            data = bytearray(msg.data)
            data[0] ^= x
            self._effect(t)
            return [_copy(msg, data=bytes(data))]
        return [msg]


class BitFlip(Fault):
    """Flip distinct random bits of bytes 1..N-1 (the CRC-covered part); the CRC stays as sent."""

    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg) and len(msg.data) >= 2:
            data = bytearray(msg.data)
            nbits = (len(data) - 1) * 8
            for b in self.rng.sample(range(nbits), min(int(self.s.param("bits")), nbits)):
                data[1 + b // 8] ^= 1 << (b % 8)
            self._effect(t)
            return [_copy(msg, data=bytes(data))]
        return [msg]


class CounterFrozen(Fault):
    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.frozen: int | None = None

    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg):
            if self.frozen is None:
                self.frozen = self.editor.counter_of(msg)
            self._effect(t)
            return [self.editor.reencode(msg, self.editor.values(msg), counter=self.frozen)]
        return [msg]


class CounterJump(Fault):
    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.step = int(scenario.param("step"))
        self.counter: int | None = None

    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg):
            c = self.editor.counter_of(msg)
            self.counter = c if self.counter is None else (self.counter + self.step) % COUNTER_MODULO
            self._effect(t)
            return [self.editor.reencode(msg, self.editor.values(msg), counter=self.counter)]
        return [msg]


class WrongDlc(Fault):
    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg):
            n = int(self.s.param("dlc"))
            if not 0 <= n <= 8:
                raise ValueError("wrong_dlc: dlc must be 0..8")
            data = bytes(msg.data)[:n].ljust(n, b"\0")
            self._effect(t)
            return [_copy(msg, data=data)]
        return [msg]


class SignalFault(Fault):
    """Base of the value faults: change one physical signal, re-encode with a valid CRC."""

    def value(self, v: float, t: float) -> float:
        raise NotImplementedError

    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg) and len(msg.data) == self.contract.by_id[msg.arbitration_id].length:
            vals = self.editor.values(msg)
            new = self.value(vals[self.signal], t)
            if new is None:
                return [msg]
            vals[self.signal] = new
            self._effect(t)
            return [self.editor.reencode(msg, vals)]
        return [msg]

    def _signal_range(self) -> tuple[float, float]:
        spec = self.contract.by_id[next(iter(self._ids or ()))]
        for name, lo, hi in spec.ranges:
            if name == self.signal:
                return lo, hi
        raise ValueError(f"{self.s.target}: no range")

    def _required(self, key: str) -> float:
        v = self.s.param(key)
        if v is None:
            raise ValueError(f"fault {self.s.kind.value} on {self.s.target}: parameter {key!r} is required")
        return float(v)


class StuckSignal(SignalFault):
    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.stuck = scenario.param("value")

    def value(self, v, t):
        if self.stuck is None:
            self.stuck = v
        return float(self.stuck)


class OutOfRange(SignalFault):
    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        lo, hi = self._signal_range()
        v = scenario.param("value")
        self.forced = float(v) if v is not None else hi + 0.25 * (hi - lo)
        if lo <= self.forced <= hi:
            raise ValueError(f"out_of_range: value {self.forced} is inside {self.s.target}'s range [{lo}, {hi}]")

    def value(self, v, t):
        return self.forced


class BiasStep(SignalFault):
    def value(self, v, t):
        return v + self._required("bias")


class Drift(SignalFault):
    def value(self, v, t):
        return v + self._required("rate") * (t - self.s.onset)


class NoiseSpike(SignalFault):
    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.left = int(scenario.param("frames"))
        self.sign = self.rng.choice((-1.0, 1.0))

    def value(self, v, t):
        if self.left <= 0:
            return None
        self.left -= 1
        return v + self.sign * self._required("amplitude")


class Spoof(SignalFault):
    """A third node that sniffs the bus: before each genuine frame it sends the same
    message with the next counter, its own value and a valid CRC. The genuine frame
    then repeats that counter and is the one a receiver rejects."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        if scenario.param("value") is None and scenario.param("offset") is None:
            raise ValueError("spoofed_frame: give 'value' or 'offset'")

    def rx(self, msg, t, side):
        if self.s.active(t) and self.targets(msg) and len(msg.data) == self.contract.by_id[msg.arbitration_id].length:
            vals = self.editor.values(msg)
            v = self.s.param("value")
            vals[self.signal] = float(v) if v is not None else vals[self.signal] + float(self.s.param("offset"))
            self._effect(t)
            return [self.editor.reencode(msg, vals), msg]
        return [msg]


class Babble(Fault):
    """A high-priority flood. With ``starve`` every frame whose ID is above the
    babbler's loses arbitration for the whole fault: lost on receive, never sent."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.id = int(scenario.param("id"))
        self.rate = float(scenario.param("rate"))
        self.sent: dict[str, int] = collections.defaultdict(int)

    def _starves(self, msg: can.Message) -> bool:
        return (bool(self.s.param("starve")) and not msg.is_error_frame and msg.arbitration_id > self.id
                and not is_bench_frame(self.contract, msg))

    def rx(self, msg, t, side):
        if self.s.active(t) and self._starves(msg):
            self._effect(t)
            return []
        return [msg]

    def tx(self, msg, t, side):
        if self.s.active(t) and self._starves(msg):
            return None
        return msg

    def spontaneous(self, t, side):
        due = frames_due(self.s, t, self.rate)
        n = due - self.sent[side]
        self.sent[side] = due
        self._effect(t, max(n, 0))
        return [can.Message(arbitration_id=self.id, is_extended_id=False, timestamp=t, dlc=8,
                            data=bytes(self.rng.getrandbits(8) for _ in range(8))) for _ in range(n)]


def frames_due(s: FaultScenario, t: float, rate: float) -> int:
    """How many frames a source sending at ``rate``/s from ``s.onset`` until ``s.end``
    has sent by time ``t`` (those sent since the last look are in the RX queue now)."""
    if t < s.onset - 1e-9:
        return 0
    total = math.ceil(s.duration * rate - 1e-6) if math.isfinite(s.duration) else math.inf
    return int(min(math.floor((t - s.onset) * rate + 1e-6) + 1, total))


class BrakeStuck(Fault):
    """One rear actuator sticks, through the brake unit's fault hook
    (``plant.brake_unit.inject_stuck(side, pressure)``; ``pressure`` None = where it is)."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.applied = False

    def on_tick(self, plant, rcu, t):
        unit = brake_unit_of(plant)
        if self.s.active(t) and not self.applied:
            unit.inject_stuck(self.s.target, self.s.param("pressure"))
            self.applied = True
            self._effect(t)
        elif self.applied and not self.s.active(t):
            unit.inject_stuck(None)
            self.applied = False


def brake_unit_of(plant: object) -> Any:
    unit = getattr(plant, "brake_unit", None)
    if unit is None or not callable(getattr(unit, "inject_stuck", None)):
        raise ValueError("brake_stuck: the plant has no brake_unit with an inject_stuck(side, pressure) hook")
    return unit


class Overrun(Fault):
    """The RCU's cycles do not run: its Sync frames are withheld (cycles skipped, as a
    fixed-rate scheduler skips them), other frames wait in its RX FIFO and arrive
    together when it runs again."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.held: list[can.Message] = []

    def rx(self, msg, t, side):
        if side != "rcu" or not self.s.active(t):
            return [msg]
        self._effect(t)
        if not _is_sync(self.contract, msg):
            self.held.append(msg)
        return []

    def spontaneous(self, t, side):
        if side == "rcu" and self.held and not self.s.active(t):
            out, self.held = self.held, []
            return out
        return []


class ErrorFrames(Fault):
    """A noisy bus: error frames at ``rate``/s with rising error counters, and a
    fraction ``loss`` of the frames destroyed (seeded)."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.sent = 0
        form = scenario.param("form")
        if form not in ("socketcan", "candump", "both"):
            raise ValueError("error_frames: form must be socketcan, candump or both")

    def rx(self, msg, t, side):
        if side == self.s.target and self.s.active(t) and not is_bench_frame(self.contract, msg) \
                and self.rng.random() < float(self.s.param("loss")):
            self._effect(t)
            return []
        return [msg]

    def spontaneous(self, t, side):
        if side != self.s.target:
            return []
        due = frames_due(self.s, t, float(self.s.param("rate")))
        out = []
        form = self.s.param("form")
        while self.sent < due:
            k = self.sent
            self.sent += 1
            rec = min(255, 8 * (k + 1))   # RX error counter climbing with each bus error
            status = CRTL_RX_WARNING if rec < 128 else CRTL_RX_PASSIVE
            data = bytes((0, status, PROT_STUFF, PROT_LOC_CRC_SEQ, 0, 0, 0, rec))
            f = form if form != "both" else ("socketcan", "candump")[k % 2]
            out.append(error_frame(CAN_ERR_PROT | CAN_ERR_CRTL | CAN_ERR_BUSERROR | CAN_ERR_CNT, data, t, f))
        self._effect(t, len(out))
        return out


class BusOff(Fault):
    """The node's controller goes bus-off: it is told so by error frames, receives
    nothing, and its sends fail (``tx="raise"``: ``CanOperationError`` with ENETDOWN,
    as python-can's socketcan raises; ``drop``: silently lost). At the end the
    controller restarts (CAN_ERR_RESTARTED) and traffic resumes."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.announced = False
        self.restarted = False
        if scenario.param("tx") not in ("raise", "drop"):
            raise ValueError("bus_off: tx must be 'raise' or 'drop'")

    def rx(self, msg, t, side):
        if side == self.s.target and self.s.active(t) and not is_bench_frame(self.contract, msg):
            self._effect(t)
            return []
        return [msg]

    def tx(self, msg, t, side):
        if side == self.s.target and self.s.active(t) and not is_bench_frame(self.contract, msg):
            if self.s.param("tx") == "raise":
                raise can.CanOperationError("Failed to transmit: Network is down (injected bus-off)", errno.ENETDOWN)
            return None
        return msg

    def spontaneous(self, t, side):
        if side != self.s.target:
            return []
        if self.s.active(t) and not self.announced:
            self.announced = True
            self._effect(t, 3)
            return [error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, bytes((0, CRTL_TX_WARNING, 0, 0, 0, 0, 96, 0)), t),
                     error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, bytes((0, CRTL_TX_PASSIVE, 0, 0, 0, 0, 128, 0)), t),
                     error_frame(CAN_ERR_BUSOFF | CAN_ERR_CNT, bytes((0, 0, 0, 0, 0, 0, 255, 0)), t)]
        if self.announced and not self.restarted and not self.s.active(t):
            self.restarted = True
            return [error_frame(CAN_ERR_RESTARTED | CAN_ERR_CRTL, bytes((0, CRTL_ACTIVE, 0, 0, 0, 0, 0, 0)), t)]
        return []


# ------------------------------------------------------------------ SecOC attacks
# Forged, wrong-key and replayed BrakeCmd frames, a rolled-back or tampered SecOcSync, a
# brake unit with the wrong key. The attacker is a third node that sees every frame both
# nodes receive (rx on either side) and injects its own; it knows the DBC and everything on
# the bus, never the key. Every injected frame is the fault's, so the twin run (mask) drops
# exactly them and SG6 can compare. Random MACs and the attacker's key come from the seed.

def _attacker_key(rng) -> Key:
    return Key(bytes(rng.getrandbits(8) for _ in range(16)))


class _CmdAttack(Fault):
    """Base: a forged BrakeCmd just before each genuine one, with the attacker's pressures."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.cmd = SecuredMessage.of(contract, SECURED)
        self.sync = SecuredMessage.of(contract, SECOC_SYNC)
        self.epoch: tuple[int, int] | None = None      # (trip, reset) read off the bus

    def _payload(self, msg: can.Message) -> bytearray:
        vals = self.editor.values(msg)
        vals["PressureDemandLeft"] = float(self.s.param("left"))
        vals["PressureDemandRight"] = float(self.s.param("right"))
        return bytearray(self.editor.reencode(msg, vals).data)

    def _forge(self, msg: can.Message) -> bytes:
        raise NotImplementedError

    def rx(self, msg, t, side):
        if side == "rcu" and not msg.is_error_frame and msg.arbitration_id == self.sync.frame_id and len(msg.data) == 8:
            d = bytes(msg.data)   # the attacker reads the epoch the brake unit announces (no MAC check: it cannot)
            self.epoch = (int.from_bytes(d[:2], "little"), self.sync.tx_freshness(d))
        if side != "plant" or not self.s.active(t) or not self.targets(msg) or len(msg.data) != 8:
            return [msg]
        self._effect(t)
        return [_copy(msg, data=self._forge(msg)), msg]


class ForgedCmd(_CmdAttack):
    """The genuine frame's freshness byte, a random 24-bit MAC."""

    def _forge(self, msg):
        p = self._payload(msg)
        p[5:8] = bytes(self.rng.getrandbits(8) for _ in range(3))
        return bytes(p)


class WrongKeyCmd(_CmdAttack):
    """A real CMAC over the full freshness value the brake unit expects, under the attacker's key."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.cmac = _attacker_key(self.rng).cmac()

    def _forge(self, msg):
        p = self._payload(msg)
        m = self.cmd.tx_freshness(bytes(msg.data))
        trip, reset = self.epoch if self.epoch is not None else (0, 0)
        return bytes(self.cmd.apply(self.cmac, p, freshness_value(trip, reset, m)))


class Replay(Fault):
    """Authentic BrakeCmd frames recorded from the start of the run, sent again."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.after = float(scenario.param("after"))
        self.new_trip = bool(scenario.param("new_trip"))
        if self.after < 0:
            raise ValueError("replay: 'after' must be >= 0 s")
        self.tape: list[tuple[float, can.Message]] = []
        self.played = 0
        self.tripped = False

    def on_tick(self, plant, rcu, t):
        if self.new_trip and not self.tripped and self.s.active(t):
            brake_unit_of(plant).new_trip()   # a power cycle of the brake unit: a new trip counter
            self.tripped = True

    def rx(self, msg, t, side):
        if side != "plant" or not self.targets(msg) or msg.is_error_frame:
            return [msg]
        active = self.s.active(t)
        if not active:
            if t < self.s.onset:
                self.tape.append((t, msg))
            return [msg]
        if self.after == 0 and not self.new_trip:
            self._effect(t)
            return [msg, _copy(msg)]      # right after the original: the same bytes again
        # the tape from its start (new trip) or from `after` s ago, one frame per genuine one
        due = (t - self.s.onset) if self.new_trip else (t - self.after)
        out = []
        while self.played < len(self.tape) and self.tape[self.played][0] <= due + 1e-9:
            out.append(_copy(self.tape[self.played][1]))
            self.played += 1
        if not self.new_trip:
            self.tape.append((t, msg))
        if out:
            self._effect(t, len(out))
        return out + [msg]


class FreshnessRollback(Fault):
    """After each genuine SecOcSync at the RCU, an authentic one from `age` s before."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.age = float(scenario.param("age"))
        self.tape: collections.deque[tuple[float, can.Message]] = collections.deque()

    def rx(self, msg, t, side):
        if side != "rcu" or not self.targets(msg) or msg.is_error_frame:
            return [msg]
        self.tape.append((t, msg))
        if not self.s.active(t):
            return [msg]
        old = None
        while self.tape and self.tape[0][0] <= t - self.age + 1e-9:
            old = self.tape.popleft()[1]
        if old is None:
            return [msg]
        self._effect(t)
        return [msg, _copy(old)]


class TamperedSync(Fault):
    """SecOcSync with its ResetCounter moved by `jump`, the MAC left as sent."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.jump = int(scenario.param("jump"))

    def rx(self, msg, t, side):
        if side != "rcu" or not self.s.active(t) or not self.targets(msg) or len(msg.data) != 8:
            return [msg]
        d = bytearray(msg.data)
        reset = (int.from_bytes(d[2:5], "big") + self.jump) % (1 << 24)
        d[2:5] = reset.to_bytes(3, "big")
        self._effect(t)
        return [_copy(msg, data=bytes(d))]


class WrongKeyUnit(Fault):
    """The brake unit's key is replaced by another for the duration (brake unit hook)."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.wrong = _attacker_key(self.rng)
        self.right = None
        self.done = False

    def on_tick(self, plant, rcu, t):
        unit = brake_unit_of(plant)
        if self.s.active(t) and self.right is None and not self.done:
            self.right = unit.secoc.rekey(self.wrong)
            self._effect(t)
        elif self.right is not None and not self.s.active(t):
            unit.secoc.rekey(self.right)      # the right key back
            self.right, self.done = None, True


SECOC_FAULT_CLASSES: dict[FaultKind, type[Fault]] = {
    FaultKind.FORGED_CMD: ForgedCmd, FaultKind.WRONG_KEY_CMD: WrongKeyCmd, FaultKind.REPLAY: Replay,
    FaultKind.FRESHNESS_ROLLBACK: FreshnessRollback, FaultKind.TAMPERED_SYNC: TamperedSync,
    FaultKind.WRONG_KEY_UNIT: WrongKeyUnit,
}


FAULT_CLASSES: dict[FaultKind, type[Fault]] = {
    **SECOC_FAULT_CLASSES,
    FaultKind.DROP_MESSAGE: Drop, FaultKind.DROP_NODE: Drop, FaultKind.DROP_ALL: Drop,
    FaultKind.BURST_LOSS: BurstLoss, FaultKind.DELAY: Delay, FaultKind.DUPLICATE: Duplicate,
    FaultKind.REORDER: Reorder, FaultKind.CORRUPT_CRC: CorruptCrc, FaultKind.BIT_FLIP: BitFlip,
    FaultKind.COUNTER_FROZEN: CounterFrozen, FaultKind.COUNTER_JUMP: CounterJump, FaultKind.WRONG_DLC: WrongDlc,
    FaultKind.STUCK_SIGNAL: StuckSignal, FaultKind.OUT_OF_RANGE: OutOfRange, FaultKind.BIAS_STEP: BiasStep,
    FaultKind.DRIFT: Drift, FaultKind.NOISE_SPIKE: NoiseSpike, FaultKind.BABBLING_NODE: Babble,
    FaultKind.SPOOFED_FRAME: Spoof, FaultKind.BRAKE_STUCK: BrakeStuck,
    FaultKind.CONTROLLER_OVERRUN: Overrun, FaultKind.ERROR_FRAMES: ErrorFrames, FaultKind.BUS_OFF: BusOff,
}
assert set(FAULT_CLASSES) == set(FaultKind) == set(KINDS)


def _is_sync(contract: Contract, msg: can.Message) -> bool:
    return (not msg.is_error_frame and not msg.is_extended_id
            and msg.arbitration_id == contract[SYNC].frame_id)


def same_frame(a: can.Message, b: can.Message) -> bool:
    """Identical on the wire (ID, flags, DLC, payload)."""
    return (a.arbitration_id == b.arbitration_id and a.is_extended_id == b.is_extended_id
            and a.is_remote_frame == b.is_remote_frame and a.is_error_frame == b.is_error_frame
            and a.dlc == b.dlc and bytes(a.data) == bytes(b.data))


def is_bench_frame(contract: Contract, msg: can.Message) -> bool:
    """Sent by the PLANT node (Sync, PlantTruth*): the bench's, not the vehicle's."""
    if msg.is_error_frame or msg.is_extended_id:
        return False
    spec = contract.by_id.get(msg.arbitration_id)
    return spec is not None and BENCH_NODE in spec.senders


class FaultInjector:
    """The scenarios and their state, shared by every bus it wraps.

    ``clock`` gives the time the scenarios' onsets refer to (the campaign passes a
    :class:`SteppedClock` set to simulated time; default: the newest frame
    timestamp seen). ``record`` keeps every delivery for the oracle."""

    def __init__(self, scenarios: Iterable[FaultScenario] = (), contract: Contract | None = None,
                 clock: Callable[[], float] | None = None, record: bool = True, mask: bool = False) -> None:
        self.contract = contract or load_contract()
        self.mask = mask
        self.scenarios = list(scenarios)
        self.faults = [FAULT_CLASSES[s.kind](s, self.contract) for s in self.scenarios]
        self._clock = clock
        self._latest = 0.0
        self.record = record
        self.deliveries: list[Delivery] = []
        self.buses: dict[str, "FaultyBus"] = {}

    def now(self) -> float:
        return self._clock() if self._clock is not None else self._latest

    def wrap(self, bus: can.BusABC, side: str = "rcu") -> "FaultyBus":
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        fb = FaultyBus(bus, self, side)
        self.buses[side] = fb
        return fb

    def wrapper(self, side: str) -> Callable[[can.BusABC], can.BusABC]:
        """A ``BusWrapper`` for ``run_closed_loop(rcu_bus_wrapper=..., plant_bus_wrapper=...)``."""
        return lambda bus: self.wrap(bus, side)

    def on_tick(self, plant: object, rcu: object, tick: int) -> None:
        """The closed loop's per-tick hook: set the clock to the plant's time, apply
        actuator faults."""
        t = float(getattr(plant, "t", tick))
        if isinstance(self._clock, SteppedClock):
            self._clock.set(t)
        for f in self.faults:
            f.on_tick(plant, rcu, self.now())

    # -- the frame path ----------------------------------------------------------------
    def _note(self, msg: can.Message) -> None:
        ts = float(msg.timestamp or 0.0)
        if ts > self._latest:
            self._latest = ts

    def receive(self, msg: can.Message, side: str) -> list[can.Message]:
        self._note(msg)
        t = self.now()
        frames = [msg]
        for f in self.faults:
            nxt: list[can.Message] = []
            for m in frames:
                nxt.extend(f.rx(m, t, side))
            frames = nxt
        # the first output frame bit-identical to the input is the genuine one (a re-encode
        # that changed nothing, e.g. the first frame of a frozen counter, is not a fault)
        gi = next((i for i, m in enumerate(frames) if m is msg or same_frame(m, msg)), None)
        if self.mask:
            frames = [frames[gi]] if gi is not None else []
            gi = 0 if frames else None
        if self.record:
            for i, m in enumerate(frames):
                self.deliveries.append(Delivery(t, side, m, "genuine" if i == gi else "modified"))
        if not frames and self.record:
            self.deliveries.append(Delivery(t, side, msg, "lost"))
        return frames

    def spontaneous(self, side: str, accept: Callable[[can.Message], bool] = lambda m: True) -> list[can.Message]:
        """Frames that appear on ``side`` now without a genuine one; ``accept`` is the
        node's acceptance filter."""
        t = self.now()
        out: list[can.Message] = []
        for f in self.faults:
            out.extend(m for m in f.spontaneous(t, side) if accept(m))
        if self.mask:
            out = []
        if self.record:
            for m in out:
                self.deliveries.append(Delivery(t, side, m, "injected"))
        return out

    def transmit(self, msg: can.Message, side: str) -> can.Message | None:
        t = self.now()
        out: can.Message | None = msg
        try:
            for f in self.faults:
                if out is None:
                    break
                out = f.tx(out, t, side)
        except can.CanError:
            if self.record:
                self.deliveries.append(Delivery(t, side, msg, "tx_failed"))
            raise
        if self.record:
            self.deliveries.append(Delivery(t, side, msg, "tx" if out is not None else "tx_blocked"))
        return out

    def effects(self) -> list[dict]:
        return [{"name": f.s.name, "affected": f.affected, "first_effect": f.first_effect} for f in self.faults]


class FaultyBus(can.BusABC):
    """A node's view of the bus with the injector's faults applied.

    Frames from the inner bus have passed its acceptance filters; injected frames
    pass the same filters, except error frames, which a SocketCAN node always
    receives (``dbc.bus.open_bus`` sets CAN_RAW_ERR_FILTER)."""

    def __init__(self, inner: can.BusABC, injector: FaultInjector, side: str) -> None:
        self.inner = inner
        self.injector = injector
        self.side = side
        self._out: collections.deque[can.Message] = collections.deque()
        self._ready = False
        super().__init__(channel=getattr(inner, "channel_info", "faulty"))
        self._ready = True
        self.channel_info = f"faults({getattr(inner, 'channel_info', '?')})"

    def set_filters(self, filters=None) -> None:
        if getattr(self, "_ready", False):  # BusABC.__init__ calls this too: keep the inner's filters then
            self.inner.set_filters(filters)
        super().set_filters(None)  # filtering is the inner bus's; this wrapper passes all

    def _accepts(self, msg: can.Message) -> bool:
        return msg.is_error_frame or self.inner._matches_filters(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._out:
            self._out.extend(self.injector.spontaneous(self.side, self._accepts))
        wait = timeout
        while not self._out:
            # a dropped frame must not end a non-blocking drain: keep pulling what is queued
            m = self.inner.recv(timeout=wait)
            if m is None:
                return None, True
            self._out.extend(self.injector.receive(m, self.side))
            wait = 0.0
        return self._out.popleft(), True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        out = self.injector.transmit(msg, self.side)
        if out is not None:
            self.inner.send(out, timeout=timeout)

    @property
    def state(self) -> can.BusState:
        return self.inner.state

    def fileno(self) -> int:
        return self.inner.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()

    def __del__(self) -> None:
        # a runner that shuts the inner bus down (run_closed_loop does) has closed this view too
        if getattr(getattr(self, "inner", None), "_is_shutdown", False):
            self._is_shutdown = True
        super().__del__()
