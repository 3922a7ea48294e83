"""Reading and writing CAN logs as numpy arrays: ``candump -L`` text fast, every other
python-can format through ``can.LogReader`` into the same arrays.

Reading
-------
:func:`iter_log_chunks(path)` yields :class:`LogChunk` objects (frames of a bounded
piece of the file plus the lines that could not be parsed), so memory stays bounded
for logs larger than RAM; :func:`read_log(path)` concatenates them for small logs.

``candump -L`` text (``.log``, ``.candump``, ``.txt``, any of them ``.gz``) is parsed by
:mod:`tools.logs.fast_decode` (numpy, no per-line Python loop on the common layouts). Accepted
line forms, as written by can-utils ``candump -L`` and by python-can's ``CanutilsLogWriter``::

    (1700000000.123456) vcan0 123#DEADBEEF          can-utils
    (1700000000.123456) vcan0 123#DEADBEEF R        python-can (R = received, T = sent)
    (1700000000.123456789) can0 12345678#00         9-digit fraction, 29-bit ID
    (1700000000.123456) vcan0 123#R  /  123#R8      remote frame (optional DLC digit)
    (1700000000.123456) vcan0 123##1DEADBEEF        CAN FD, flags nibble (1 = BRS, 2 = ESI)
    (1700000000.123456) vcan0 123#1122334455667788_9    classic frame with a raw DLC > 8
    (1700000000.123456) vcan0 20000080#0000000000000000 error frame (CAN_ERR_FLAG 0x20000000)

Any 8-digit ID with the 0x20000000 bit is an error frame (python-can's own reader only
recognises those with the bus-error class bit 0x80). A line that cannot be parsed is
counted and reported with its 1-based line number and never stops the read; empty lines
are skipped silently.

Other formats (``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.mf4`` when asammdf is installed,
``.db``; gzip as python-can supports it) are read with ``can.LogReader``; their float
timestamps are rounded to the microsecond (a float64 epoch time carries ≈ 0.24 µs
anyway, and python-can's BLF writer truncates to the nanosecond below).

Arrays (:class:`FrameArrays`, one row per frame, in file order)
---------------------------------------------------------------
``ts_ns`` int64 ns, ``can_id`` uint32 (29 bits; for an error frame the error class bits),
``dlc`` uint8 data length in bytes (for a remote frame the requested length), ``data``
uint8 [N, 8] (zero-padded; a CAN FD payload longer than 8 bytes keeps its first 8 bytes and
sets ``FLAG_TRUNC``), ``flags`` uint8 (``FLAG_*`` below), ``line`` int64 (1-based line
number, record number for binary formats), ``channel`` uint16 index into ``channels``.

Writing
-------
:func:`write_candump(path, messages, channel="vcan0")` writes can-utils-compatible
``candump -L`` lines (``(1700000000.123456) vcan0 123#DEADBEEF``), readable by
``canplayer``, python-can's ``LogReader`` and this module; ``.gz`` compresses.
:class:`CandumpWriter` is the same as a streaming ``can.Listener`` (for a ``Notifier``).
"""
from __future__ import annotations

import gzip
import io
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Iterable, Iterator

import can
import numpy as np

FLAG_EXT = 0x01    # 29-bit identifier
FLAG_RTR = 0x02    # remote frame
FLAG_ERR = 0x04    # error frame
FLAG_FD = 0x08     # CAN FD frame
FLAG_BRS = 0x10    # CAN FD bit-rate switch
FLAG_ESI = 0x20    # CAN FD error state indicator
FLAG_TX = 0x40     # python-can ' T' suffix (sent by the logging node)
FLAG_TRUNC = 0x80  # payload longer than 8 bytes, only the first 8 are kept

CAN_ERR_FLAG = 0x20000000
CAN_ERR_BUSERROR = 0x00000080
DATA_WIDTH = 8

#: suffixes read as candump -L text by the fast parser (also with ``.gz`` appended)
CANDUMP_SUFFIXES = (".log", ".candump", ".txt")

DEFAULT_CHUNK_BYTES = 4 << 20           # text per chunk for the candump parser (cache-sized: fastest)
DEFAULT_CHUNK_FRAMES = 200_000          # frames per chunk through LogReader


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
    def empty(cls, n: int = 0, channels: list[str] | None = None) -> "FrameArrays":
        return cls(np.zeros(n, np.int64), np.zeros(n, np.uint32), np.zeros(n, np.uint8),
                   np.zeros((n, DATA_WIDTH), np.uint8), np.zeros(n, np.uint8),
                   np.zeros(n, np.int64), np.zeros(n, np.uint16), list(channels or []))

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
                           np.concatenate([p.data for p in parts]),
                           np.concatenate([p.flags for p in parts]),
                           np.concatenate([p.line for p in parts]),
                           np.concatenate(chans), channels)

    def to_messages(self) -> Iterator[can.Message]:
        """The frames as python-can messages (for writers, replay, and tests)."""
        for i in range(len(self)):
            yield self.message(i)

    def message(self, i: int) -> can.Message:
        f = int(self.flags[i])
        n = int(self.dlc[i])
        ch = self.channels[int(self.channel[i])] if self.channels else None
        ts = int(self.ts_ns[i]) / 1e9
        if f & FLAG_ERR:
            return can.Message(timestamp=ts, arbitration_id=int(self.can_id[i]), is_error_frame=True,
                               is_extended_id=True, dlc=n, data=bytes(self.data[i, :min(n, 8)]), channel=ch)
        rtr = bool(f & FLAG_RTR)
        return can.Message(timestamp=ts, arbitration_id=int(self.can_id[i]),
                           is_extended_id=bool(f & FLAG_EXT), is_remote_frame=rtr,
                           is_fd=bool(f & FLAG_FD), bitrate_switch=bool(f & FLAG_BRS),
                           error_state_indicator=bool(f & FLAG_ESI), is_rx=not (f & FLAG_TX),
                           dlc=n, data=None if rtr else bytes(self.data[i, :min(n, 8)]), channel=ch)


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


# ---------------------------------------------------------------------------------------------
# the per-line parser: reference for every line form, and the fallback of the numpy parser

_LINE_RE = re.compile(
    rb"^\((?P<sec>\d+)(?:\.(?P<frac>\d+))?\)[ \t]+(?P<chan>\S+)[ \t]+(?P<id>[0-9A-Fa-f]{1,8})#"
    rb"(?:(?P<fd>#[0-9A-Fa-f])(?P<fddata>[0-9A-Fa-f]*)|(?P<rtr>[Rr])(?P<rdlc>[0-9A-Fa-f]?)|"
    rb"(?P<data>[0-9A-Fa-f]*)(?:_(?P<rawdlc>[0-9A-Fa-f]))?)"
    rb"(?:[ \t]+(?P<dir>[RrTt]))?$")

CANFD_DLC_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


class LineError(ValueError):
    pass


def parse_candump_line(raw: bytes) -> tuple[int, int, int, bytes, int, str]:
    """Parse one ``candump -L`` line (without its newline).

    Returns ``(ts_ns, can_id, length, payload, flags, channel)``; raises
    :class:`LineError` with the reason when the line is not a frame.
    """
    s = raw.strip()
    m = _LINE_RE.match(s)
    if m is None:
        raise LineError(_why_not(s))
    sec = int(m["sec"])
    frac = m["frac"] or b""
    frac_ns = int((frac + b"000000000")[:9]) if frac else 0
    ts_ns = sec * 1_000_000_000 + frac_ns
    id_text = m["id"]
    can_id = int(id_text, 16)
    flags = 0
    if len(id_text) > 3:
        flags |= FLAG_EXT
        if can_id & CAN_ERR_FLAG:
            flags |= FLAG_ERR
        can_id &= 0x1FFFFFFF
    elif can_id > 0x7FF:
        raise LineError(f"11-bit ID {id_text.decode()} above 0x7FF")
    if m["dir"] is not None and m["dir"] in b"Tt":
        flags |= FLAG_TX
    if m["rtr"] is not None:
        if flags & FLAG_ERR:
            raise LineError("remote error frame")
        flags |= FLAG_RTR
        length = int(m["rdlc"], 16) if m["rdlc"] else 0
        if length > 8:
            raise LineError(f"remote frame DLC {length} > 8")
        return ts_ns, can_id, length, b"", flags, m["chan"].decode(errors="replace")
    if m["fd"] is not None:
        hexdata = m["fddata"]
        fdf = int(m["fd"][1:], 16)
        flags |= FLAG_FD | (FLAG_BRS if fdf & 1 else 0) | (FLAG_ESI if fdf & 2 else 0)
        max_len = 64
    else:
        hexdata = m["data"]
        max_len = 8
    if len(hexdata) % 2:
        raise LineError("odd number of hex digits in the data")
    payload = bytes.fromhex(hexdata.decode())
    if len(payload) > max_len:
        raise LineError(f"{len(payload)} data bytes, at most {max_len}")
    if flags & FLAG_FD and len(payload) not in CANFD_DLC_LENGTHS:
        raise LineError(f"CAN FD length {len(payload)} is not a valid FD length")
    if m["fd"] is None and m["rawdlc"] is not None and len(payload) != 8:
        raise LineError("raw DLC suffix on a frame of fewer than 8 bytes")
    return ts_ns, can_id, len(payload), payload, flags, m["chan"].decode(errors="replace")


def _why_not(s: bytes) -> str:
    if not s.startswith(b"("):
        return "does not start with '(timestamp)'"
    if b")" not in s:
        return "unterminated timestamp"
    parts = s.split()
    if len(parts) < 3:
        return "fewer than 3 fields (timestamp, interface, frame)"
    if not re.match(rb"^\(\d+(\.\d+)?\)$", parts[0]):
        return "bad timestamp"
    if b"#" not in parts[2]:
        return "frame field has no '#'"
    if len(parts) > 4 or (len(parts) == 4 and parts[3] not in (b"R", b"T", b"r", b"t")):
        return "unexpected trailing fields"
    ident = parts[2].split(b"#", 1)[0]
    if not re.match(rb"^[0-9A-Fa-f]{1,8}$", ident):
        return "bad CAN ID"
    return "bad frame data"


def issue_for(line_no: int, raw: bytes, reason: str) -> ParseIssue:
    text = raw.decode("utf-8", errors="replace").rstrip("\r\n")
    return ParseIssue(line_no, text[:120], reason)


# ---------------------------------------------------------------------------------------------
# readers

def is_candump_path(path: str | os.PathLike) -> bool:
    name = str(path).lower()
    if name.endswith(".gz"):
        name = name[:-3]
    return name.endswith(CANDUMP_SUFFIXES)


def open_binary(path: str | os.PathLike) -> IO[bytes]:
    """Open a file for reading bytes, decompressing gzip (recognised by its magic bytes)."""
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rb")
    return open(path, "rb")


def iter_log_chunks(path: str | os.PathLike, *, chunk_bytes: int = DEFAULT_CHUNK_BYTES,
                    chunk_frames: int = DEFAULT_CHUNK_FRAMES, max_issues: int = 100,
                    fmt: str | None = None) -> Iterator[LogChunk]:
    """Yield the log as bounded :class:`LogChunk` pieces in file order.

    ``fmt`` forces the reader: ``"candump"`` or a python-can suffix like ``".asc"``;
    by default the file name decides (``*.log[.gz]`` etc. = candump text).
    ``max_issues`` bounds how many unparsed lines are kept with their text per chunk
    (all are counted).
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such log: {p}")
    if p.is_dir():
        raise IsADirectoryError(f"log {p} is a directory, not a file")
    if fmt == "candump" or (fmt is None and is_candump_path(p)):
        from tools.logs.fast_decode import iter_candump_chunks
        yield from iter_candump_chunks(p, chunk_bytes=chunk_bytes, max_issues=max_issues)
    else:
        yield from _iter_logreader_chunks(p, chunk_frames, fmt)


def read_log(path: str | os.PathLike, **kwargs) -> tuple[FrameArrays, LogChunk]:
    """Whole log in memory: ``(frames, summary)`` where ``summary.n_unparsed`` /
    ``summary.unparsed`` / ``summary.lines`` cover the whole file. For small logs."""
    parts: list[FrameArrays] = []
    total = LogChunk(FrameArrays.empty())
    for ch in iter_log_chunks(path, **kwargs):
        parts.append(ch.frames)
        total.n_unparsed += ch.n_unparsed
        total.unparsed.extend(ch.unparsed)
        total.lines += ch.lines
    frames = FrameArrays.concat(parts)
    total.frames = frames
    return frames, total


def _iter_logreader_chunks(path: Path, chunk_frames: int, fmt: str | None) -> Iterator[LogChunk]:
    if fmt is not None and fmt != "candump":
        suffix = fmt if fmt.startswith(".") else "." + fmt
        reader_cls = can.io.player.MESSAGE_READERS.get(suffix.lower())
        if reader_cls is None:
            raise ValueError(f"python-can cannot read format {suffix!r}")
        reader = reader_cls(str(path))
    else:
        try:
            reader = can.LogReader(str(path))
        except (ImportError, NotImplementedError) as exc:  # e.g. .mf4 without asammdf
            raise ValueError(f"{path}: this format needs an optional package: {exc}") from None
    builder = _Builder(chunk_frames)
    rec = 0
    try:
        it = iter(reader)
        while True:
            rec += 1
            try:
                msg = next(it)
            except StopIteration:
                break
            except (ValueError, IndexError, KeyError, UnicodeDecodeError) as exc:
                # python-can readers stop at a bad record; count it and stop this file
                builder.issue(ParseIssue(rec, "", f"{type(exc).__name__}: {exc}"))
                break
            builder.add_message(msg, rec)
            if builder.full():
                yield builder.flush()
    finally:
        try:
            reader.stop()
        except Exception:
            pass
    yield builder.flush()


class _Builder:
    """Collects frames row by row (for LogReader formats and the per-line fallback)."""

    def __init__(self, capacity: int, max_issues: int = 100) -> None:
        self.capacity = capacity
        self.max_issues = max_issues
        self._reset()

    def _reset(self) -> None:
        self.ts: list[int] = []
        self.ids: list[int] = []
        self.dlc: list[int] = []
        self.data = bytearray()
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
        if len(payload) > DATA_WIDTH:
            payload = payload[:DATA_WIDTH]
            flags |= FLAG_TRUNC
        self.ts.append(ts_ns)
        self.ids.append(can_id)
        self.dlc.append(min(length, 255))
        self.data += payload.ljust(DATA_WIDTH, b"\0")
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
        fa = FrameArrays(np.array(self.ts, np.int64), np.array(self.ids, np.uint32),
                         np.array(self.dlc, np.uint8),
                         np.frombuffer(bytes(self.data), np.uint8).reshape(n, DATA_WIDTH).copy(),
                         np.array(self.flags, np.uint8), np.array(self.lines, np.int64),
                         np.array(self.chan, np.uint16), channels)
        ch = LogChunk(fa, self.n_issues, self.issues, lines)
        self._reset()
        return ch


# ---------------------------------------------------------------------------------------------
# writer

def format_candump_line(msg: can.Message, channel: str = "vcan0") -> str:
    """One can-utils ``candump -L`` line (with newline) for ``msg``."""
    ts = msg.timestamp or 0.0
    us = int(round(ts * 1e6))
    sec, usec = divmod(us, 1_000_000)
    ch = msg.channel if isinstance(msg.channel, str) and msg.channel else channel
    data = bytes(msg.data or b"")
    if msg.is_error_frame:
        cls = int(msg.arbitration_id) & 0x1FFFFFFF or CAN_ERR_BUSERROR
        return f"({sec:010d}.{usec:06d}) {ch} {CAN_ERR_FLAG | cls:08X}#{data.ljust(8, bytes(1))[:8].hex().upper()}\n"
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    if msg.is_remote_frame:
        return f"({sec:010d}.{usec:06d}) {ch} {ident}#R{msg.dlc if msg.dlc else ''}\n"
    if msg.is_fd:
        fl = (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0)
        return f"({sec:010d}.{usec:06d}) {ch} {ident}##{fl:X}{data.hex().upper()}\n"
    return f"({sec:010d}.{usec:06d}) {ch} {ident}#{data.hex().upper()}\n"


def _open_text_out(path: str | os.PathLike, append: bool = False) -> IO[str]:
    p = str(path)
    mode = "at" if append else "wt"
    if p.endswith(".gz"):
        return gzip.open(p, mode, encoding="ascii", newline="\n")
    return open(p, mode, encoding="ascii", newline="\n")


def write_candump(path: str | os.PathLike, messages: Iterable[can.Message] | FrameArrays,
                  channel: str = "vcan0", append: bool = False) -> int:
    """Write ``messages`` (python-can messages or a :class:`FrameArrays`) as can-utils
    ``candump -L`` lines; ``.gz`` paths are compressed. Returns the number of frames."""
    if isinstance(messages, FrameArrays):
        messages = messages.to_messages()
    n = 0
    with _open_text_out(path, append) as f:
        buf: list[str] = []
        for msg in messages:
            buf.append(format_candump_line(msg, channel))
            n += 1
            if len(buf) >= 10_000:
                f.write("".join(buf))
                buf.clear()
        f.write("".join(buf))
    return n


class CandumpWriter(can.Listener):
    """Streaming ``candump -L`` writer; also a python-can ``Listener`` for a ``Notifier``.

    >>> with CandumpWriter("run.log") as w:        # doctest: +SKIP
    ...     w(msg)                                  # or w.write(msg)
    """

    def __init__(self, path: str | os.PathLike, channel: str = "vcan0", append: bool = False,
                 flush_every: int = 1000) -> None:
        self.path = Path(path)
        self.channel = channel
        self._f = _open_text_out(path, append)
        self._buf: list[str] = []
        self._flush_every = flush_every
        self.count = 0

    def write(self, msg: can.Message) -> None:
        self._buf.append(format_candump_line(msg, self.channel))
        self.count += 1
        if len(self._buf) >= self._flush_every:
            self.flush()

    on_message_received = write

    def flush(self) -> None:
        if self._buf and self._f is not None:
            self._f.write("".join(self._buf))
            self._buf.clear()
            self._f.flush()

    def stop(self) -> None:
        if self._f is not None:
            self.flush()
            self._f.close()
            self._f = None

    close = stop

    def __enter__(self) -> "CandumpWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
