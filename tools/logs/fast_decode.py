"""Vectorised ``candump -L`` parsing and DBC signal extraction with numpy.

Parsing (:func:`parse_candump_bytes`, :func:`iter_candump_chunks`)
----------------------------------------------------------------
A chunk of text (4 MiB by default, cut at a newline, so memory stays bounded for logs
larger than RAM; gzip is decompressed on the fly) becomes one ``uint8`` array. Lines are
found with one vectorised newline search and grouped by length. In a group, the first
line is parsed by the reference per-line parser (:func:`tools.logs.logio.parse_candump_line`)
to learn its *layout* (columns of the seconds, fraction, interface, ID, data, R/T
suffix); then every line of the group is checked against that layout column-wise (fixed
characters, decimal digits, hex digits) and converted with lookup tables and
``binascii.unhexlify`` — no Python loop over lines. A log written by one logger has one
or a few lengths, so nearly every line takes this path; lines that fail the check, and
lengths seen fewer than :data:`MIN_GROUP` times, go to the per-line parser, which either
parses them (rare forms: remote frames, raw DLC suffixes, odd spacing) or reports them
with their line number and the reason.

Why it is fast (``benchmarks/analyze.py``): when all lines of a chunk have the same
length the chunk is reshaped into a 2-D ``[lines, length]`` view without a copy, and
the data hex is decoded by ``binascii.unhexlify`` in C over one contiguous buffer.

Signal extraction (:class:`SignalDecoder`)
-------------------------------------------
Compiled once from cantools' signal definitions (start bit, length, byte order, sign,
IEEE float, scale, offset), so nothing is per message: the 8 payload bytes of each frame
are viewed as one little-endian ``uint64`` (byte-swapped for big-endian signals) and each
signal is a shift, a mask, a sign extension and ``raw * scale + offset`` in float64 — the
same operations in the same order as cantools, so the values are bit-identical (integers
stay int64 where cantools returns ints). Frames are assigned to messages with a lookup
table on the 11-bit ID (extended-ID messages by comparison). Multiplexed signals are
decoded for every frame of their message (select with the multiplexer yourself).

E2E Profile 2 CRCs are checked vectorised with a 256-entry CRC-8H2F table
(:func:`profile2_crc_vec`), verified against cantools in the tests.
"""
from __future__ import annotations

import binascii
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from tools.logs.logio import (DATA_WIDTH, FLAG_BRS, FLAG_ERR, FLAG_ESI, FLAG_EXT, FLAG_FD, FLAG_RTR,
                         FLAG_TRUNC, FLAG_TX, CAN_ERR_FLAG, FrameArrays, LineError, LogChunk,
                         ParseIssue, _LINE_RE, _Builder, issue_for, open_binary,
                         parse_candump_line)

#: a line length must occur at least this often in a chunk to be parsed vectorised
MIN_GROUP = 16

_HEX = np.full(256, -1, np.int16)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _i
_DIG = np.full(256, -1, np.int16)
for _i in range(10):
    _DIG[48 + _i] = _i
_HEX_OK = _HEX >= 0
_DIG_OK = _DIG >= 0
_DIR_OK = np.zeros(256, bool)
_DIR_OK[list(b"RrTt")] = True
_POW10 = np.array([10 ** k for k in range(19)], np.int64)


@dataclass
class _Layout:
    length: int
    sec: tuple[int, int]
    frac: tuple[int, int] | None
    chan: tuple[int, int]
    ident: tuple[int, int]
    data: tuple[int, int]
    fdflag: int | None
    direction: int | None
    const_cols: np.ndarray
    template: np.ndarray


def _layout_of(line: bytes) -> _Layout | None:
    """Column layout of a parseable data/FD line, or None (remote, raw DLC, spacing)."""
    if line != line.strip():
        return None
    try:
        parse_candump_line(line)
    except LineError:
        return None
    m = _LINE_RE.match(line)
    if m is None or m["rtr"] is not None or m["rawdlc"] is not None:
        return None
    L = len(line)
    variable = np.zeros(L, bool)
    sec = m.span("sec")
    frac = m.span("frac") if m["frac"] is not None else None
    chan = m.span("chan")
    ident = m.span("id")
    if m["fd"] is not None:
        data = m.span("fddata")
        fdflag = m.start("fd") + 1
        variable[fdflag] = True
    else:
        data = m.span("data")
        fdflag = None
    direction = m.start("dir") if m["dir"] is not None else None
    for a, b in (sec, frac, chan, ident, data):
        if a is not None:
            variable[a:b] = True
    if direction is not None:
        variable[direction] = True
    tpl = np.frombuffer(line, np.uint8).copy()
    return _Layout(L, sec, frac, chan, ident, data, fdflag, direction,
                   np.flatnonzero(~variable), tpl)


_U = np.uint64
_ASCII0 = _U(0x3030303030303030)
_HI = _U(0xF0F0F0F0F0F0F0F0)
_LO = _U(0x0F0F0F0F0F0F0F0F)
_SIX = _U(0x0606060606060606)
_BIT4 = _U(0x1010101010101010)


def _digits(block: np.ndarray, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Decimal digits in columns a..b of each row: (valid bool [n], value int64 [n]).

    The digits are copied right-aligned into '0'-padded 8-byte words and converted 8 at
    a time with SWAR arithmetic (validate: high nibble 3 and low nibble < 10 in every
    byte; convert: three multiply-shift-mask steps), instead of one pass per digit."""
    n = block.shape[0]
    w = b - a
    nw = max(1, (w + 7) // 8)
    z = np.full((n, 8 * nw), 48, np.uint8)
    z[:, 8 * nw - w:] = block[:, a:b]
    words = z.view("<u8")
    ok = np.ones(n, bool)
    val = np.zeros(n, np.uint64)
    for k in range(nw):
        x = words[:, k] ^ _ASCII0
        ok &= ((x & _HI) == 0) & ((((x & _LO) + _SIX) & _BIT4) == 0)
        v = x & _LO
        v = (v * _U(10) + (v >> _U(8))) & _U(0x00FF00FF00FF00FF)
        v = (v * _U(100) + (v >> _U(16))) & _U(0x0000FFFF0000FFFF)
        v = (v * _U(10000) + (v >> _U(32))) & _U(0x00000000FFFFFFFF)
        val = val * _U(100_000_000) + v
    return ok, val.view(np.int64)


def _hex_lut(block: np.ndarray, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Hex digits in columns a..b (slow path with a lookup table): (valid, value)."""
    h = _HEX[block[:, a:b]]
    ok = np.all(h >= 0, axis=1)
    v = np.zeros(block.shape[0], np.uint64)
    for k in range(b - a):
        v = (v << _U(4)) | (h[:, k] & 0xF).astype(np.uint64)
    return ok, v


def _hex_value(block: np.ndarray, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Hex number (1..16 digits) in columns a..b: (valid, value uint64) via unhexlify."""
    n = block.shape[0]
    w = b - a
    width = 4 if w <= 4 else (8 if w <= 8 else 16)
    z = np.full((n, width), 48, np.uint8)
    z[:, width - w:] = block[:, a:b]
    try:
        raw = binascii.unhexlify(z)
    except (binascii.Error, ValueError):
        return _hex_lut(block, a, b)
    v = np.frombuffer(raw, f">u{width // 2}").astype(np.uint64)
    return np.ones(n, bool), v


def _parse_group(block: np.ndarray, lay: _Layout):
    """Validate and convert a [n, L] block of lines with layout ``lay``.

    Returns ``ok`` (bool [n]) and, for the ok rows, (ts_ns, can_id, dlc, data, flags,
    chan_codes, chan_names)."""
    n = block.shape[0]
    ok = np.ones(n, bool)
    for c in lay.const_cols:
        ok &= block[:, c] == lay.template[c]
    s0, s1 = lay.sec
    if s1 - s0 > 18:
        return np.zeros(n, bool), None
    sok, sec = _digits(block, s0, s1)
    ok &= sok
    ts = sec * 1_000_000_000
    if lay.frac is not None:
        f0, f1 = lay.frac
        fw = min(f1 - f0, 9)
        fok, frac = _digits(block, f0, f0 + fw)
        ok &= fok
        if f1 - f0 > fw:
            ok &= _digits(block, f0 + fw, f1)[0]
        ts += frac * _POW10[9 - fw]
    i0, i1 = lay.ident
    iok, ident = _hex_value(block, i0, i1)
    ok &= iok
    can_id = ident.astype(np.uint32)
    flags = np.zeros(n, np.uint8)
    if i1 - i0 > 3:
        flags |= FLAG_EXT
        err = (can_id & CAN_ERR_FLAG) != 0
        flags[err] |= FLAG_ERR
        can_id &= 0x1FFFFFFF
    else:
        ok &= can_id <= 0x7FF   # else: left to the per-line parser's report
    d0, d1 = lay.data
    nbytes = (d1 - d0) // 2
    data = np.zeros((n, DATA_WIDTH), np.uint8)
    if nbytes:
        raw = np.ascontiguousarray(block[:, d0:d1])
        try:
            db = np.frombuffer(binascii.unhexlify(raw), np.uint8).reshape(n, nbytes)
        except (binascii.Error, ValueError):
            h = _HEX[raw]
            ok &= np.all(h >= 0, axis=1)
            hx = (h & 0xF).astype(np.uint8)
            db = (hx[:, 0::2] << 4) | hx[:, 1::2]
        data[:, :min(nbytes, DATA_WIDTH)] = db[:, :DATA_WIDTH]
        if nbytes > DATA_WIDTH:
            flags |= FLAG_TRUNC
    if lay.fdflag is not None:
        fl = _HEX[block[:, lay.fdflag]]
        ok &= fl >= 0
        flags |= FLAG_FD
        flags |= np.where(fl & 1, FLAG_BRS, 0).astype(np.uint8)
        flags |= np.where(fl & 2, FLAG_ESI, 0).astype(np.uint8)
    if lay.direction is not None:
        dcol = block[:, lay.direction]
        ok &= _DIR_OK[dcol]
        flags |= np.where((dcol | 0x20) == ord("t"), FLAG_TX, 0).astype(np.uint8)
    if not ok.all():
        if not ok.any():
            return ok, None
        block, ts, can_id, data, flags = block[ok], ts[ok], can_id[ok], data[ok], flags[ok]
    m = block.shape[0]
    dlc = np.full(m, nbytes, np.uint8)
    # interface names
    c0, c1 = lay.chan
    first = block[0, c0:c1].copy()
    same = np.ones(m, bool)
    for k in range(c1 - c0):
        same &= block[:, c0 + k] == first[k]
    if same.all():
        names = [bytes(first).decode(errors="replace")]
        codes = np.zeros(m, np.uint16)
    else:
        v = np.ascontiguousarray(block[:, c0:c1]).view(f"V{c1 - c0}").ravel()
        uniq, codes = np.unique(v, return_inverse=True)
        names = [bytes(u).decode(errors="replace") for u in uniq]
        codes = codes.astype(np.uint16).ravel()
    return ok, (ts, can_id, dlc, data, flags, codes, names)


def parse_candump_bytes(buf: bytes, first_line: int = 1, max_issues: int = 100) -> LogChunk:
    """Parse complete ``candump -L`` lines in ``buf`` (line ``first_line`` first).

    The last line need not end with a newline. Returns a :class:`LogChunk` whose
    ``lines`` counts the lines in ``buf``."""
    a = np.frombuffer(buf, np.uint8)
    if a.size == 0:
        return LogChunk(FrameArrays.empty(), 0, [], 0)
    nl = np.flatnonzero(a == 10)
    if nl.size == 0 or nl[-1] != a.size - 1:
        nl = np.append(nl, a.size)   # virtual newline after an unterminated last line
    n_lines = nl.size
    starts = np.empty(n_lines, np.int64)
    starts[0] = 0
    starts[1:] = nl[:-1] + 1
    ends = nl.astype(np.int64)
    if a.size:
        lastbyte = a[np.maximum(ends - 1, 0)]
        cr = (lastbyte == 13) & (ends > starts)
        if cr.any():
            ends = ends - cr
    lens = ends - starts

    fallback: list[np.ndarray] = []
    pieces = []   # (line_idx, ts, id, dlc, data, flags, codes, names)
    counts = np.bincount(np.minimum(lens, 1024))
    big = np.flatnonzero(counts >= MIN_GROUP)
    big = big[(big > 0) & (big < 1024)]
    uniform = big.size == 1 and counts[big[0]] == n_lines
    for L in big:
        L = int(L)
        idx = np.arange(n_lines) if uniform else np.flatnonzero(lens == L)
        win = None
        for _attempt in range(4):   # up to 4 layouts of the same length
            st = starts[idx]
            lay = None
            for probe in sorted({0, 1, 2, st.size // 3, st.size // 2, st.size - 1}):
                if probe < st.size:
                    lay = _layout_of(bytes(a[st[probe]:st[probe] + L]))
                    if lay is not None:
                        break
            if lay is None:
                break
            stride = int(st[1] - st[0]) if st.size > 1 else L + 1
            if st.size > 1 and stride >= L and np.all(np.diff(st) == stride):
                # evenly spaced lines: a zero-copy 2-D view
                block = np.lib.stride_tricks.as_strided(a[int(st[0]):], shape=(st.size, L),
                                                        strides=(stride, 1), writeable=False)
            else:
                if win is None:
                    win = np.lib.stride_tricks.sliding_window_view(a, L)
                block = win[st]
            ok, res = _parse_group(block, lay)
            if res is not None:
                pieces.append((idx if ok.all() else idx[ok],) + res)
            if ok.all():
                idx = idx[:0]
                break
            idx = idx[~ok]
            if idx.size < MIN_GROUP:
                break
        if idx.size:
            fallback.append(idx)
    # everything not in a big group
    in_big = np.isin(lens, big) if big.size else np.zeros(n_lines, bool)
    rest = np.flatnonzero(~in_big & (lens > 0))
    if rest.size:
        fallback.append(rest)

    builder = _Builder(1 << 30, max_issues)
    fb_lines: list[int] = []
    if fallback:
        fb = np.sort(np.concatenate(fallback))
        for i in fb.tolist():
            raw = bytes(a[starts[i]:ends[i]])
            if not raw.strip():
                continue
            try:
                ts, cid, ln, payload, fl, ch = parse_candump_line(raw)
            except LineError as exc:
                builder.issue(issue_for(first_line + i, raw, str(exc)))
                continue
            except (ValueError, OverflowError) as exc:
                builder.issue(issue_for(first_line + i, raw, f"{type(exc).__name__}: {exc}"))
                continue
            builder.add(ts, cid, ln, payload, fl, ch, first_line + i)
            fb_lines.append(i)
    fbchunk = builder.flush()
    fbf = fbchunk.frames

    # one group, all good: the arrays as they are
    if len(pieces) == 1 and len(fbf) == 0:
        idx, ts, cid, dlc, data, flags, codes, names = pieces[0]
        fa = FrameArrays(ts, cid, dlc, data, flags, idx.astype(np.int64) + first_line, codes, names)
        return LogChunk(fa, fbchunk.n_unparsed, fbchunk.unparsed, n_lines)

    out = FrameArrays.empty(n_lines)
    valid = np.zeros(n_lines, bool)
    chan_index: dict[str, int] = {}

    def _remap(names):
        r = np.zeros(max(len(names), 1), np.uint16)
        for k, nm in enumerate(names):
            if nm not in chan_index:
                chan_index[nm] = len(chan_index)
            r[k] = chan_index[nm]
        return r

    for idx, ts, cid, dlc, data, flags, codes, names in pieces:
        out.ts_ns[idx] = ts
        out.can_id[idx] = cid
        out.dlc[idx] = dlc
        out.data[idx] = data
        out.flags[idx] = flags
        out.channel[idx] = _remap(names)[codes]
        valid[idx] = True
    if len(fbf):
        idx = np.array(fb_lines, np.int64)
        out.ts_ns[idx] = fbf.ts_ns
        out.can_id[idx] = fbf.can_id
        out.dlc[idx] = fbf.dlc
        out.data[idx] = fbf.data
        out.flags[idx] = fbf.flags
        out.channel[idx] = _remap(fbf.channels)[fbf.channel]
        valid[idx] = True
    out.line = np.arange(first_line, first_line + n_lines, dtype=np.int64)
    names = [""] * len(chan_index)
    for nm, k in chan_index.items():
        names[k] = nm
    fa = out.take(valid)
    fa.channels = names
    return LogChunk(fa, fbchunk.n_unparsed, fbchunk.unparsed, n_lines)


def iter_candump_chunks(path: str | os.PathLike, chunk_bytes: int = 4 << 20,
                        max_issues: int = 100) -> Iterator[LogChunk]:
    """Parse a ``candump -L`` file (gzip or plain) in chunks of about ``chunk_bytes``."""
    line_no = 1
    carry = b""
    with open_binary(path) as f:
        while True:
            block = f.read(chunk_bytes)
            if not block:
                if carry:
                    ch = parse_candump_bytes(carry, line_no, max_issues)
                    yield ch
                return
            buf = carry + block if carry else block
            cut = buf.rfind(b"\n")
            if cut < 0:
                carry = buf
                continue
            carry = buf[cut + 1:]
            ch = parse_candump_bytes(buf[:cut + 1], line_no, max_issues)
            line_no += ch.lines
            yield ch


# ---------------------------------------------------------------------------------------------
# E2E Profile 2 CRC, vectorised

def crc8h2f_table() -> np.ndarray:
    """256-entry table of CRC-8H2F (poly 0x2F, MSB first)."""
    t = np.zeros(256, np.uint8)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x2F) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        t[i] = c
    return t


CRC8H2F = crc8h2f_table()


def crc8h2f_vec(data: np.ndarray) -> np.ndarray:
    """CRC-8H2F (init 0xFF, xor-out 0xFF) of each row of ``data`` (uint8 [m, k])."""
    crc = np.full(data.shape[0], 0xFF, np.uint8)
    for j in range(data.shape[1]):
        crc = CRC8H2F[crc ^ data[:, j]]
    return crc ^ np.uint8(0xFF)


def profile2_crc_vec(data: np.ndarray, data_ids, length: int = 8) -> np.ndarray:
    """E2E Profile 2 CRC of each row of ``data`` (uint8 [m, >=length]): CRC-8H2F over
    bytes 1..length-1, then ``data_ids[counter]`` (counter = low nibble of byte 1)."""
    ids = np.asarray(data_ids, np.uint8)
    crc = np.full(data.shape[0], 0xFF, np.uint8)
    for j in range(1, length):
        crc = CRC8H2F[crc ^ data[:, j]]
    crc = CRC8H2F[crc ^ ids[data[:, 1] & 0x0F]]
    return crc ^ np.uint8(0xFF)


# ---------------------------------------------------------------------------------------------
# signal extraction

@dataclass
class _Sig:
    name: str
    shift: int
    length: int
    big_endian: bool
    signed: bool
    is_float: bool
    scale: float
    offset: float
    integer: bool        # cantools returns ints (integer scale and offset, not float)


def _compile_signal(s) -> _Sig:
    big = s.byte_order == "big_endian"
    if big:
        msb = 8 * (s.start // 8) + (7 - s.start % 8)
        shift = 63 - (msb + s.length - 1)
    else:
        shift = s.start
    if shift < 0 or shift + s.length > 64:
        raise ValueError(f"signal {s.name}: bits beyond 8 bytes are not supported")
    scale = s.scale
    offset = s.offset
    integer = (not s.is_float and isinstance(scale, int) and isinstance(offset, int))
    return _Sig(s.name, shift, s.length, big, bool(s.is_signed), bool(s.is_float), scale, offset, integer)


@dataclass
class MessageDecoder:
    """Extraction of every signal of one DBC message."""

    name: str
    frame_id: int
    extended: bool
    length: int
    signals: list[_Sig]
    cycle_time: float | None = None       # s
    data_ids: tuple[int, ...] | None = None

    @property
    def has_big_endian(self) -> bool:
        return any(s.big_endian for s in self.signals)

    def raw(self, u64_le: np.ndarray, sig: _Sig, u64_be: np.ndarray | None = None) -> np.ndarray:
        src = (u64_be if u64_be is not None else u64_le.byteswap()) if sig.big_endian else u64_le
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
        if sig.length == 64:
            return r
        return r.astype(np.int64)

    def decode_u64(self, u64_le: np.ndarray, names=None) -> dict[str, np.ndarray]:
        """Physical values (numeric, no choice names) of every signal, like
        ``cantools ... decode(data, decode_choices=False, scaling=True)``."""
        be = u64_le.byteswap() if self.has_big_endian else None
        out = {}
        for s in self.signals:
            if names is not None and s.name not in names:
                continue
            v = self.raw(u64_le, s, be)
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
        return out

    def decode_data(self, data: np.ndarray, names=None) -> dict[str, np.ndarray]:
        """Like :meth:`decode_u64`, from payload bytes (uint8 [m, 8])."""
        d = np.ascontiguousarray(data[:, :8], dtype=np.uint8)
        if d.shape[1] < 8:
            d = np.pad(d, ((0, 0), (0, 8 - d.shape[1])))
        return self.decode_u64(d.view("<u8").reshape(-1), names)


@dataclass
class DecodedMessage:
    """All frames of one message in a FrameArrays: rows, times and signals."""

    name: str
    rows: np.ndarray          # indices into the FrameArrays
    ts_ns: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.rows.shape[0])


class SignalDecoder:
    """Generic vectorised decoder of every message and signal in a cantools database.

    >>> dec = SignalDecoder.from_dbc("dbc/trike.dbc")             # doctest: +SKIP
    >>> out = dec.decode(frames)          # {name: DecodedMessage}
    >>> out["Imu"].signals["YawRate"]     # float64 array, one value per Imu frame
    """

    def __init__(self, db) -> None:
        self.db = db
        self.messages: dict[str, MessageDecoder] = {}
        self._std_lut = np.full(2048, -1, np.int16)
        self._ext: dict[int, int] = {}
        self._order: list[MessageDecoder] = []
        for m in db.messages:
            ct = m.cycle_time / 1000.0 if m.cycle_time else None
            data_ids = None
            try:
                attrs = m.dbc.attributes if m.dbc is not None else {}
                if "E2EDataIDList" in attrs and attrs["E2EDataIDList"].value:
                    data_ids = tuple(int(x, 0) for x in str(attrs["E2EDataIDList"].value).split(","))
            except (AttributeError, ValueError):
                data_ids = None
            md = MessageDecoder(m.name, m.frame_id, bool(m.is_extended_frame), m.length,
                                [_compile_signal(s) for s in m.signals], ct, data_ids)
            k = len(self._order)
            self._order.append(md)
            self.messages[m.name] = md
            if md.extended:
                self._ext[md.frame_id] = k
            else:
                self._std_lut[md.frame_id] = k

    @classmethod
    def from_dbc(cls, path: str | os.PathLike) -> "SignalDecoder":
        import cantools
        return cls(cantools.database.load_file(str(path)))

    def message_index(self, frames: FrameArrays) -> np.ndarray:
        """Per frame: index of its DBC message (any DLC), or -1 (unknown, remote, error)."""
        cid = frames.can_id
        fl = frames.flags
        std = (fl & (FLAG_EXT | FLAG_ERR | FLAG_RTR)) == 0
        key = np.where(std, self._std_lut[cid & 0x7FF], -1).astype(np.int16)
        if self._ext:
            ext = (fl & (FLAG_EXT | FLAG_ERR | FLAG_RTR)) == FLAG_EXT
            for fid, k in self._ext.items():
                key[ext & (cid == fid)] = k
        return key

    def split(self, frames: FrameArrays, key: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Rows of each message whose data length equals the DBC length."""
        if key is None:
            key = self.message_index(frames)
        out = {}
        for k, md in enumerate(self._order):
            rows = np.flatnonzero((key == k) & (frames.dlc == md.length))
            out[md.name] = rows
        return out

    def decode(self, frames: FrameArrays, names=None, key: np.ndarray | None = None,
               rows: dict[str, np.ndarray] | None = None) -> dict[str, DecodedMessage]:
        """Decode every signal of every message (or of the messages in ``names``)."""
        n = len(frames)
        u64 = np.ascontiguousarray(frames.data).view("<u8").reshape(n)
        if rows is None:
            rows = self.split(frames, key)
        out = {}
        for md in self._order:
            if names is not None and md.name not in names:
                continue
            r = rows[md.name]
            out[md.name] = DecodedMessage(md.name, r, frames.ts_ns[r], md.decode_u64(u64[r]))
        return out
