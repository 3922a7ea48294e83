"""The generated shift-and-mask codec (dbc.codec.FastMessageCodec) against cantools, and the
fast FrameDecoder/FrameEncoder against the cantools reference path (``fast=False``)."""
from __future__ import annotations

import math
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings, strategies as st

from dbc.codec import (E2E_SIGNALS, FastMessageCodec, FrameDecoder, FrameEncoder, MessageSpec,
                       load_contract)

C = load_contract()
TEST_DBC = Path(__file__).resolve().parents[1] / "data" / "test_endianness.dbc"
INF = math.inf


def _specs_of(path: Path) -> dict[str, MessageSpec]:
    """MessageSpecs for a DBC without the trike attributes (cycle time, E2E), ranges as
    ``dbc.codec`` derives them."""
    db = cantools.database.load_file(str(path))
    out = {}
    for m in db.messages:
        ranges = tuple((s.name, -INF if s.minimum is None else float(s.minimum),
                        INF if s.maximum is None else float(s.maximum))
                       for s in m.signals if s.name not in E2E_SIGNALS)
        out[m.name] = MessageSpec(m.name, m.frame_id, m.length, 0.01, (), (), None, ranges, m)
    return out


TEST_SPECS = _specs_of(TEST_DBC)
ALL = [("trike", n, s) for n, s in C.by_name.items()] + [("test", n, s) for n, s in TEST_SPECS.items()]
FAST = {(k, n): FastMessageCodec.build(s) for k, n, s in ALL}


def _typed(d: dict) -> list:
    return [(k, type(v), v) for k, v in d.items()]


def test_coverage():
    # every trike message takes the fast path both ways; of the test DBC only the IEEE floats do not
    assert all(FAST["trike", n] is not None and FAST["trike", n].encode is not None for n in C.by_name)
    assert FAST["test", "Floats"] is None
    covered = {n for (k, n), fc in FAST.items() if k == "test" and fc is not None}
    assert covered == set(TEST_SPECS) - {"Floats"}
    # big-endian, odd lengths, 64-bit signed and unsigned, a short message, choices: all in there
    kinds = {(s.byte_order, s.is_signed) for n in covered for s in TEST_SPECS[n].cantools_message.signals}
    assert kinds == {("big_endian", True), ("big_endian", False), ("little_endian", True), ("little_endian", False)}


@st.composite
def payloads(draw):
    key, name, spec = draw(st.sampled_from([a for a in ALL if FAST[a[0], a[1]] is not None]))
    data = draw(st.binary(min_size=spec.length, max_size=spec.length))
    return FAST[key, name], spec, data


@settings(max_examples=2000, deadline=None)
@given(payloads())
def test_decode_equals_cantools(case):
    fc, spec, data = case
    ref = spec.cantools_message.decode(data, decode_choices=False, scaling=True)
    assert _typed(fc.decode_raw(data)) == _typed(ref)                      # keys, order, types, values
    as_float = {k: float(v) for k, v in ref.items()}
    assert _typed(fc.decode_float(data)) == _typed(as_float)
    values, bad = fc.decode_checked(data)
    assert _typed(values) == _typed(as_float)
    first_bad = next(((n, ref[n]) for n, lo, hi in spec.ranges if not lo - 1e-9 <= ref[n] <= hi + 1e-9), None)
    assert bad == first_bad and (bad is None or type(bad[1]) is type(first_bad[1]))


def _value(sig):
    lo = -1e6 if sig.minimum is None else float(sig.minimum)
    hi = 1e6 if sig.maximum is None else float(sig.maximum)
    span = max(hi - lo, 1.0)
    return st.one_of(
        st.floats(min_value=lo, max_value=hi, allow_nan=False),
        st.floats(min_value=lo - span, max_value=hi + span, allow_nan=False),   # saturates
        st.sampled_from([math.nan, math.inf, -math.inf, lo, hi, 0.0, -0.0]),
        st.integers(min_value=int(lo) - 3, max_value=int(hi) + 3),
        # exactly between two raw steps: cantools' round-half-even must be reproduced
        st.integers(-2 ** 20, 2 ** 20).map(lambda k: (k + 0.5) * sig.scale + sig.offset),
    )


@st.composite
def value_sets(draw):
    key, name, spec = draw(st.sampled_from([a for a in ALL if FAST[a[0], a[1]] is not None]))
    sigs = [s for s in spec.cantools_message.signals if s.name not in E2E_SIGNALS]
    present = draw(st.lists(st.sampled_from(sigs), unique_by=lambda s: s.name)) if sigs else []
    return FAST[key, name], spec, {s.name: draw(_value(s)) for s in present}


@settings(max_examples=2000, deadline=None)
@given(value_sets())
def test_encode_equals_cantools(case):
    fc, spec, values = case
    try:
        ref = FrameEncoder._encode_reference(spec, values)   # saturation + cantools encode
    except Exception as exc:
        ref = exc
    got = fc.encode(values)
    if isinstance(ref, Exception):
        assert got is None, (values, ref)       # the encoder then raises cantools' own error
    elif got is not None:                        # None is allowed: the encoder then asks cantools
        assert type(got) is bytearray and got == ref, (values, got.hex(), ref.hex())
    if spec.length == 8 and spec.name != "Full64":
        assert got is not None or isinstance(ref, Exception)


def _message_fields(m: can.Message) -> tuple:
    return (m.arbitration_id, bytes(m.data), type(m.data), m.dlc, m.timestamp, m.is_extended_id,
            m.is_remote_frame, m.is_error_frame, m.is_fd, m.is_rx, m.channel, m.bitrate_switch,
            m.error_state_indicator)


@settings(max_examples=500, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(sorted(C.by_name)),
                          st.dictionaries(st.sampled_from(sorted({s.name for m in C.db.messages for s in m.signals})),
                                          st.one_of(st.floats(-1e5, 1e5), st.sampled_from([math.nan, math.inf]))),
                          st.one_of(st.none(), st.integers(0, 40)), st.floats(0, 1e4)),
                min_size=1, max_size=20))
def test_frame_encoder_fast_equals_reference(calls):
    fast, ref = FrameEncoder(C), FrameEncoder(C, fast=False)
    for name, values, counter, ts in calls:
        a, b = fast.encode(name, values, timestamp=ts, counter=counter), ref.encode(name, values, timestamp=ts,
                                                                               counter=counter)
        assert _message_fields(a) == _message_fields(b)


def test_frame_encoder_errors_are_cantools_errors():
    # a DBC range beyond the field's width: the fast path declines, cantools raises its error
    spec = TEST_SPECS["Full64"]
    fc = FastMessageCodec.build(spec)
    assert fc.encode({"LeU64": 1e30}) is None   # saturates at 2**64, one more than 64 bits hold
    with pytest.raises(OverflowError):
        FrameEncoder._encode_reference(spec, {"LeU64": 1e30})
    for fast in (True, False):   # not a number: the reference's own error, whichever path
        with pytest.raises(ValueError, match="could not convert string to float"):
            FrameEncoder(C, fast=fast).encode("Imu", {"YawRate": "fast"})


def _decoded(r) -> tuple:
    return (r.status, r.frame_id, r.timestamp, r.name, _typed(r.signals), r.counter, r.counter_jump, r.detail)


_ENC = FrameEncoder(C, fast=False)


@st.composite
def frames(draw):
    enc = _ENC
    kind = draw(st.sampled_from(["valid", "valid", "random", "bitflip", "dlc"]))
    name = draw(st.sampled_from(sorted(C.by_name)))
    spec = C[name]
    if kind == "random":
        data = draw(st.binary(min_size=spec.length, max_size=spec.length))
        return can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False)
    sigs = [s for s in spec.cantools_message.signals if s.name not in E2E_SIGNALS]
    vals = {s.name: draw(st.floats(-1e4, 1e4)) for s in sigs}
    msg = enc.encode(name, vals, counter=draw(st.integers(0, 15)), timestamp=draw(st.floats(0, 100)))
    data = bytearray(msg.data)
    if kind == "bitflip":
        i = draw(st.integers(0, 8 * spec.length - 1))
        data[i // 8] ^= 1 << (i % 8)
    if kind == "dlc":
        data = data[:draw(st.integers(0, spec.length - 1))]
    return can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False, timestamp=msg.timestamp)


@settings(max_examples=500, deadline=None)
@given(st.lists(frames(), min_size=1, max_size=30), st.sampled_from([None, ("Imu", "Steering", "Sync")]),
       st.integers(0, 16))
def test_frame_decoder_fast_equals_reference(msgs, consumed, max_jump):
    fast = FrameDecoder(C, consumed=consumed, max_counter_jump=max_jump)
    ref = FrameDecoder(C, consumed=consumed, max_counter_jump=max_jump, fast=False)
    assert fast._fast and not ref._fast
    for m in msgs:
        assert _decoded(fast.decode(m)) == _decoded(ref.decode(m))


def test_out_of_range_detail_is_the_reference_detail():
    from dbc.e2e import protect
    data = bytearray(FrameEncoder(C).encode("Steering", {}).data)
    data[2:4] = (20000).to_bytes(2, "little", signed=True)
    protect(data, 3, C["Steering"].data_ids)
    msg = can.Message(arbitration_id=0x100, data=data, is_extended_id=False)
    a, b = FrameDecoder(C).decode(msg), FrameDecoder(C, fast=False).decode(msg)
    assert _decoded(a) == _decoded(b) and "SteerAngle = 2 outside [-1, 1]" in a.detail


def test_generated_code_is_checked_against_cantools(monkeypatch):
    # a wrong generator must not be used: build() refuses a codec that disagrees with cantools
    import dbc.codec as codec
    real = codec._gen_decode

    def wrong_scale(fname, fields, mode, ns, length):
        src = real(fname, fields, mode, ns, length)
        assert " * _s3 + _o3" in src    # YawRate
        return src.replace(" * _s3 + _o3", " * _s3 * 1.0001 + _o3")
    monkeypatch.setattr(codec, "_gen_decode", wrong_scale)
    assert FastMessageCodec.build(C["Imu"]) is None
