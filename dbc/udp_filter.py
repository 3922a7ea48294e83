"""A kernel receive filter by CAN ID for python-can's ``udp_multicast`` frames.

On SocketCAN a node's ``can_filters`` become ``CAN_RAW_FILTER`` and the kernel drops
every frame the node does not consume. python-can's ``udp_multicast`` has no such
thing: every node on the group receives, wakes for and msgpack-unpacks every datagram
-- the RCU the plant's three PlantTruth frames a tick, the plant its own nine (multicast
loopback) -- and drops them in Python. This module gives the same filter to a UDP
socket: a classic BPF program (``SO_ATTACH_FILTER``, no privilege needed) that reads the
arbitration ID where python-can's ``pack_message`` puts it and drops the datagram in
the kernel when no filter matches.

python-can packs a frame as a msgpack map whose first two entries are ``timestamp``
(a float64) and ``arbitration_id`` (an unsigned int), in that order
(``can/interfaces/udp_multicast/utils.py``), so the ID's msgpack tag is at byte 35 of
the payload: a positive fixint (the ID itself, < 128), ``0xcc`` + 1 byte, or ``0xcd`` +
2 bytes big-endian. The program checks that layout (map of 11, the ``timestamp`` and
``arbitration_id`` keys, the float64 tag) and *accepts* every datagram that does not
have it, is too short, or carries an ID beyond 11 bits: the kernel drops only what it
has read and knows is not wanted; everything else goes to user space as before, where
the bus's own checks see it. :func:`layout_holds` checks the layout against the
installed python-can at start-up, so a python-can that packs differently gets no
kernel filter (reported), never a wrong one.
"""
from __future__ import annotations

import ctypes
import socket
import struct
from typing import Iterable, Sequence

SO_ATTACH_FILTER = 26
UDP_HEADER = 8             # a UDP socket's filter sees the datagram from its UDP header
ID_TAG_OFFSET = 35         # payload offset of arbitration_id's msgpack tag (see the module docstring)
ACCEPT, DROP = 0xFFFFFFFF, 0

# classic BPF opcodes (linux/filter.h)
_LDW, _LDH, _LDB, _LDLEN = 0x20, 0x28, 0x30, 0x80
_JA, _JEQ, _JGE = 0x05, 0x15, 0x35
_AND, _TAX, _TXA, _RET = 0x54, 0x07, 0x87, 0x06

# (payload offset, width, value) that identify python-can's layout
_LAYOUT = ((0, 1, 0x8B),                      # fixmap of 11 entries
           (1, 1, 0xA9), (2, 4, 0x74696D65),  # fixstr 9 "time..."
           (11, 1, 0xCB),                     # float64 timestamp
           (20, 1, 0xAE), (21, 4, 0x61726269))  # fixstr 14 "arbi..."
_LOAD = {1: _LDB, 2: _LDH, 4: _LDW}


def layout_holds() -> bool:
    """True when the installed python-can packs frames as this filter expects."""
    try:
        import can
        from can.interfaces.udp_multicast.utils import pack_message
    except ImportError:
        return False
    for can_id in (0x05, 0xA0, 0x7F2):
        raw = pack_message(can.Message(arbitration_id=can_id, is_extended_id=False, timestamp=1.0, data=b"\0" * 8))
        for off, width, value in _LAYOUT:
            if int.from_bytes(raw[off:off + width], "big") != value:
                return False
        if _id_at(raw) != can_id:
            return False
    return True


def _id_at(raw: bytes) -> int | None:
    """The arbitration ID as the program reads it (None: it would accept the datagram)."""
    tag = raw[ID_TAG_OFFSET]
    if tag < 0x80:
        return tag
    if tag == 0xCC:
        return raw[ID_TAG_OFFSET + 1]
    if tag == 0xCD:
        return int.from_bytes(raw[ID_TAG_OFFSET + 1:ID_TAG_OFFSET + 3], "big")
    return None


def program(filters: Sequence[tuple[int, int]]) -> list[tuple[int, int, int, int]]:
    """The BPF program (code, jt, jf, k) that accepts a python-can datagram whose 11-bit
    ID matches one of ``filters`` ((can_id, can_mask) pairs, as python-can's
    ``can_filters``) and every datagram it cannot read; drops the rest."""
    p = UDP_HEADER
    code: list[tuple[int, int, int, int | str]] = []   # jump targets by label, resolved below
    labels: dict[str, int] = {}

    def jump(op: int, k: int, jt: str | None, jf: str | None) -> None:
        code.append((op, jt or "", jf or "", k))

    code.append((_LDLEN, 0, 0, 0))
    jump(_JGE, p + ID_TAG_OFFSET + 3, None, "accept")
    for off, width, value in _LAYOUT:
        code.append((_LOAD[width], 0, 0, p + off))
        jump(_JEQ, value, None, "accept")
    code.append((_LDB, 0, 0, p + ID_TAG_OFFSET))
    jump(_JGE, 0x80, "tagged", "check")            # a positive fixint is the ID itself
    labels["tagged"] = len(code)
    jump(_JEQ, 0xCC, None, "u16")
    code.append((_LDB, 0, 0, p + ID_TAG_OFFSET + 1))
    code.append((_JA, 0, 0, "check"))
    labels["u16"] = len(code)
    jump(_JEQ, 0xCD, None, "accept")                # uint32: an extended ID, user space decides
    code.append((_LDH, 0, 0, p + ID_TAG_OFFSET + 1))
    jump(_JGE, 0x800, "accept", "check")            # beyond 11 bits: user space decides
    labels["check"] = len(code)
    code.append((_TAX, 0, 0, 0))
    for can_id, mask in filters:
        mask &= 0x7FF
        code.append((_TXA, 0, 0, 0))
        code.append((_AND, 0, 0, mask))
        jump(_JEQ, can_id & mask, "accept", None)
    code.append((_RET, 0, 0, DROP))
    labels["accept"] = len(code)
    code.append((_RET, 0, 0, ACCEPT))
    return [_resolve(i, ins, labels) for i, ins in enumerate(code)]


def _resolve(i: int, ins: tuple, labels: dict[str, int]) -> tuple[int, int, int, int]:
    op, jt, jf, k = ins

    def rel(target) -> int:
        if target in ("", 0):
            return 0
        d = labels[target] - i - 1
        if not 0 <= d <= 255:
            raise ValueError(f"BPF jump of {d} instructions")
        return d
    if op == _JA:
        return op, 0, 0, rel(k)
    return op, rel(jt), rel(jf), int(k)


def attach(sock: socket.socket, filters: Iterable[tuple[int, int]]) -> int:
    """Attach the filter for ``filters`` to ``sock``; returns its length in instructions.
    OSError if the kernel refuses it."""
    prog = program(list(filters))
    buf = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *ins) for ins in prog))
    fprog = struct.pack("@HP", len(prog), ctypes.addressof(buf))
    sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    return len(prog)
