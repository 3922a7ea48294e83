"""``candump -L`` text: the per-line parser (the reference for every line form), the numpy
parser derived from it, and the writer.

Accepted line forms, as written by can-utils ``candump -L`` and python-can's
``CanutilsLogWriter``::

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
are skipped silently. The default and ``-t`` formats of candump (``vcan0  123   [4]  DE AD
BE EF``) are recognised as such and reported with the hint to record with ``-L``.

The numpy parser (:func:`parse_candump_bytes`, :func:`iter_candump_chunks`)
---------------------------------------------------------------------------
A chunk of text (4 MiB by default, cut at a newline, so memory stays bounded for logs
larger than RAM; gzip is decompressed on the fly) becomes one ``uint8`` array. Lines are
found with one vectorised newline search and grouped by length. In a group, the first
line is parsed by :func:`parse_candump_line` to learn its *layout* (columns of the
seconds, fraction, interface, ID, data, R/T suffix); then every line of the group is
checked against that layout column-wise (fixed characters, decimal digits, hex digits)
and converted with lookup tables and ``binascii.unhexlify`` -- no Python loop over lines.
A log written by one logger has one or a few lengths, so nearly every line takes this
path; lines that fail the check, and lengths seen fewer than :data:`MIN_GROUP` times, go
to the per-line parser, which either parses them (rare forms: remote frames, raw DLC
suffixes, odd spacing) or reports them with their line number and the reason. When all
lines of a chunk have the same length the chunk is reshaped into a 2-D ``[lines,
length]`` view without a copy.
"""
from __future__ import annotations

import binascii
import gzip
import os
import re
from dataclasses import dataclass
from typing import IO, TYPE_CHECKING, Iterable, Iterator

import numpy as np

if TYPE_CHECKING:
    import can

from tools.logs.frames import (CAN_ERR_FLAG, DATA_WIDTH, FD_DATA_WIDTH, FLAG_BRS, FLAG_ERR, FLAG_ESI, FLAG_EXT,
                               FLAG_FD, FLAG_RTR, FLAG_TX, FrameArrays, FrameBuilder, LogChunk, ParseIssue)

CAN_ERR_BUSERROR = 0x00000080
#: suffixes read as candump -L text by the fast parser (also with ``.gz`` appended)
CANDUMP_SUFFIXES = (".log", ".candump", ".txt")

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
    if ts_ns >= 1 << 63:
        raise LineError("timestamp beyond 2262 (does not fit 64-bit nanoseconds)")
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


_DEFAULT_FORMAT_RE = re.compile(rb"^(\(\S+\)\s+)?\S+\s+[0-9A-Fa-f]{3,8}\s+\[\d+\]")
DEFAULT_FORMAT_HINT = ("candump's default/-t screen format, not a log: record with 'candump -L' "
                       "(or 'candump -l', which writes candump -L lines to a file)")


def _why_not(s: bytes) -> str:
    if _DEFAULT_FORMAT_RE.match(s):
        return DEFAULT_FORMAT_HINT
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



#: a line length must occur at least this often in a chunk to be parsed vectorised
MIN_GROUP = 16
#: seconds from which a time may not fit int64 ns (2262): left to the per-line parser
MAX_SECONDS = (1 << 63) // 1_000_000_000

_HEX = np.full(256, -1, np.int16)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _i
_NONSPACE = np.ones(256, bool)           # the bytes of an interface name: regex \S
_NONSPACE[list(b" \t\n\r\f\v")] = False
_DIR_OK = np.zeros(256, bool)
_DIR_OK[list(b"RrTt")] = True
_POW10 = np.array([10 ** k for k in range(19)], np.int64)


@dataclass
class _Layout:
    """Columns of the fields of one line length (learnt from one line of the group)."""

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
_PAST9 = _U(0x7676767676767676)      # + this sets bit 7 of every byte above 9
_BIT7 = _U(0x8080808080808080)
_BYTES_0_4 = _U(0x000000FF000000FF)
_MUL_01_45 = _U(100 + (1_000_000 << 32))
_MUL_23_67 = _U(1 + (10_000 << 32))


@dataclass
class _Rows:
    """Lines of one length as a ``[n, L]`` block; for evenly spaced lines also where they
    sit in the chunk's text (``text[first + k * stride]`` starts line k), so that 8 bytes
    at a column can be read as one ``uint64`` per line without a copy (an operation on
    that view is one pass over the text; a copy of it first costs more, measured)."""

    block: np.ndarray
    text: np.ndarray | None = None
    first: int = 0
    stride: int = 0

    def word(self, c: int) -> np.ndarray | None:
        """Bytes ``c .. c+7`` of every line as a little-endian uint64 (an unaligned strided
        view), or None (lines not evenly spaced, or the last line's 8 bytes leave the text)."""
        if self.text is None:
            return None
        n = self.block.shape[0]
        off = self.first + c
        if off < 0 or off + (n - 1) * self.stride + 8 > self.text.size:
            return None
        return np.ndarray((n,), "<u8", self.text, off, (self.stride,))


def _swar_digits(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """8 ASCII digits per uint64, most significant in the lowest byte, already XORed with
    '0': (valid, value). Valid: no byte above 9 (``x + 0x76..`` or ``x`` itself has bit 7 of
    such a byte set; a carry out of an invalid byte only sets more bits). Value: digit pairs
    ``10 d_i + d_i+1`` in the even bytes, then two multiplications place the four pairs
    (the SWAR parse of simdjson, Lemire 2018) -- five passes instead of one per digit."""
    ok = (((x + _PAST9) | x) & _BIT7) == 0
    v = x * _U(10) + (x >> _U(8))
    v = ((v & _BYTES_0_4) * _MUL_01_45 + ((v >> _U(16)) & _BYTES_0_4) * _MUL_23_67) >> _U(32)
    return ok, v


def _digits(rows: _Rows, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Decimal digits in columns a..b of each line: (valid bool [n], value int64 [n]).

    In pieces of up to 8 digits from the left, each one uint64 (:func:`_swar_digits`): read
    in place from the text when the lines are evenly spaced (shifted left so that the bytes
    after the piece drop out and zeros lead), else copied right-aligned into '0'-padded words."""
    n = rows.block.shape[0]
    w = b - a
    k = max(1, (w + 7) // 8)
    first = w - 8 * (k - 1)
    ok = np.ones(n, bool)
    val = np.zeros(n, np.uint64)
    words = None
    p = a
    for j in range(k):
        wp = first if j == 0 else 8
        word = rows.word(p)
        if word is not None:
            x = (word ^ _ASCII0) << _U(8 * (8 - wp))
        else:
            if words is None:
                z = np.full((n, 8 * k), 48, np.uint8)
                z[:, 8 * k - w:] = rows.block[:, a:b]
                words = z.view("<u8")
            x = words[:, j] ^ _ASCII0
        pok, v = _swar_digits(x)
        ok &= pok
        val = val * _U(100_000_000) + v if j else v
        p += wp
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


def _timestamps(rows: _Rows, lay: _Layout, ok: np.ndarray) -> np.ndarray | None:
    """ns since the epoch of every line (``ok`` cleared where a digit is not one, or where
    the time may not fit int64 ns: the per-line parser decides those), or None when the
    seconds have more than 10 digits."""
    s0, s1 = lay.sec
    if s1 - s0 > 10:
        return None
    sok, sec = _digits(rows, s0, s1)
    ok &= sok & (sec < MAX_SECONDS)
    ts = sec * 1_000_000_000
    if lay.frac is not None:
        f0, f1 = lay.frac
        fw = min(f1 - f0, 9)
        fok, frac = _digits(rows, f0, f0 + fw)
        ok &= fok
        if f1 - f0 > fw:
            ok &= _digits(rows, f0 + fw, f1)[0]
        ts += frac * _POW10[9 - fw]
    return ts


def _payload(block: np.ndarray, lay: _Layout, ok: np.ndarray) -> np.ndarray:
    """The data bytes of every line (uint8 [n, 8 or 64]); ``ok`` cleared where not hex."""
    n = block.shape[0]
    d0, d1 = lay.data
    nbytes = (d1 - d0) // 2
    data = np.zeros((n, DATA_WIDTH if nbytes <= DATA_WIDTH else FD_DATA_WIDTH), np.uint8)
    if nbytes:
        raw = np.ascontiguousarray(block[:, d0:d1])
        try:
            db = np.frombuffer(binascii.unhexlify(raw), np.uint8).reshape(n, nbytes)
        except (binascii.Error, ValueError):
            h = _HEX[raw]
            ok &= np.all(h >= 0, axis=1)
            hx = (h & 0xF).astype(np.uint8)
            db = (hx[:, 0::2] << 4) | hx[:, 1::2]
        data[:, :nbytes] = db
    return data


def _channel_check(block: np.ndarray, lay: _Layout, ok: np.ndarray) -> np.ndarray:
    """Lines whose interface name is the first line's (bool [n]); ``ok`` cleared where the
    name holds a blank (regex ``\\S+``: such a line is not this layout)."""
    c0, c1 = lay.chan
    first = block[0, c0:c1]
    same = np.ones(block.shape[0], bool)
    for k in range(c1 - c0):
        same &= block[:, c0 + k] == first[k]
    if not (same.all() and _NONSPACE[first].all()):
        for k in range(c1 - c0):
            ok &= _NONSPACE[block[:, c0 + k]]
    return same


def _fixed_match(rows: _Rows, lay: _Layout) -> np.ndarray | None:
    """Lines whose fixed characters -- the layout's constant columns and the interface name --
    are those of the first line, compared as a few uint64 words per line (``(word & mask) ==
    first's``: one pass over the text per 8 columns instead of one per column); None when
    the words cannot be read in place or the first line itself does not fit the layout
    (its constants, a blank-free name). All True: the column checks are not needed."""
    block = rows.block
    c0, c1 = lay.chan
    first = block[0]
    L = block.shape[1]
    if (rows.text is None or L < 8 or not (first[lay.const_cols] == lay.template[lay.const_cols]).all()
            or not _NONSPACE[first[c0:c1]].all()):
        return None
    cols = sorted(set(lay.const_cols.tolist()) | set(range(c0, c1)))
    match = np.ones(block.shape[0], bool)
    i = 0
    while i < len(cols):
        c = min(cols[i], L - 8)         # the word stays inside the line
        mask = 0
        while i < len(cols) and cols[i] < c + 8:
            mask |= 0xFF << (8 * (cols[i] - c))
            i += 1
        word = rows.word(c)
        if word is None:
            return None
        m = _U(mask)
        match &= (word & m) == (np.frombuffer(bytes(first[c:c + 8]), "<u8")[0] & m)
    return match


def _parse_group(rows: _Rows, lay: _Layout):
    """Validate and convert a [n, L] block of lines with layout ``lay``.

    Returns ``ok`` (bool [n]) and, for the ok rows, (ts_ns, can_id, dlc, data, flags,
    chan_codes, chan_names)."""
    block = rows.block
    n = block.shape[0]
    ok = np.ones(n, bool)
    match = _fixed_match(rows, lay)
    fixed = match is not None and bool(match.all())    # every line's fixed characters are the first's
    if not fixed:
        for c in lay.const_cols:
            ok &= block[:, c] == lay.template[c]
    ts = _timestamps(rows, lay, ok)
    if ts is None:
        return np.zeros(n, bool), None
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
    data = _payload(block, lay, ok)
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
    same = np.ones(n, bool) if fixed else _channel_check(block, lay, ok)
    if not ok.all():
        if not ok.any():
            return ok, None
        block, ts, can_id, data, flags, same = block[ok], ts[ok], can_id[ok], data[ok], flags[ok], same[ok]
    m = block.shape[0]
    dlc = np.full(m, (lay.data[1] - lay.data[0]) // 2, np.uint8)
    c0, c1 = lay.chan
    if same.all():
        names = [bytes(block[0, c0:c1]).decode(errors="replace")]
        codes = np.zeros(m, np.uint16)
    else:
        v = np.ascontiguousarray(block[:, c0:c1]).view(f"V{c1 - c0}").ravel()
        uniq, codes = np.unique(v, return_inverse=True)
        names = [bytes(u).decode(errors="replace") for u in uniq]
        codes = codes.astype(np.uint16).ravel()
    return ok, (ts, can_id, dlc, data, flags, codes, names)


def parse_candump_bytes(buf: bytes | bytearray, first_line: int = 1, max_issues: int = 100) -> LogChunk:
    """Parse complete ``candump -L`` lines in ``buf`` (line ``first_line`` first).

    The last line need not end with a newline. Returns a :class:`LogChunk` whose
    ``lines`` counts the lines in ``buf``."""
    a = np.frombuffer(buf, np.uint8)
    if a.size == 0:
        return LogChunk(FrameArrays.empty(), 0, [], 0)
    pieces = None
    bounds = _uniform_bounds(buf, a)
    if bounds is not None:        # every line one length (as far as the LFs at the slot ends tell)
        pieces, fallback = _parse_groups(a, bounds[0], bounds[1] - bounds[0])
        if _holds_lf(buf, bounds, fallback):
            pieces = None         # a slot that failed holds an LF: the lines are not what they seemed
    if pieces is None:
        bounds = _line_bounds(a)
        pieces, fallback = _parse_groups(a, bounds[0], bounds[1] - bounds[0])
    starts, ends = bounds
    n_lines = starts.size
    fbchunk, fb_lines = _parse_lines(a, starts, ends, fallback, first_line, max_issues)
    if len(pieces) == 1 and len(fbchunk.frames) == 0:   # one group, all good: the arrays as they are
        idx, ts, cid, dlc, data, flags, codes, names = pieces[0]
        fa = FrameArrays(ts, cid, dlc, data, flags, idx.astype(np.int64) + first_line, codes, names)
    else:
        fa = _assemble(pieces, fbchunk.frames, fb_lines, n_lines, first_line)
    return LogChunk(fa, fbchunk.n_unparsed, fbchunk.unparsed, n_lines)


def _uniform_bounds(buf: bytes | bytearray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Start and end of every line when ``buf`` (``a``: its bytes) looks like lines of one
    length, each ending in LF -- judged from the first line and the LF at the end of every
    line's slot, without a search of the whole text: an LF elsewhere fails the layout check
    of its slot, and a failed slot holding an LF sends the chunk to :func:`_line_bounds` --
    else None."""
    step = buf.find(b"\n") + 1
    if step < 2 or len(buf) % step or buf[step - 2] == 13:
        return None
    n = len(buf) // step
    if n < MIN_GROUP or not (a[step - 1::step] == 10).all():
        return None
    starts = np.arange(0, len(buf), step, dtype=np.int64)
    return starts, starts + (step - 1)


def _holds_lf(buf: bytes | bytearray, bounds, fallback: list[np.ndarray]) -> bool:
    """Whether a slot no layout fitted holds an LF (then the slots were not the lines)."""
    if not fallback:
        return False
    rows = np.concatenate(fallback)
    return any(buf.find(b"\n", s, e) >= 0 for s, e in zip(bounds[0][rows].tolist(), bounds[1][rows].tolist()))


def _line_bounds(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive, without CR LF) of every line of the text ``a``."""
    nl = np.flatnonzero(a == 10)
    if nl.size == 0 or nl[-1] != a.size - 1:
        nl = np.append(nl, a.size)   # virtual newline after an unterminated last line
    starts = np.empty(nl.size, np.int64)
    starts[0] = 0
    starts[1:] = nl[:-1] + 1
    ends = nl.astype(np.int64)
    cr = (a[np.maximum(ends - 1, 0)] == 13) & (ends > starts)
    return starts, (ends - cr if cr.any() else ends)


def _parse_groups(a: np.ndarray, starts: np.ndarray, lens: np.ndarray):
    """Vectorised parse of the lines grouped by length: ``(pieces, fallback)`` -- pieces
    ``(line_idx, ts, id, dlc, data, flags, codes, names)``, and the line indices left to
    the per-line parser."""
    n_lines = starts.size
    fallback: list[np.ndarray] = []
    pieces = []
    counts = np.bincount(np.minimum(lens, 1024))
    big = np.flatnonzero(counts >= MIN_GROUP)
    big = big[(big > 0) & (big < 1024)]
    uniform = big.size == 1 and counts[big[0]] == n_lines
    for L in big.tolist():
        idx = np.arange(n_lines) if uniform else np.flatnonzero(lens == L)
        idx = _parse_length(a, starts, idx, L, pieces)
        if idx.size:
            fallback.append(idx)
    if uniform:
        return pieces, fallback
    in_big = np.isin(lens, big) if big.size else np.zeros(n_lines, bool)   # everything not in a big group
    rest = np.flatnonzero(~in_big & (lens > 0))
    if rest.size:
        fallback.append(rest)
    return pieces, fallback


def _parse_length(a: np.ndarray, starts: np.ndarray, idx: np.ndarray, L: int, pieces: list) -> np.ndarray:
    """Parse the lines ``idx`` (all of length ``L``) with up to 4 layouts learnt from them;
    appends to ``pieces``, returns the lines no layout fitted."""
    win = None
    for _attempt in range(4):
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
            rows = _Rows(block, a, int(st[0]), stride)
        else:
            if win is None:
                win = np.lib.stride_tricks.sliding_window_view(a, L)
            rows = _Rows(win[st])
        ok, res = _parse_group(rows, lay)
        if res is not None:
            pieces.append((idx if ok.all() else idx[ok],) + res)
        if ok.all():
            return idx[:0]
        idx = idx[~ok]
        if idx.size < MIN_GROUP:
            break
    return idx


def _parse_lines(a, starts, ends, fallback: list[np.ndarray], first_line: int, max_issues: int):
    """The per-line parser on the ``fallback`` lines: ``(chunk, line indices parsed)``."""
    builder = FrameBuilder(1 << 30, max_issues)
    fb_lines: list[int] = []
    if fallback:
        for i in np.sort(np.concatenate(fallback)).tolist():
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
    return builder.flush(), fb_lines


def _assemble(pieces, fbf: FrameArrays, fb_lines: list[int], n_lines: int, first_line: int) -> FrameArrays:
    """The frames of the vectorised pieces and of the per-line parser, in line order."""
    width = max([p[4].shape[1] for p in pieces] + [fbf.width])
    out = FrameArrays.empty(n_lines, width=width)
    valid = np.zeros(n_lines, bool)
    chan_index: dict[str, int] = {}

    def _remap(names):
        r = np.zeros(max(len(names), 1), np.uint16)
        for k, nm in enumerate(names):
            if nm not in chan_index:
                chan_index[nm] = len(chan_index)
            r[k] = chan_index[nm]
        return r

    parts = [(idx, ts, cid, dlc, data, flags, _remap(names)[codes]) for idx, ts, cid, dlc, data, flags, codes, names
             in pieces]
    if len(fbf):
        parts.append((np.array(fb_lines, np.int64), fbf.ts_ns, fbf.can_id, fbf.dlc, fbf.data, fbf.flags,
                      _remap(fbf.channels)[fbf.channel]))
    for idx, ts, cid, dlc, data, flags, chan in parts:
        out.ts_ns[idx], out.can_id[idx], out.dlc[idx], out.flags[idx], out.channel[idx] = ts, cid, dlc, flags, chan
        out.data[idx, :data.shape[1]] = data
        valid[idx] = True
    out.line = np.arange(first_line, first_line + n_lines, dtype=np.int64)
    names = [""] * len(chan_index)
    for nm, k in chan_index.items():
        names[k] = nm
    fa = out.take(valid)
    fa.channels = names
    return fa


def iter_candump_chunks(path: str | os.PathLike, chunk_bytes: int = 4 << 20,
                        max_issues: int = 100) -> Iterator[LogChunk]:
    """Parse a ``candump -L`` file (gzip or plain) in chunks of about ``chunk_bytes``.

    Each chunk is read into a fresh buffer behind the partial line the previous one left
    (``readinto``: the text is copied once, from the file), cut after its last LF."""
    line_no = 1
    carry = b""
    with open_binary(path) as f:
        while True:
            buf = bytearray(len(carry) + chunk_bytes)
            buf[:len(carry)] = carry
            with memoryview(buf) as view:
                n = f.readinto(view[len(carry):])     # (the slice is released when the call returns)
            if not n:
                if carry:
                    yield parse_candump_bytes(carry, line_no, max_issues)
                return
            del buf[len(carry) + n:]
            cut = buf.rfind(b"\n")
            if cut < 0:
                carry = bytes(buf)
                continue
            carry = bytes(buf[cut + 1:])
            del buf[cut + 1:]
            ch = parse_candump_bytes(buf, line_no, max_issues)
            line_no += ch.lines
            yield ch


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
