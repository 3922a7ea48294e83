"""Frame codec over ``trike.dbc``: physical values <-> ``can.Message`` with E2E applied.

``FrameEncoder.encode(name, values)`` returns a ready-to-send ``can.Message`` (alive
counter and CRC applied, values saturated to the DBC range like a real sensor's
output). ``FrameDecoder.decode(msg)`` returns the signals plus a status that says
exactly what is wrong; no input, however malformed, raises out of it. Validity is
decided here, once, at the edge: the rest of a node trusts ``DecodedFrame.ok``.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

import can
import cantools
from cantools.database.can import Database, Message

from . import DBC_PATH
from .e2e import COUNTER_MODULO, counter_delta, crc_ok, protect

E2E_SIGNALS = ("CRC", "Counter")
ERROR_FLAG = 0x20000000  # SocketCAN CAN_ERR_FLAG as it appears in candump IDs


class DecodeStatus(enum.Enum):
    OK = "ok"
    UNKNOWN_ID = "unknown_id"          # not in the DBC
    NOT_CONSUMED = "not_consumed"      # in the DBC, but this node does not consume it
    EXTENDED_ID = "extended_id"        # 29-bit frame on an 11-bit-only network
    REMOTE_FRAME = "remote_frame"
    ERROR_FRAME = "error_frame"
    WRONG_DLC = "wrong_dlc"
    CRC_ERROR = "crc_error"
    COUNTER_REPEATED = "counter_repeated"
    COUNTER_JUMP = "counter_jump"      # more frames lost than tolerated
    OUT_OF_RANGE = "out_of_range"      # a physical value outside the DBC [min, max]


@dataclass(frozen=True)
class MessageSpec:
    """What a node needs to know about one DBC message."""

    name: str
    frame_id: int
    length: int
    cycle_time: float                     # s, from GenMsgCycleTime
    senders: tuple[str, ...]
    data_ids: tuple[int, ...] | None       # E2E Profile 2 Data ID list, None if unprotected
    ranges: tuple[tuple[str, float, float], ...]  # (signal, min, max) checked on decode
    cantools_message: Message = field(repr=False, compare=False)

    @property
    def protected(self) -> bool:
        return self.data_ids is not None


class Contract:
    """The loaded DBC with the per-message facts the codec needs (read once)."""

    def __init__(self, db: Database, path: Path | None = None) -> None:
        self.db = db
        self.path = path
        self.by_name: dict[str, MessageSpec] = {}
        self.by_id: dict[int, MessageSpec] = {}
        for m in db.messages:
            spec = _spec_from_message(m)
            self.by_name[m.name] = spec
            self.by_id[m.frame_id] = spec

    def __getitem__(self, name: str) -> MessageSpec:
        try:
            return self.by_name[name]
        except KeyError:
            raise KeyError(f"message {name!r} is not in {self.path or 'the DBC'}; "
                           f"known: {sorted(self.by_name)}") from None

    def ids(self, names: Iterable[str]) -> list[int]:
        return [self[n].frame_id for n in names]


def _spec_from_message(m: Message) -> MessageSpec:
    attrs = m.dbc.attributes if m.dbc is not None else {}
    data_ids = None
    if "E2EDataIDList" in attrs and attrs["E2EDataIDList"].value:
        raw = str(attrs["E2EDataIDList"].value)
        try:
            data_ids = tuple(int(x, 0) for x in raw.split(","))
        except ValueError:
            raise ValueError(f"message {m.name}: E2EDataIDList {raw!r} is not a comma list of integers") from None
        if len(data_ids) != COUNTER_MODULO or not all(0 <= d <= 255 for d in data_ids):
            raise ValueError(f"message {m.name}: E2EDataIDList needs 16 values in 0..255, got {raw!r}")
    if m.cycle_time is None or m.cycle_time <= 0:
        raise ValueError(f"message {m.name}: GenMsgCycleTime missing or not positive")
    inf = float("inf")
    ranges = tuple((s.name, -inf if s.minimum is None else float(s.minimum),
                    inf if s.maximum is None else float(s.maximum))
                   for s in m.signals if s.name not in E2E_SIGNALS)
    return MessageSpec(m.name, m.frame_id, m.length, m.cycle_time / 1000.0, tuple(m.senders),
                       data_ids, ranges, m)


def load_contract(path: str | Path | None = None) -> Contract:
    """Load ``trike.dbc`` (or another DBC with the same conventions)."""
    p = Path(path) if path is not None else DBC_PATH
    return Contract(cantools.database.load_file(str(p)), p)


@dataclass
class DecodedFrame:
    """Result of decoding one frame. ``signals`` is empty unless the payload was decodable."""

    status: DecodeStatus
    frame_id: int
    timestamp: float
    name: str | None = None
    signals: dict[str, float] = field(default_factory=dict)
    counter: int | None = None
    counter_jump: int = 0         # frames lost before this one (counter delta - 1)
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.status is DecodeStatus.OK


class FrameEncoder:
    """Encodes physical values to protected frames; keeps one alive counter per message."""

    def __init__(self, contract: Contract | None = None) -> None:
        self.contract = contract or load_contract()
        self._counters: dict[str, int] = {}

    def encode(self, name: str, values: Mapping[str, float], timestamp: float = 0.0,
               counter: int | None = None) -> can.Message:
        """Frame for ``name`` with ``values`` (physical units). Missing signals are 0,
        values beyond the DBC range saturate at its limit. ``counter`` overrides the
        alive counter (for fault injection); otherwise it advances by one per call."""
        spec = self.contract[name]
        data: dict[str, float] = {"CRC": 0, "Counter": 0} if spec.data_ids is not None else {}
        for sname, lo, hi in spec.ranges:
            v = float(values.get(sname, 0.0))
            if not (lo <= v <= hi):  # saturate like a sensor; NaN becomes 0
                v = 0.0 if v != v else (hi if v > hi else lo)
            data[sname] = v
        payload = bytearray(spec.cantools_message.encode(data, scaling=True, padding=False, strict=False))
        if spec.data_ids is not None:
            if counter is None:
                counter = self._counters.get(name, -1) + 1
            counter %= COUNTER_MODULO
            self._counters[name] = counter
            protect(payload, counter, spec.data_ids)
        return can.Message(arbitration_id=spec.frame_id, data=payload, is_extended_id=False,
                           timestamp=timestamp, dlc=len(payload))


class FrameDecoder:
    """Decodes received frames and checks them: ID, DLC, E2E CRC and counter, range.

    ``consumed`` names the messages this node consumes; others in the DBC come back
    as NOT_CONSUMED with their signals decoded (diagnostic tools pass ``None`` to
    consume all). Counter continuity is tracked per message: a repeat is an error;
    a jump of up to ``max_counter_jump`` lost frames is accepted (the data is fresh
    and its CRC good) and reported in ``counter_jump``; a larger one is COUNTER_JUMP.
    """

    def __init__(self, contract: Contract | None = None, consumed: Iterable[str] | None = None,
                 max_counter_jump: int = 2) -> None:
        self.contract = contract or load_contract()
        self.consumed = set(consumed) if consumed is not None else set(self.contract.by_name)
        for n in self.consumed:
            self.contract[n]  # raises a clear KeyError for a misspelt name
        self.max_counter_jump = max_counter_jump
        self._last_counter: dict[int, int] = {}

    def reset(self, name: str | None = None) -> None:
        if name is None:
            self._last_counter.clear()
        else:
            self._last_counter.pop(self.contract[name].frame_id, None)

    def decode(self, msg: can.Message) -> DecodedFrame:
        try:
            return self._decode(msg)
        except Exception as exc:  # the contract: nothing raises out of decode
            fid = getattr(msg, "arbitration_id", -1)
            return DecodedFrame(DecodeStatus.WRONG_DLC, fid if isinstance(fid, int) else -1,
                                float(getattr(msg, "timestamp", 0.0) or 0.0),
                                detail=f"undecodable frame: {type(exc).__name__}: {exc}")

    def _decode(self, msg: can.Message) -> DecodedFrame:
        fid = int(msg.arbitration_id)
        ts = float(msg.timestamp or 0.0)
        if msg.is_error_frame or (msg.is_extended_id and fid & ERROR_FLAG):
            return DecodedFrame(DecodeStatus.ERROR_FRAME, fid, ts, detail=f"error frame, class 0x{fid:08X}")
        if msg.is_extended_id:
            return DecodedFrame(DecodeStatus.EXTENDED_ID, fid, ts, detail=f"29-bit ID 0x{fid:08X} on an 11-bit network")
        spec = self.contract.by_id.get(fid)
        if spec is None:
            return DecodedFrame(DecodeStatus.UNKNOWN_ID, fid, ts, detail=f"ID 0x{fid:03X} not in the DBC")
        if msg.is_remote_frame:
            return DecodedFrame(DecodeStatus.REMOTE_FRAME, fid, ts, spec.name, detail=f"remote frame for {spec.name}")
        data = bytes(msg.data)
        if len(data) != spec.length or msg.dlc != spec.length:
            return DecodedFrame(DecodeStatus.WRONG_DLC, fid, ts, spec.name,
                                detail=f"{spec.name}: DLC {msg.dlc} with {len(data)} bytes, expected {spec.length}")
        signals = spec.cantools_message.decode(data, decode_choices=False, scaling=True)
        counter = None
        jump = 0
        status = DecodeStatus.OK
        detail = ""
        if spec.data_ids is not None:
            counter = data[1] & 0x0F
            if not crc_ok(data, spec.data_ids):
                return DecodedFrame(DecodeStatus.CRC_ERROR, fid, ts, spec.name, signals, counter,
                                    detail=f"{spec.name}: CRC 0x{data[0]:02X} does not match")
            prev = self._last_counter.get(fid)
            self._last_counter[fid] = counter
            if prev is not None:
                d = counter_delta(prev, counter)
                if d == 0:
                    status, detail = DecodeStatus.COUNTER_REPEATED, f"{spec.name}: counter {counter} repeated"
                elif d > 1:
                    jump = d - 1
                    if jump > self.max_counter_jump:
                        status = DecodeStatus.COUNTER_JUMP
                        detail = f"{spec.name}: counter jumped {prev} -> {counter} ({jump} frames lost)"
        if status is DecodeStatus.OK:
            for sname, lo, hi in spec.ranges:
                v = signals[sname]
                if not (lo - 1e-9 <= v <= hi + 1e-9):
                    status = DecodeStatus.OUT_OF_RANGE
                    detail = f"{spec.name}.{sname} = {v:g} outside [{lo:g}, {hi:g}]"
                    break
        if status is DecodeStatus.OK and spec.name not in self.consumed:
            status, detail = DecodeStatus.NOT_CONSUMED, f"{spec.name} is not consumed by this node"
        return DecodedFrame(status, fid, ts, spec.name, {k: float(v) for k, v in signals.items()},
                            counter, jump, detail)
