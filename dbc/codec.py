"""Frame codec over ``trike.dbc``: physical values <-> ``can.Message`` with E2E applied.

``FrameEncoder.encode(name, values)`` returns a ready-to-send ``can.Message`` (alive
counter and CRC applied, values saturated to the DBC range like a real sensor's
output). ``FrameDecoder.decode(msg)`` returns the signals plus a status that says
exactly what is wrong; no input, however malformed, raises out of it. Validity is
decided here, once, at the edge: the rest of a node trusts ``DecodedFrame.ok``.

Speed: signals are packed and unpacked by :class:`FastMessageCodec`, straight-line code
generated once per message from cantools' own signal definitions and checked against
cantools before use (about half the cost of going through cantools per frame); the
messages it does not cover (IEEE floats, multiplexing) and any value cantools would
refuse go through cantools. ``fast=False`` on the encoder or decoder keeps every frame
on the cantools path (the reference: the same frames, statuses and details).
"""
from __future__ import annotations

import enum
import struct
import weakref
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import can
from cantools.database.can import Message
from cantools.database.conversion import (BaseConversion, IdentityConversion, LinearConversion, LinearIntegerConversion,
                                          NamedSignalConversion)

from . import CAN_ERR_FLAG
from .contract import (BENCH_NODE, E2E_SIGNALS, PLANT_NODES, RCU_NODE, Contract, MessageSpec,  # noqa: F401 (re-exported)
                       compiled_contract, default_contract, load_contract, load_foreign_contract)
from .e2e import COUNTER_MODULO, Profile2, counter_delta, crc_ok, frames_lost, protect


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
        return self.status is _OK


class FastMessageCodec:
    """Shift-and-mask codec of one message, generated once from its cantools signal definitions.

    Each signal is ``raw = (word >> shift) & mask`` on the payload read as one integer --
    little-endian (``int.from_bytes(data, "little")``; the shift is the start bit) or,
    for Motorola signals, big-endian (the shift counts from the payload's last bit) --
    then a two's-complement sign extension and cantools' own ``raw * scale + offset``
    with the conversion's own scale and offset objects, so the values and their types
    (int or float) are exactly cantools'. Encoding is the reverse with cantools'
    rounding (``numeric_scaled_to_raw``). The per-message functions are generated as
    straight-line Python from those definitions (nothing is written per message), and
    each is checked against cantools on sample payloads before it is used.

    Covered: integer signals of 1..64 bits, either byte order, either sign, Identity,
    Linear, LinearInteger and Named conversions. Not covered (``build`` returns None
    and the codec uses cantools): IEEE float signals, multiplexed and container
    messages. ``encode`` returns None where cantools would raise (a raw value that does
    not fit its field, a value that is not a number): the caller then asks cantools,
    which raises its own error.

    - ``decode_raw(data)``: ``cantools decode(data, decode_choices=False, scaling=True)``
      (same keys, order, values and types), for a payload of the message's length.
    - ``decode_float(data)``: the same values as floats.
    - ``decode_checked(data)``: ``(decode_float(data), bad)`` with ``bad`` the first
      ranged signal outside its DBC range +- 1e-9 as ``(name, cantools value)``, or None.
    - ``encode(values)``: the encoder's payload before E2E (ranged signals
      ``float(values.get(name, 0.0))`` saturated to the DBC range, NaN -> 0; CRC and
      Counter 0), i.e. ``cantools encode(..., scaling=True, padding=False, strict=False)``.
    """

    __slots__ = ("spec", "e2e", "source", "decode_raw", "decode_float", "decode_checked", "encode")

    def __init__(self, spec: MessageSpec, fields: list[_Field], enc: list[_Field] | None,
                 base: tuple[int, int]) -> None:
        self.spec = spec
        self.e2e = _profile2(spec.data_ids)   # E2E of the message, prepared (None: unprotected)
        ns: dict = {}
        n = spec.length
        src = [_gen_decode("decode_raw", fields, "raw", ns, n), _gen_decode("decode_float", fields, "float", ns, n),
               _gen_decode("decode_checked", fields, "checked", ns, n)]
        if enc is not None:
            src.append(_gen_encode(enc, base, spec.length, ns))
        self.source = "\n\n".join(src)
        # the source and its constants (by type and repr: 1 is not 1.0, -0.0 is not 0.0) say
        # everything the functions do: one compilation and one check per distinct layout
        key = (self.source, tuple((k, type(v).__qualname__, repr(v)) for k, v in sorted(ns.items())))
        funcs = _COMPILED.get(key, _UNSEEN)
        if funcs is None:
            raise AssertionError(f"{spec.name}: the generated codec disagreed with cantools")
        if funcs is not _UNSEEN:
            self.decode_raw, self.decode_float, self.decode_checked, self.encode = funcs
            return
        exec(compile(self.source, f"<FastMessageCodec {spec.name}>", "exec"), ns)
        self.decode_raw = ns["decode_raw"]
        self.decode_float = ns["decode_float"]
        self.decode_checked = ns["decode_checked"]
        self.encode = ns.get("encode")
        try:
            self._self_check()
        except AssertionError:
            _COMPILED[key] = None
            raise
        _COMPILED[key] = (self.decode_raw, self.decode_float, self.decode_checked, self.encode)

    def _self_check(self) -> None:
        """Never trust generated code blindly: it must reproduce cantools on samples."""
        spec = self.spec
        m, n = spec.cantools_message, spec.length
        for data in (bytes(n), b"\xff" * n, bytes(range(1, n + 1)), bytes(range(0xF0, 0xF0 - 3 * n, -3))):
            ref = m.decode(data, decode_choices=False, scaling=True)
            got = self.decode_raw(data)
            if [(k, type(v), v) for k, v in got.items()] != [(k, type(v), v) for k, v in ref.items()]:
                raise AssertionError(f"{spec.name}: decode disagrees with cantools on {data.hex()}")
            if self.decode_float(data) != {k: float(v) for k, v in ref.items()}:
                raise AssertionError(f"{spec.name}: float decode disagrees with cantools on {data.hex()}")
        if self.encode is not None:
            for values in ({}, {s: lo for s, lo, _ in spec.ranges}, {s: hi for s, _, hi in spec.ranges},
                           {s: (lo + hi) / 3 for s, lo, hi in spec.ranges}):
                got = self.encode(values)
                try:
                    ref = FrameEncoder._encode_reference(spec, values)
                except Exception:
                    ref = None
                if got is not None and got != ref:
                    raise AssertionError(f"{spec.name}: encode disagrees with cantools on {values}")

    @classmethod
    def build(cls, spec: MessageSpec) -> "FastMessageCodec | None":
        """The fast codec of ``spec``'s message, or None if it is not covered."""
        m = spec.cantools_message
        if m.is_container or m.is_multiplexed() or not m.signals or m.length != spec.length:
            return None
        nbits = 8 * m.length
        limits = {sname: (lo, hi) for sname, lo, hi in spec.ranges}
        fields = []
        for s in m.signals:
            conv = s.conversion
            if s.is_float or conv.is_float or type(conv) not in _CONVERSIONS or s.multiplexer_ids:
                return None
            if type(conv) is NamedSignalConversion:   # choices aside, it is the plain conversion
                conv = BaseConversion.factory(scale=conv.scale, offset=conv.offset, is_float=conv.is_float)
            n = s.length
            if s.byte_order == "little_endian":
                word, shift = 0, s.start
            else:  # Motorola: the MSB at the sawtooth start bit, counted from the first bit sent
                word, shift = 1, nbits - (8 * (s.start // 8) + (7 - s.start % 8)) - n
            if not 1 <= n <= 64 or shift < 0 or shift + n > nbits:
                return None
            lo, hi = limits.get(s.name, (None, None))
            fields.append(_Field(s.name, word, shift, n, bool(s.is_signed), conv, lo, hi))
        # the encoder passes the ranged signals and, when protected, CRC = Counter = 0;
        # cantools needs every signal, so a message with others is not covered
        fixed = [f for f in fields if f.lo is None]
        enc: list[_Field] | None = [f for f in fields if f.lo is not None]
        base = [0, 0]
        if fixed and (spec.data_ids is None or any(f.name not in E2E_SIGNALS for f in fixed)):
            enc = None
        else:
            for f in fixed:
                raw = f.to_raw(0)
                if not f.fits(raw):
                    enc = None
                    break
                base[f.word] |= (raw & f.mask) << f.shift
        if enc is not None:  # in the order of spec.ranges: the reference's saturation order
            order = {sname: i for i, (sname, _, _) in enumerate(spec.ranges)}
            enc.sort(key=lambda f: order[f.name])
        try:
            return cls(spec, fields, enc, (base[0], base[1]))
        except AssertionError:
            return None


class _Field:
    """One signal for the generator."""

    def __init__(self, name: str, word: int, shift: int, n: int, signed: bool, conv, lo, hi) -> None:
        self.name, self.word, self.shift, self.n, self.signed = name, word, shift, n, signed
        self.mask = (1 << n) - 1
        self.conv = conv
        self.identity = type(conv) is IdentityConversion
        self.lo, self.hi = lo, hi   # DBC range of a ranged signal (None: CRC, Counter)

    def to_raw(self, v):
        return self.conv.numeric_scaled_to_raw(v)

    def fits(self, raw: int) -> bool:
        if self.signed:
            return -(1 << (self.n - 1)) <= raw < (1 << (self.n - 1))
        return 0 <= raw <= self.mask


_STRUCT_CODES = {8: "b", 16: "h", 32: "i", 64: "q"}


def _gen_decode(fname: str, fields: list[_Field], mode: str, ns: dict, length: int) -> str:
    """Source of one decode function. Little-endian fields on whole bytes (8/16/32/64 bits
    at a byte boundary) and fields inside one byte come out of one ``struct`` unpack of
    the payload; the others are shifted out of the payload read as an integer."""
    aligned: dict[int, int] = {}          # byte offset -> field index, for whole-byte fields
    for i, f in enumerate(fields):
        if f.word == 0 and f.shift % 8 == 0 and f.n in _STRUCT_CODES:
            aligned[f.shift // 8] = i
    covered = {off + k for off, i in aligned.items() for k in range(fields[i].n // 8)}
    in_byte: dict[int, int] = {}          # field index -> byte offset, for fields inside one byte
    for i, f in enumerate(fields):
        if (i not in aligned.values() and f.word == 0 and f.shift // 8 == (f.shift + f.n - 1) // 8
                and f.shift // 8 not in covered):
            in_byte[i] = f.shift // 8
    bytes_needed = set(in_byte.values())
    fmt, names, off = "<", [], 0
    while off < length:
        if off in aligned:
            f = fields[aligned[off]]
            code = _STRUCT_CODES[f.n]
            fmt += code if f.signed else code.upper()
            names.append(f"v{aligned[off]}")
            off += f.n // 8
        elif off in bytes_needed:
            fmt += "B"
            names.append(f"b{off}")
            off += 1
        else:
            fmt += "x"
            off += 1
    words = sorted({f.word for i, f in enumerate(fields) if i not in in_byte and i not in aligned.values()})
    out = []
    if names:
        ns["_Struct"] = struct.Struct
        out.append(f"_unpack_{fname} = _Struct({fmt!r}).unpack")
        out.append(f"def {fname}(data, _from=int.from_bytes, _unpack=_unpack_{fname}):")
        out.append(f"    {', '.join(names)}{',' if len(names) == 1 else ''} = _unpack(data)")
    else:
        out.append(f"def {fname}(data, _from=int.from_bytes):")
    for w in words:
        out.append(f"    w{w} = _from(data, {'big' if w else 'little'!r})")
    items, checks = [], []
    for i, f in enumerate(fields):
        if i in in_byte:
            k = f.shift % 8
            src = f"b{in_byte[i]}"
            out.append(f"    v{i} = ({src} >> {k}) & {f.mask}" if k else
                       (f"    v{i} = {src} & {f.mask}" if f.n < 8 else f"    v{i} = {src}"))
        elif i not in aligned.values():
            out.append(f"    v{i} = (w{f.word} >> {f.shift}) & {f.mask}" if f.shift else f"    v{i} = w{f.word} & {f.mask}")
        if f.signed and i not in aligned.values():   # struct sign-extends the whole-byte ones
            out.append(f"    if v{i} & {1 << (f.n - 1)}:")
            out.append(f"        v{i} -= {1 << f.n}")
        if not f.identity:   # Identity returns the raw int itself; else cantools' raw * scale + offset
            ns[f"_s{i}"], ns[f"_o{i}"] = f.conv.scale, f.conv.offset
            out.append(f"    v{i} = v{i} * _s{i} + _o{i}")
        # as float: ints need the call; Linear values are floats already (float(x) is x)
        as_float = f"float(v{i})" if (f.identity or type(f.conv) is LinearIntegerConversion) else f"v{i}"
        items.append(f"{f.name!r}: {as_float if mode != 'raw' else f'v{i}'}")
        if mode == "checked" and f.lo is not None:
            ns[f"_lo{i}"], ns[f"_hi{i}"] = f.lo - 1e-9, f.hi + 1e-9
            checks.append(f"    if not _lo{i} <= v{i} <= _hi{i}:\n        return out, ({f.name!r}, v{i})")
    if mode == "checked":
        out.append("    out = {" + ", ".join(items) + "}")
        out += checks
        out.append("    return out, None")
    else:
        out.append("    return {" + ", ".join(items) + "}")
    return "\n".join(out)


def _gen_encode(enc: list[_Field], base: tuple[int, int], length: int, ns: dict) -> str:
    out = ["def encode(values):", "    try:", "        get = values.get",
           f"        w0, w1 = {base[0]}, {base[1]}"]
    for i, f in enumerate(enc):
        ns[f"_elo{i}"], ns[f"_ehi{i}"] = f.lo, f.hi
        out.append(f"        v = float(get({f.name!r}, 0.0))")
        out.append(f"        if not (_elo{i} <= v <= _ehi{i}):  # saturate like a sensor; NaN becomes 0")
        out.append(f"            v = 0.0 if v != v else (_ehi{i} if v > _ehi{i} else _elo{i})")
        if f.identity:                                   # cantools: round(v)
            out.append("        r = round(v)")
        elif type(f.conv) is LinearConversion:           # cantools: round((v - offset) / scale)
            ns[f"_es{i}"], ns[f"_eo{i}"] = f.conv.scale, f.conv.offset
            out.append(f"        r = round((v - _eo{i}) / _es{i})")
        else:                                            # LinearInteger: cantools' own method
            ns[f"_eraw{i}"] = f.conv.numeric_scaled_to_raw
            out.append(f"        r = _eraw{i}(v)")
        lo, hi = (-(1 << (f.n - 1)), (1 << (f.n - 1)) - 1) if f.signed else (0, f.mask)
        out.append(f"        if not {lo} <= r <= {hi}:")
        out.append("            return None")
        out.append(f"        w{f.word} |= (r & {f.mask}) << {f.shift}" if f.shift else f"        w{f.word} |= r & {f.mask}")
    out.append("    except Exception:   # cantools raises its own error for it")
    out.append("        return None")
    if any(f.word for f in enc) or base[1]:
        out.append(f"    return bytearray((w1 | int.from_bytes(w0.to_bytes({length}, 'little'), 'big'))"
                   f".to_bytes({length}, 'big'))")
    else:
        out.append(f"    return bytearray(w0.to_bytes({length}, 'little'))")
    return "\n".join(out)


_CONVERSIONS = (IdentityConversion, LinearConversion, LinearIntegerConversion, NamedSignalConversion)


def _profile2(data_ids: tuple[int, ...] | None) -> Profile2 | None:
    """The prepared E2E of a Data ID list as the contract checks it (16 bytes), else None
    (the codec then uses the plain functions, whatever they make of it)."""
    if data_ids is None or len(data_ids) != COUNTER_MODULO:
        return None
    if not all(type(d) is int and 0 <= d <= 255 for d in data_ids):
        return None
    return Profile2(data_ids)
_COMPILED: dict[tuple, tuple | None] = {}   # generated functions by (source, constants)
_UNSEEN = object()


_BUILT: "weakref.WeakKeyDictionary[Contract, dict]" = weakref.WeakKeyDictionary()   # per contract: name -> (spec, codec)


def _fast_codecs(contract: Contract, fast: bool) -> dict[str, FastMessageCodec]:
    """The fast codecs of the contract's messages (built once per contract and message)."""
    if not fast:
        return {}
    cache = _BUILT.get(contract)
    if cache is None:
        cache = _BUILT[contract] = {}
    out = {}
    for name, spec in contract.by_name.items():
        built = cache.get(name)
        if built is None or built[0] is not spec:
            built = cache[name] = (spec, FastMessageCodec.build(spec))
        if built[1] is not None:
            out[name] = built[1]
    return out


class FrameEncoder:
    """Encodes physical values to protected frames; keeps one alive counter per message.

    ``fast`` (default) packs the signals with :class:`FastMessageCodec` where it covers the
    message; ``fast=False`` always goes through cantools (the reference; same frames)."""

    def __init__(self, contract: Contract | None = None, fast: bool = True) -> None:
        self.contract = contract or load_contract()
        self._counters: dict[str, int] = {}
        self.fast = fast
        self._fast = _fast_codecs(self.contract, fast)

    def encode(self, name: str, values: Mapping[str, float], timestamp: float = 0.0,
               counter: int | None = None) -> can.Message:
        """Frame for ``name`` with ``values`` (physical units). Missing signals are 0,
        values beyond the DBC range saturate at its limit. ``counter`` overrides the
        alive counter (for fault injection); otherwise it advances by one per call."""
        spec = self.contract.by_name.get(name)
        if spec is None:
            spec = self.contract[name]   # raises the clear KeyError
        fc = self._fast.get(name)
        if fc is not None and fc.spec is not spec:
            fc = None
        payload = fc.encode(values) if fc is not None and fc.encode is not None else None
        if payload is None:
            payload = self._encode_reference(spec, values)
        if spec.data_ids is not None:
            if counter is None:
                counter = self._counters.get(name, -1) + 1
            counter %= COUNTER_MODULO
            self._counters[name] = counter
            e2e = fc.e2e if fc is not None else None
            if e2e is not None:
                e2e.protect(payload, counter)
            else:
                protect(payload, counter, spec.data_ids)
        return can.Message(arbitration_id=spec.frame_id, data=payload, is_extended_id=False,
                           timestamp=timestamp, dlc=len(payload))

    @staticmethod
    def _encode_reference(spec: MessageSpec, values: Mapping[str, float]) -> bytearray:
        data: dict[str, float] = {"CRC": 0, "Counter": 0} if spec.data_ids is not None else {}
        for sname, lo, hi in spec.ranges:
            v = float(values.get(sname, 0.0))
            if not (lo <= v <= hi):  # saturate like a sensor; NaN becomes 0
                v = 0.0 if v != v else (hi if v > hi else lo)
            data[sname] = v
        return bytearray(spec.cantools_message.encode(data, scaling=True, padding=False, strict=False))


class FrameDecoder:
    """Decodes received frames and checks them: ID, DLC, E2E CRC and counter, range.

    ``consumed`` names the messages this node consumes; others in the DBC come back
    as NOT_CONSUMED with their signals decoded (diagnostic tools pass ``None`` to
    consume all). Counter continuity is tracked per message: a repeat is an error;
    a jump of up to ``max_counter_jump`` lost frames is accepted (the data is fresh
    and its CRC good) and reported in ``counter_jump``; a larger one is COUNTER_JUMP.

    ``fast`` (default) unpacks the signals with :class:`FastMessageCodec` where it covers
    the message; ``fast=False`` always goes through cantools (the reference; the same
    frames, statuses and details).
    """

    def __init__(self, contract: Contract | None = None, consumed: Iterable[str] | None = None,
                 max_counter_jump: int = 2, fast: bool = True) -> None:
        self.contract = contract or load_contract()
        self.consumed = set(consumed) if consumed is not None else set(self.contract.by_name)
        for n in self.consumed:
            self.contract[n]  # raises a clear KeyError for a misspelt name
        self.max_counter_jump = max_counter_jump
        self._last_counter: dict[int, int] = {}
        self.fast = fast
        self._fast = {c.spec.frame_id: c for c in _fast_codecs(self.contract, fast).values()}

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
            return DecodedFrame(_WRONG_DLC, fid if isinstance(fid, int) else -1,
                                float(getattr(msg, "timestamp", 0.0) or 0.0),
                                detail=f"undecodable frame: {type(exc).__name__}: {exc}")

    def _decode(self, msg: can.Message) -> DecodedFrame:
        fid = int(msg.arbitration_id)
        ts = float(msg.timestamp or 0.0)
        if msg.is_error_frame or (msg.is_extended_id and fid & CAN_ERR_FLAG):
            return DecodedFrame(_ERROR_FRAME, fid, ts, detail=f"error frame, class 0x{fid:08X}")
        if msg.is_extended_id:
            return DecodedFrame(_EXTENDED_ID, fid, ts, detail=f"29-bit ID 0x{fid:08X} on an 11-bit network")
        spec = self.contract.by_id.get(fid)
        if spec is None:
            return DecodedFrame(_UNKNOWN_ID, fid, ts, detail=f"ID 0x{fid:03X} not in the DBC")
        name = spec.name
        if msg.is_remote_frame:
            return DecodedFrame(_REMOTE_FRAME, fid, ts, name, detail=f"remote frame for {name}")
        data = bytes(msg.data)
        length = spec.length
        if len(data) != length or msg.dlc != length:
            return DecodedFrame(_WRONG_DLC, fid, ts, name,
                                detail=f"{name}: DLC {msg.dlc} with {len(data)} bytes, expected {length}")
        fc = self._fast.get(fid)
        if fc is None or fc.spec is not spec:
            fc = None
            signals = spec.cantools_message.decode(data, decode_choices=False, scaling=True)
        counter = None
        jump = 0
        status = _OK
        detail = ""
        ids = spec.data_ids
        if ids is not None:
            counter = data[1] & 0x0F
            e2e = fc.e2e if fc is not None else None
            if not (e2e.ok(data) if e2e is not None else crc_ok(data, ids)):
                return DecodedFrame(_CRC_ERROR, fid, ts, name, signals if fc is None else fc.decode_raw(data),
                                    counter, detail=f"{name}: CRC 0x{data[0]:02X} does not match")
            last = self._last_counter
            prev = last.get(fid)
            last[fid] = counter
            if prev is not None:
                d = counter_delta(prev, counter)
                if d == 0:
                    status, detail = _COUNTER_REPEATED, f"{name}: counter {counter} repeated"
                elif d > 1:
                    jump = frames_lost(d)     # this receiver keeps no count of its rejects
                    if jump > self.max_counter_jump:
                        status = _COUNTER_JUMP
                        detail = f"{name}: counter jumped {prev} -> {counter} ({jump} frames lost)"
        if fc is not None:  # decoded once, with the range check in the same pass
            if status is _OK:
                values, bad = fc.decode_checked(data)
                if bad is not None:
                    sname, v = bad
                    lo, hi = next((lo, hi) for n, lo, hi in spec.ranges if n == sname)
                    status = _OUT_OF_RANGE
                    detail = f"{name}.{sname} = {v:g} outside [{lo:g}, {hi:g}]"
            else:
                values = fc.decode_float(data)
        else:
            if status is _OK:
                for sname, lo, hi in spec.ranges:
                    v = signals[sname]
                    if not (lo - 1e-9 <= v <= hi + 1e-9):
                        status = _OUT_OF_RANGE
                        detail = f"{name}.{sname} = {v:g} outside [{lo:g}, {hi:g}]"
                        break
            values = {k: float(v) for k, v in signals.items()}
        if status is _OK and name not in self.consumed:
            status, detail = _NOT_CONSUMED, f"{name} is not consumed by this node"
        return DecodedFrame(status, fid, ts, name, values, counter, jump, detail)


# enum members as module constants: an attribute lookup on an Enum class is slow
(_OK, _UNKNOWN_ID, _NOT_CONSUMED, _EXTENDED_ID, _REMOTE_FRAME, _ERROR_FRAME, _WRONG_DLC, _CRC_ERROR,
 _COUNTER_REPEATED, _COUNTER_JUMP, _OUT_OF_RANGE) = (
    DecodeStatus.OK, DecodeStatus.UNKNOWN_ID, DecodeStatus.NOT_CONSUMED, DecodeStatus.EXTENDED_ID,
    DecodeStatus.REMOTE_FRAME, DecodeStatus.ERROR_FRAME, DecodeStatus.WRONG_DLC, DecodeStatus.CRC_ERROR,
    DecodeStatus.COUNTER_REPEATED, DecodeStatus.COUNTER_JUMP, DecodeStatus.OUT_OF_RANGE)
