"""Encode/decode round trip, E2E error detection, and malformed input never raising."""
import can
import pytest
from hypothesis import given, settings, strategies as st

from dbc.codec import E2E_SIGNALS, DecodeStatus, FrameDecoder, FrameEncoder, load_contract
from dbc.e2e import E2EReceiver, E2EState, profile2_crc
from cantools.autosar.end_to_end import compute_profile2_crc

C = load_contract()
PROTECTED = [n for n, s in C.by_name.items() if s.protected]


def _value_strategy(sig):
    return st.floats(min_value=sig.minimum, max_value=sig.maximum, allow_nan=False)


@st.composite
def message_values(draw):
    name = draw(st.sampled_from(sorted(C.by_name)))
    m = C[name].cantools_message
    vals = {s.name: draw(_value_strategy(s)) for s in m.signals if s.name not in E2E_SIGNALS}
    return name, vals


@settings(max_examples=400, deadline=None)
@given(message_values())
def test_round_trip_within_half_a_step(nv):
    name, vals = nv
    msg = FrameEncoder(C).encode(name, vals, timestamp=1.5)
    res = FrameDecoder(C).decode(msg)
    assert res.ok, res.detail
    assert res.name == name and res.timestamp == 1.5
    for s in C[name].cantools_message.signals:
        if s.name in E2E_SIGNALS:
            continue
        assert abs(res.signals[s.name] - vals[s.name]) <= s.scale / 2 + 1e-9, s.name


def test_values_beyond_range_saturate():
    enc, dec = FrameEncoder(C), FrameDecoder(C)
    r = dec.decode(enc.encode("BrakeCmd", {"PressureDemandLeft": 1e6, "PressureDemandRight": -5}))
    assert r.ok and r.signals["PressureDemandLeft"] == 200 and r.signals["PressureDemandRight"] == 0


@settings(max_examples=2000, deadline=None)
@given(st.binary(min_size=8, max_size=8), st.sampled_from(PROTECTED))
def test_fast_crc_equals_cantools_reference(payload, name):
    from dbc.e2e import profile2_crc_reference
    ids = C[name].data_ids
    assert profile2_crc(payload, ids) == profile2_crc_reference(payload, ids)


def test_crc_is_cantools_profile2():
    # facts.md: compute_profile2_crc(bytes(8), 0) == 0x21 (measured)
    assert compute_profile2_crc(bytes(8), 0) == 0x21
    msg = FrameEncoder(C).encode("Imu", {"YawRate": 0.3})
    spec = C["Imu"]
    data = bytes(msg.data)
    assert data[0] == compute_profile2_crc(data, spec.data_ids[data[1] & 0xF])
    assert data[0] == profile2_crc(data, spec.data_ids)


@pytest.mark.parametrize("name", PROTECTED)
def test_every_single_bit_flip_is_detected(name):
    msg = FrameEncoder(C).encode(name, {})
    for byte in range(8):
        for bit in range(8):
            bad = bytearray(msg.data)
            bad[byte] ^= 1 << bit
            res = FrameDecoder(C).decode(can.Message(arbitration_id=msg.arbitration_id, data=bad,
                                                     is_extended_id=False))
            assert res.status is DecodeStatus.CRC_ERROR, (name, byte, bit)


def test_frame_under_another_messages_id_is_rejected():
    # same payload, valid CRC for Imu, sent under the Steering ID: different Data IDs
    msg = FrameEncoder(C).encode("Imu", {})
    res = FrameDecoder(C).decode(can.Message(arbitration_id=0x100, data=msg.data, is_extended_id=False))
    assert res.status is DecodeStatus.CRC_ERROR


def test_counter_wraps_repeats_and_jumps():
    enc, dec = FrameEncoder(C), FrameDecoder(C, max_counter_jump=2)
    counters = []
    for _ in range(40):  # wrap-around 15 -> 0 is valid
        r = dec.decode(enc.encode("Steering", {}))
        assert r.ok, r.detail
        counters.append(r.counter)
    assert counters[:17] == list(range(16)) + [0]
    last = enc.encode("Steering", {})
    assert dec.decode(last).ok
    rep = dec.decode(last)
    assert rep.status is DecodeStatus.COUNTER_REPEATED
    c = last.data[1] & 0xF
    small = dec.decode(enc.encode("Steering", {}, counter=c + 3))  # 2 frames lost: tolerated
    assert small.ok and small.counter_jump == 2
    big = dec.decode(enc.encode("Steering", {}, counter=c + 3 + 6))  # 5 lost
    assert big.status is DecodeStatus.COUNTER_JUMP and big.counter_jump == 5 and "5 frames lost" in big.detail


def test_malformed_frames_are_reported_not_raised():
    dec = FrameDecoder(C, consumed={"Imu"})
    good = FrameEncoder(C).encode("Imu", {})
    cases = {
        DecodeStatus.UNKNOWN_ID: can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False),
        DecodeStatus.WRONG_DLC: can.Message(arbitration_id=0x110, data=bytes(good.data[:5]), is_extended_id=False),
        DecodeStatus.REMOTE_FRAME: can.Message(arbitration_id=0x110, is_remote_frame=True, dlc=8, is_extended_id=False),
        DecodeStatus.ERROR_FRAME: can.Message(arbitration_id=0x20000040, is_error_frame=True, data=bytes(8)),
        DecodeStatus.EXTENDED_ID: can.Message(arbitration_id=0x110, data=bytes(good.data), is_extended_id=True),
        DecodeStatus.NOT_CONSUMED: FrameEncoder(C).encode("Steering", {}),
    }
    for status, msg in cases.items():
        assert dec.decode(msg).status is status, status
    long = can.Message(arbitration_id=0x110, data=bytes(good.data), is_extended_id=False)
    long.data = bytearray(bytes(good.data) + b"\x00\x00")  # 10 bytes: impossible on classic CAN
    assert dec.decode(long).status is DecodeStatus.WRONG_DLC
    # an error frame whose ID looks like an extended data frame (python-can's reader quirk)
    assert dec.decode(can.Message(arbitration_id=0x20000040, data=bytes(8), is_extended_id=True)).status \
        is DecodeStatus.ERROR_FRAME


def test_out_of_range_raw_value_is_reported():
    enc = FrameEncoder(C)
    msg = enc.encode("Steering", {"SteerAngle": 0.0})
    data = bytearray(msg.data)
    data[2:4] = (20000).to_bytes(2, "little", signed=True)  # 2.0 rad, beyond the DBC's 1.0
    from dbc.e2e import protect
    protect(data, data[1] & 0xF, C["Steering"].data_ids)
    res = FrameDecoder(C).decode(can.Message(arbitration_id=0x100, data=data, is_extended_id=False))
    assert res.status is DecodeStatus.OUT_OF_RANGE and "SteerAngle" in res.detail


@settings(max_examples=500, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8), st.booleans(), st.booleans(), st.booleans())
def test_decode_never_raises(fid, data, ext, remote, err):
    msg = can.Message(arbitration_id=fid, data=data, is_extended_id=ext, is_remote_frame=remote,
                      is_error_frame=err, dlc=len(data))
    res = FrameDecoder(C).decode(msg)
    assert isinstance(res.status, DecodeStatus)
    if res.ok:
        assert not ext and not remote and not err and len(data) == 8


def test_e2e_receiver_state_machine():
    rx = E2EReceiver(cycle_time=0.01, n_valid=3, m_invalid=3, timeout_cycles=3)
    assert rx.check(0.0) is E2EState.NODATA
    for k in range(2):
        rx.on_frame(True, 0.01 * k)
    assert rx.state is E2EState.INIT and not rx.valid
    rx.on_frame(True, 0.02)
    assert rx.valid
    rx.on_frame(False, 0.03)
    rx.on_frame(False, 0.04)
    assert rx.valid  # tally 2 < 3
    rx.on_frame(False, 0.05)
    assert rx.state is E2EState.INVALID
    for k in range(3):
        rx.on_frame(True, 0.06 + 0.01 * k)
    assert rx.valid
    assert rx.check(0.08 + 0.03) is E2EState.VALID     # exactly 3 cycles: still alive
    assert rx.check(0.08 + 0.031) is E2EState.TIMEOUT
    rx.on_frame(True, 0.2)
    assert rx.state is E2EState.INIT


def test_every_error_of_up_to_three_bits_touching_the_counter_is_detected():
    """The Data ID lists are chosen so that a corrupted alive counter, which also selects
    another Data ID, never cancels out in the CRC: all 1-3 bit errors in bytes 1..7
    that flip a counter bit are detected, for every message and every counter value.
    (Errors that leave the counter alone are covered by the CRC's Hamming distance 4.)"""
    import itertools

    patterns = [bits for n in (1, 2, 3) for bits in itertools.combinations(range(8, 64), n)
                if any(8 <= b < 12 for b in bits)]
    for name in PROTECTED:
        ids = C[name].data_ids
        for counter in range(16):
            base = bytearray(FrameEncoder(C).encode(name, {}, counter=counter).data)
            for bits in patterns:
                d = bytearray(base)
                for b in bits:
                    d[b // 8] ^= 1 << (b % 8)
                assert d[0] != profile2_crc(d, ids), (name, counter, bits)
