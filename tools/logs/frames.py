"""CAN frames as numpy columns (:class:`FrameArrays`), a piece of a log (:class:`LogChunk`)
and what in it could not be parsed (:class:`ParseIssue`).

One row per frame, in file order (the layout of :mod:`dbc.columns`): ``ts_ns`` int64 ns,
``can_id`` uint32 (29 bits; for an error frame the error class bits), ``dlc`` uint8 data
length in bytes (for a remote frame the requested length), ``data`` uint8 [N, W]
(zero-padded; W = 8, or 64 in a chunk holding a CAN FD frame longer than 8 bytes),
``flags`` uint8 (``FLAG_*``), ``line`` int64 (1-based line number, record number for
binary formats), ``channel`` uint16 index into ``channels``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterator

import numpy as np

if TYPE_CHECKING:
    import can

from dbc import CAN_ERR_FLAG
from dbc.columns import (DATA_WIDTH, FD_DATA_WIDTH, FLAG_BRS, FLAG_ERR, FLAG_ESI, FLAG_EXT, FLAG_FD, FLAG_RTR,
                         FLAG_TX)

__all__ = ["CAN_ERR_FLAG", "DATA_WIDTH", "FD_DATA_WIDTH", "FLAG_BRS", "FLAG_ERR", "FLAG_ESI", "FLAG_EXT",
           "FLAG_FD", "FLAG_RTR", "FLAG_TX", "FrameArrays", "FrameBuilder", "LogChunk", "ParseIssue"]


@dataclass
class FrameArrays:
    """Frames as columns (see the module docstring)."""

    ts_ns: np.ndarray
    can_id: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    flags: np.ndarray
    line: np.ndarray
    channel: np.ndarray
    channels: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.ts_ns.shape[0])

    @classmethod
    def empty(cls, n: int = 0, channels: list[str] | None = None, width: int = DATA_WIDTH) -> "FrameArrays":
        return cls(np.zeros(n, np.int64), np.zeros(n, np.uint32), np.zeros(n, np.uint8),
                   np.zeros((n, width), np.uint8), np.zeros(n, np.uint8),
                   np.zeros(n, np.int64), np.zeros(n, np.uint16), list(channels or []))

    @property
    def width(self) -> int:
        """Data columns (8, or 64 when a CAN FD frame is longer than 8 bytes)."""
        return int(self.data.shape[1])

    def widened(self, width: int) -> np.ndarray:
        """``data`` zero-padded to ``width`` columns."""
        w = self.width
        return self.data if w >= width else np.pad(self.data, ((0, 0), (0, width - w)))

    def take(self, idx: np.ndarray) -> "FrameArrays":
        """Rows ``idx`` (an index or boolean array) as a new FrameArrays."""
        return FrameArrays(self.ts_ns[idx], self.can_id[idx], self.dlc[idx], self.data[idx],
                           self.flags[idx], self.line[idx], self.channel[idx], list(self.channels))

    @staticmethod
    def concat(parts: list["FrameArrays"]) -> "FrameArrays":
        """Concatenate, unifying the channel tables."""
        parts = [p for p in parts if p is not None]
        if not parts:
            return FrameArrays.empty()
        channels: list[str] = []
        index: dict[str, int] = {}
        chans = []
        for p in parts:
            remap = np.zeros(max(len(p.channels), 1), np.uint16)
            for i, c in enumerate(p.channels):
                if c not in index:
                    index[c] = len(channels)
                    channels.append(c)
                remap[i] = index[c]
            chans.append(remap[p.channel] if len(p.channels) else p.channel)
        return FrameArrays(np.concatenate([p.ts_ns for p in parts]),
                           np.concatenate([p.can_id for p in parts]),
                           np.concatenate([p.dlc for p in parts]),
                           np.concatenate([p.widened(max(q.width for q in parts)) for p in parts]),
                           np.concatenate([p.flags for p in parts]),
                           np.concatenate([p.line for p in parts]),
                           np.concatenate(chans), channels)

    def to_messages(self) -> Iterator[can.Message]:
        """The frames as python-can messages (for writers, replay, and tests)."""
        for i in range(len(self)):
            yield self.message(i)

    def message(self, i: int) -> can.Message:
        import can
        f = int(self.flags[i])
        n = int(self.dlc[i])
        ch = self.channels[int(self.channel[i])] if self.channels else None
        ts = int(self.ts_ns[i]) / 1e9
        if f & FLAG_ERR:
            return can.Message(timestamp=ts, arbitration_id=int(self.can_id[i]), is_error_frame=True,
                               is_extended_id=True, dlc=n, data=bytes(self.data[i, :n]), channel=ch)
        rtr = bool(f & FLAG_RTR)
        return can.Message(timestamp=ts, arbitration_id=int(self.can_id[i]),
                           is_extended_id=bool(f & FLAG_EXT), is_remote_frame=rtr,
                           is_fd=bool(f & FLAG_FD), bitrate_switch=bool(f & FLAG_BRS),
                           error_state_indicator=bool(f & FLAG_ESI), is_rx=not (f & FLAG_TX),
                           dlc=n, data=None if rtr else bytes(self.data[i, :n]), channel=ch)


@dataclass
class ParseIssue:
    """One line that could not be parsed."""

    line: int          # 1-based line number in the (decompressed) file
    text: str          # the line, cut to 120 characters
    reason: str

    def as_dict(self) -> dict:
        return {"line": self.line, "text": self.text, "reason": self.reason}


@dataclass
class LogChunk:
    """The frames of one piece of a log, and what in it could not be parsed."""

    frames: FrameArrays
    n_unparsed: int = 0
    unparsed: list[ParseIssue] = field(default_factory=list)   # the first few, with reasons
    lines: int = 0                                             # lines consumed (text formats)


class FrameBuilder:
    """Collects frames row by row (for LogReader formats and the per-line fallback)."""

    def __init__(self, capacity: int, max_issues: int = 100) -> None:
        self.capacity = capacity
        self.max_issues = max_issues
        self._reset()

    def _reset(self) -> None:
        self.ts: list[int] = []
        self.ids: list[int] = []
        self.dlc: list[int] = []
        self.data: list[bytes] = []
        self.flags: list[int] = []
        self.lines: list[int] = []
        self.chan: list[int] = []
        self.channels: dict[str, int] = {}
        self.n_issues = 0
        self.issues: list[ParseIssue] = []

    def full(self) -> bool:
        return len(self.ts) >= self.capacity

    def issue(self, iss: ParseIssue) -> None:
        self.n_issues += 1
        if len(self.issues) < self.max_issues:
            self.issues.append(iss)

    def add(self, ts_ns: int, can_id: int, length: int, payload: bytes, flags: int,
            channel: str, line: int) -> None:
        self.ts.append(ts_ns)
        self.ids.append(can_id)
        self.dlc.append(min(length, 255))
        self.data.append(payload[:FD_DATA_WIDTH])
        self.flags.append(flags)
        self.lines.append(line)
        ci = self.channels.get(channel)
        if ci is None:
            ci = self.channels[channel] = len(self.channels)
        self.chan.append(ci)

    def add_message(self, msg: can.Message, rec: int) -> None:
        ts = msg.timestamp or 0.0
        ts_ns = int(round(ts * 1e6)) * 1000 if math.isfinite(ts) else 0
        flags = 0
        can_id = int(msg.arbitration_id) & 0x1FFFFFFF
        if msg.is_error_frame:
            flags |= FLAG_ERR | FLAG_EXT
        else:
            if msg.is_extended_id:
                flags |= FLAG_EXT
                if can_id & CAN_ERR_FLAG:
                    flags |= FLAG_ERR
            if msg.is_remote_frame:
                flags |= FLAG_RTR
            if msg.is_fd:
                flags |= FLAG_FD | (FLAG_BRS if msg.bitrate_switch else 0) | (FLAG_ESI if msg.error_state_indicator else 0)
        if not msg.is_rx:
            flags |= FLAG_TX
        payload = b"" if msg.is_remote_frame else bytes(msg.data or b"")
        length = int(msg.dlc) if msg.is_remote_frame else len(payload)
        if msg.is_error_frame:
            length = len(payload)
        ch = msg.channel
        self.add(ts_ns, can_id, length, payload, flags, "" if ch is None else str(ch), rec)

    def flush(self, lines: int = 0) -> LogChunk:
        n = len(self.ts)
        channels = [""] * len(self.channels)
        for name, i in self.channels.items():
            channels[i] = name
        width = DATA_WIDTH if all(len(d) <= DATA_WIDTH for d in self.data) else FD_DATA_WIDTH
        data = b"".join(d.ljust(width, b"\0") for d in self.data)
        fa = FrameArrays(np.array(self.ts, np.int64), np.array(self.ids, np.uint32),
                         np.array(self.dlc, np.uint8),
                         np.frombuffer(data, np.uint8).reshape(n, width).copy(),
                         np.array(self.flags, np.uint8), np.array(self.lines, np.int64),
                         np.array(self.chan, np.uint16), channels)
        ch = LogChunk(fa, self.n_issues, self.issues, lines)
        self._reset()
        return ch


