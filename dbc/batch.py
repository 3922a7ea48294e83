"""Vectorised decoding of many frames at once, built from a :class:`dbc.codec.Contract`.

The batch path of the codec, for logs: the same DBC facts (read once by the contract),
numpy arrays instead of one ``can.Message`` at a time.

Frames as columns (:mod:`dbc.columns`): anything with ``can_id``, ``flags``, ``dlc``,
``data`` and ``ts_ns`` arrays -- :class:`tools.logs.frames.FrameArrays` is one.

Signals (:class:`BatchDecoder`)
-------------------------------
Compiled once from cantools' signal definitions (start bit, length, byte order, sign,
IEEE float, scale, offset). Each signal is read from an 8-byte window of the payload
viewed as one little-endian ``uint64`` (byte-swapped for big-endian signals): a shift,
a mask, a sign extension and ``raw * scale + offset`` in float64 -- the same operations
in the same order as cantools, so the values are bit-identical (integers stay int64
where cantools returns ints). The window starts at the signal's first byte, so messages
of any length (CAN FD, up to 64 bytes) decode; for an 8-byte message every window is
the whole payload. A frame belongs to a message when its ID, its ID format (11/29 bit)
*and* its frame format (classic / CAN FD, cantools' ``is_fd``) match: a CAN FD frame at
the ID of a classic message is not that message. Multiplexed signals are decoded for
every frame of their message (select with the multiplexer yourself).

E2E Profile 2 (:func:`profile2_crc_batch`)
------------------------------------------
One CRC: CRC-8/AUTOSAR of :mod:`dbc.e2e`. The 256-entry table of the batch variant is
derived from that same CRC (not written out), and checked against ``dbc.e2e.profile2_crc``
when this module is imported (that one is checked against cantools' reference in the tests;
checking here against cantools would import it on every log analysis).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .contract import Contract, MessageSpec
from .columns import FLAG_ERR, FLAG_EXT, FLAG_FD, FLAG_RTR
from .e2e import COUNTER_MODULO, crc8_autosar, profile2_crc

WINDOW = 8         # bytes read per signal (one uint64)


# ---------------------------------------------------------------------------------------------
# E2E Profile 2 CRC, vectorised

def _crc_table() -> np.ndarray:
    """The register update of CRC-8/AUTOSAR for one input byte, from the CRC itself:
    with init = xor-out = 0xFF, ``crc8(bytes([b])) = T[0xFF ^ b] ^ 0xFF``."""
    return np.array([crc8_autosar(bytes((j ^ 0xFF,))) ^ 0xFF for j in range(256)], np.uint8)


CRC8_TABLE = _crc_table()


def crc8_batch(data: np.ndarray) -> np.ndarray:
    """CRC-8/AUTOSAR (init 0xFF, xor-out 0xFF) of each row of ``data`` (uint8 [m, k])."""
    crc = np.full(data.shape[0], 0xFF, np.uint8)
    for j in range(data.shape[1]):
        crc = CRC8_TABLE[crc ^ data[:, j]]
    return crc ^ np.uint8(0xFF)


def counters_batch(data: np.ndarray) -> np.ndarray:
    """The alive counter of each row (low nibble of byte 1), as int16."""
    return (data[:, 1] & (COUNTER_MODULO - 1)).astype(np.int16)


def profile2_crc_batch(data: np.ndarray, data_ids, length: int = 8) -> np.ndarray:
    """E2E Profile 2 CRC of each row of ``data`` (uint8 [m, >= length]): CRC-8/AUTOSAR over
    bytes 1..length-1, then ``data_ids[counter]`` -- :func:`dbc.e2e.profile2_crc` per row."""
    ids = np.asarray(data_ids, np.uint8)
    crc = np.full(data.shape[0], 0xFF, np.uint8)
    for j in range(1, length):
        crc = CRC8_TABLE[crc ^ data[:, j]]
    crc = CRC8_TABLE[crc ^ ids[counters_batch(data)]]
    return crc ^ np.uint8(0xFF)


def _self_check() -> None:
    """The batch CRC must be the reference CRC (a fast path is derived, then checked)."""
    rows = ((np.arange(128, dtype=np.int64).reshape(16, 8) * 97 + 13) % 256).astype(np.uint8)
    rows[:, 1] = (rows[:, 1] & 0xF0) | np.arange(COUNTER_MODULO)        # every counter value
    ids = tuple((k * 151 + 7) % 256 for k in range(COUNTER_MODULO))
    got = profile2_crc_batch(rows, ids)
    for row, c in zip(rows, got):
        if int(c) != profile2_crc(bytes(row), ids):
            raise AssertionError("dbc.batch: the batch CRC disagrees with the Profile 2 CRC of dbc.e2e")


_self_check()


# ---------------------------------------------------------------------------------------------
# signal extraction

@dataclass
class SignalLayout:
    """Where one signal sits: an 8-byte window from byte ``window``, then a shift."""

    name: str
    window: int          # first payload byte of the uint64 it is read from
    shift: int
    length: int
    big_endian: bool
    signed: bool
    is_float: bool
    scale: float
    offset: float
    integer: bool        # cantools returns ints (integer scale and offset, not float)
    unit: str = ""


def _layout(s, length: int) -> SignalLayout | None:
    """The window and shift of cantools signal ``s`` in a payload of ``length`` bytes
    (None: it spans more than 8 bytes, e.g. an unaligned 64-bit signal)."""
    last = max(0, length - WINDOW)
    if s.byte_order == "big_endian":
        msb = 8 * (s.start // 8) + (7 - s.start % 8)     # bit index from the first bit sent
        window = min(msb // 8, last)
        shift = 63 - (msb - 8 * window + s.length - 1)
    else:
        window = min(s.start // 8, last)
        shift = s.start - 8 * window
    if shift < 0 or shift + s.length > 64 or (s.is_float and s.length not in (32, 64)):
        return None
    scale, offset = s.scale, s.offset
    integer = not s.is_float and isinstance(scale, int) and isinstance(offset, int)
    return SignalLayout(s.name, window, shift, s.length, s.byte_order == "big_endian", bool(s.is_signed),
                        bool(s.is_float), scale, offset, integer, s.unit or "")


@dataclass
class MessageDecoder:
    """Extraction of every signal of one DBC message."""

    spec: MessageSpec
    extended: bool
    fd: bool
    signals: list[SignalLayout]
    per_frame: tuple[str, ...] = ()    # signals no 8-byte window holds: decoded by cantools frame by frame

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def frame_id(self) -> int:
        return self.spec.frame_id

    @property
    def length(self) -> int:
        return self.spec.length

    @property
    def cycle_time(self) -> float | None:
        return self.spec.cycle_time

    @property
    def data_ids(self) -> tuple[int, ...] | None:
        return self.spec.data_ids

    def signal(self, name: str) -> SignalLayout | None:
        return next((s for s in self.signals if s.name == name), None)

    def _raw(self, word: np.ndarray, sig: SignalLayout) -> np.ndarray:
        src = word.byteswap() if sig.big_endian else word
        if sig.length == 64:
            r = src.copy()
        else:
            r = (src >> np.uint64(sig.shift)) & np.uint64((1 << sig.length) - 1)
        if sig.is_float:
            if sig.length == 32:
                with np.errstate(invalid="ignore"):   # NaN payloads stay NaN
                    return r.astype(np.uint32).view(np.float32).astype(np.float64)
            if sig.length == 64:
                return r.view(np.float64)
            raise ValueError(f"{self.name}.{sig.name}: float signal of {sig.length} bits")
        if sig.signed:
            v = r.view(np.int64) if sig.length == 64 else r.astype(np.int64)
            if sig.length < 64:
                half = np.int64(1 << (sig.length - 1))
                v = (v ^ half) - half
            return v
        return r if sig.length == 64 else r.astype(np.int64)

    def decode_data(self, data: np.ndarray, names=None) -> dict[str, np.ndarray]:
        """Physical values (numeric, no choice names) of every signal (or those in ``names``)
        of payloads ``data`` (uint8 [m, >= 8]), like cantools ``decode(data,
        decode_choices=False, scaling=True)``."""
        need = max([WINDOW] + [s.window + WINDOW for s in self.signals])
        d = np.asarray(data, dtype=np.uint8)
        if d.shape[1] < need:
            d = np.pad(d, ((0, 0), (0, need - d.shape[1])))
        words: dict[int, np.ndarray] = {}
        out = {}
        for s in self.signals:
            if names is not None and s.name not in names:
                continue
            w = words.get(s.window)
            if w is None:
                w = words[s.window] = np.ascontiguousarray(d[:, s.window:s.window + WINDOW]).view("<u8").reshape(-1)
            v = self._raw(w, s)
            if s.integer:
                if s.scale != 1:
                    v = v * s.scale
                if s.offset != 0:
                    v = v + s.offset
            else:
                v = v.astype(np.float64)
                if not (s.scale == 1 and s.offset == 0):
                    v = v * s.scale + s.offset
            out[s.name] = v
        slow = [n for n in self.per_frame if names is None or n in names]
        if slow:
            m, n = self.spec.cantools_message, self.length
            rows = [m.decode(bytes(row[:n]), decode_choices=False) for row in d]
            for name in slow:
                out[name] = np.array([float(r[name]) for r in rows], np.float64)
        return out


@dataclass
class DecodedMessage:
    """All frames of one message in a batch: rows, times and signals."""

    name: str
    rows: np.ndarray          # indices into the frames
    ts_ns: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.rows.shape[0])


class BatchDecoder:
    """Vectorised decoder of every message and signal of a contract.

    >>> dec = BatchDecoder(load_contract())           # doctest: +SKIP
    >>> out = dec.decode(frames)          # {name: DecodedMessage}
    >>> out["Imu"].signals["YawRate"]     # float64 array, one value per Imu frame
    """

    def __init__(self, contract: Contract) -> None:
        self.contract = contract
        self.db = contract.db
        self.messages: dict[str, MessageDecoder] = {}
        self.order: list[MessageDecoder] = []
        # (11-bit ID, is_fd) -> index; 29-bit and FD messages by comparison
        self._std_lut = np.full(2048, -1, np.int16)
        self._other: list[tuple[int, bool, bool, int]] = []
        for spec in contract.by_name.values():
            m = spec.cantools_message
            lays = {s.name: _layout(s, spec.length) for s in m.signals}
            md = MessageDecoder(spec, bool(m.is_extended_frame), bool(getattr(m, "is_fd", False)),
                                [v for v in lays.values() if v is not None],
                                tuple(n for n, v in lays.items() if v is None))
            k = len(self.order)
            self.order.append(md)
            self.messages[spec.name] = md
            if md.extended or md.fd:
                self._other.append((md.frame_id, md.extended, md.fd, k))
            else:
                self._std_lut[md.frame_id & 0x7FF] = k

    def message_index(self, frames) -> np.ndarray:
        """Per frame: index into :attr:`order` of its message (any DLC), or -1 (unknown ID,
        remote or error frame, or a frame format the message does not have)."""
        cid, fl = frames.can_id, frames.flags
        kind = fl & (FLAG_EXT | FLAG_ERR | FLAG_RTR | FLAG_FD)
        key = np.where(kind == 0, self._std_lut[cid & 0x7FF], -1).astype(np.int16)
        for fid, ext, fd, k in self._other:
            want = (FLAG_EXT if ext else 0) | (FLAG_FD if fd else 0)
            key[(kind == want) & (cid == fid)] = k
        return key

    def format_mismatch(self, frames, key: np.ndarray) -> np.ndarray:
        """Frames at the ID (and ID format) of a message but in the other frame format
        (classic vs CAN FD): they are not that message (``key`` is -1 for them)."""
        cid, fl = frames.can_id, frames.flags
        usable = (fl & (FLAG_ERR | FLAG_RTR)) == 0
        alt = np.zeros(len(cid), bool)
        ext = (fl & FLAG_EXT) != 0
        fd = (fl & FLAG_FD) != 0
        for md in self.order:
            alt |= (cid == md.frame_id) & (ext == md.extended) & (fd != md.fd)
        return alt & usable & (key < 0)

    def split(self, frames, key: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Rows of each message whose data length equals the DBC length."""
        if key is None:
            key = self.message_index(frames)
        return {md.name: np.flatnonzero((key == k) & (frames.dlc == md.length)) for k, md in enumerate(self.order)}

    def decode(self, frames, names=None, key: np.ndarray | None = None,
               rows: dict[str, np.ndarray] | None = None) -> dict[str, DecodedMessage]:
        """Decode every signal of every message (or of the messages in ``names``)."""
        if rows is None:
            rows = self.split(frames, key)
        out = {}
        for md in self.order:
            if names is not None and md.name not in names:
                continue
            r = rows[md.name]
            out[md.name] = DecodedMessage(md.name, r, frames.ts_ns[r], md.decode_data(frames.data[r]))
        return out
