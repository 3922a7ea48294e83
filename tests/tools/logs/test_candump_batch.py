"""The numpy candump parser and vectorised decoder against python-can and cantools."""
from __future__ import annotations

import gzip
import math
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings, strategies as st

import tools.logs.candump as fd
from dbc import DBC_PATH
from dbc.batch import BatchDecoder, crc8_batch, profile2_crc_batch
from dbc.codec import Contract, load_contract
from tools.logs.candump import iter_candump_chunks, parse_candump_bytes
from tools.logs.logio import (FLAG_BRS, FLAG_ERR, FLAG_EXT, FLAG_FD, FLAG_RTR, FLAG_TX, FrameArrays,
                         parse_candump_line, read_log, write_candump)
from tools.logs.logsynth import synth_messages

DATA = Path(__file__).resolve().parents[2] / "data"
TEST_DBC = DATA / "test_endianness.dbc"


# --------------------------------------------------------------------------- CRC

def test_crc_table_matches_cantools():
    rng = np.random.default_rng(1)
    data = rng.integers(0, 256, (3000, 8), dtype=np.uint8)
    ids = tuple(int(x) for x in rng.integers(0, 256, 16))
    got = profile2_crc_batch(data, ids)
    for row, c in zip(data, got):
        assert c == compute_profile2_crc(bytes(row), ids[row[1] & 0xF])
    # the CRC-8/AUTOSAR check value
    assert crc8_batch(np.frombuffer(b"123456789", np.uint8)[None, :])[0] == 0xDF


# --------------------------------------------------------------------------- line forms

LINES = [
    (b"(1700000000.123456) vcan0 123#DEADBEEF", (1700000000123456000, 0x123, 4, b"\xde\xad\xbe\xef", 0)),
    (b"(1700000000.123456) vcan0 123#DEADBEEF R", (1700000000123456000, 0x123, 4, b"\xde\xad\xbe\xef", 0)),
    (b"(1700000000.123456) vcan0 123#deadbeef T", (1700000000123456000, 0x123, 4, b"\xde\xad\xbe\xef", FLAG_TX)),
    (b"(1700000000.123456789) can1 12345678#00", (1700000000123456789, 0x12345678, 1, b"\0", FLAG_EXT)),
    (b"(0.000001) vcan0 7FF#", (1000, 0x7FF, 0, b"", 0)),
    (b"(1700000000.123456) vcan0 123#R", (1700000000123456000, 0x123, 0, b"", FLAG_RTR)),
    (b"(1700000000.123456) vcan0 123#R8", (1700000000123456000, 0x123, 8, b"", FLAG_RTR)),
    (b"(1700000000.123456) vcan0 123##1DEADBEEF", (1700000000123456000, 0x123, 4, b"\xde\xad\xbe\xef", FLAG_FD | FLAG_BRS)),
    (b"(1700000000.123456) vcan0 123#1122334455667788_9", (1700000000123456000, 0x123, 8, bytes.fromhex("1122334455667788"), 0)),
    (b"(1700000000.123456) vcan0 20000080#0000000000000000", (1700000000123456000, 0x80, 8, bytes(8), FLAG_EXT | FLAG_ERR)),
    (b"(1700000000.123456) vcan0 20000040#0000000000000000 R", (1700000000123456000, 0x40, 8, bytes(8), FLAG_EXT | FLAG_ERR)),
]
BAD = [b"garbage", b"(1700000000.1) vcan0 800#00", b"(1700000000.1) vcan0 12G#00", b"(17000.1) vcan0 123#ABC",
       b"(1700000000.1) vcan0 123#001122334455667788", b"(1700000000.1 vcan0 123#00", b"(1.0) vcan0 123#00 X"]


@pytest.mark.parametrize("line,expect", LINES)
def test_line_forms(line, expect):
    ts, cid, ln, payload, flags, _ = parse_candump_line(line)
    assert (ts, cid, ln, payload, flags) == expect
    # the numpy parser (fast path: the line repeated; fallback: once) agrees
    for reps in (1, 40):
        ch = parse_candump_bytes(b"\n".join([line] * reps) + b"\n")
        f = ch.frames
        assert len(f) == reps and ch.n_unparsed == 0
        assert (int(f.ts_ns[0]), int(f.can_id[0]), int(f.dlc[0]), int(f.flags[0])) == (ts, cid, ln, flags)
        assert bytes(f.data[0, :len(payload[:8])]) == payload[:8]


@pytest.mark.parametrize("line", BAD)
def test_bad_lines_are_reported_with_line_numbers(line):
    good = b"(1700000000.000000) vcan0 100#00\n"
    buf = good * 20 + line + b"\n" + good * 20
    ch = parse_candump_bytes(buf)
    assert len(ch.frames) == 40
    assert ch.n_unparsed == 1 and ch.unparsed[0].line == 21 and ch.unparsed[0].reason


def test_bad_lines_of_the_same_length_as_good_ones():
    good = b"(1700000000.000000) vcan0 100#0011\n"
    bad = b"(1700000000.000000) vcan0 100#00G1\n"       # same length, not hex
    bad2 = b"(17000000x0.000000) vcan0 100#0011\n"      # same length, not a number
    ch = parse_candump_bytes(good * 30 + bad + good * 30 + bad2 + b"\r\n\n" + good)
    assert len(ch.frames) == 61
    assert [u.line for u in ch.unparsed] == [31, 62]
    assert ch.frames.line[-1] == 65   # line 63 is a lone CR, 64 empty


def test_python_can_written_log_matches_logreader(tmp_path):
    """A python-can .log (with R/T) read by us and by LogReader: same frames."""
    msgs = synth_messages(1.0)
    msgs[5].is_rx = False
    msgs.append(can.Message(timestamp=msgs[-1].timestamp + 0.001, arbitration_id=0x1ABCDEF0,
                            is_extended_id=True, data=b"\x01\x02"))
    msgs.append(can.Message(timestamp=msgs[-1].timestamp + 0.001, arbitration_id=0x321,
                            is_remote_frame=True, dlc=4))
    p = tmp_path / "pc.log"
    with can.Logger(str(p)) as lg:
        for m in msgs:
            lg.on_message_received(m)
    ours, summary = read_log(p)
    theirs = list(can.LogReader(str(p)))
    assert summary.n_unparsed == 0 and len(ours) == len(theirs)
    for i, m in enumerate(theirs):
        assert int(ours.ts_ns[i]) == round(m.timestamp * 1e6) * 1000
        assert int(ours.can_id[i]) == m.arbitration_id
        assert bool(ours.flags[i] & FLAG_EXT) == m.is_extended_id
        assert bool(ours.flags[i] & FLAG_RTR) == m.is_remote_frame
        assert bool(ours.flags[i] & FLAG_TX) == (not m.is_rx)
        assert int(ours.dlc[i]) == m.dlc
        assert bytes(ours.data[i, :len(m.data)]) == bytes(m.data)


def test_write_candump_is_can_utils_format_and_round_trips(tmp_path):
    msgs = synth_messages(0.5)
    msgs.append(can.Message(timestamp=msgs[-1].timestamp, is_error_frame=True, arbitration_id=0x4,
                            data=bytes([0, 4, 0, 0, 0, 0, 0, 0])))
    p = tmp_path / "w.log"
    write_candump(p, msgs)
    first = p.read_text().splitlines()[0]
    assert first == f"(1700000000.000000) vcan0 080#{bytes(msgs[0].data).hex().upper()}"
    f, s = read_log(p)
    assert len(f) == len(msgs) and s.n_unparsed == 0
    assert f.flags[-1] & FLAG_ERR and f.can_id[-1] == 0x4
    for i, m in enumerate(msgs[:-1]):
        assert int(f.can_id[i]) == m.arbitration_id and bytes(f.data[i]) == bytes(m.data)
    # python-can reads it too
    assert sum(1 for _ in can.LogReader(str(p))) == len(msgs)
    # round trip through FrameArrays.to_messages
    p2 = tmp_path / "w2.log"
    write_candump(p2, f)
    assert p2.read_text() == p.read_text()


def test_chunks_and_gzip_give_the_same_arrays(tmp_path):
    msgs = synth_messages(3.0)
    p = tmp_path / "c.log"
    write_candump(p, msgs)
    txt = p.read_bytes()
    lines = txt.split(b"\n")
    lines.insert(500, b"this line is garbage")
    lines.insert(1500, b"(1700000000.5) vcan0 20000004#0004000000000000")
    txt = b"\n".join(lines)
    p.write_bytes(txt)
    gz = tmp_path / "c.log.gz"
    gz.write_bytes(gzip.compress(txt))
    one = parse_candump_bytes(txt)
    for path, cb in ((p, 4096), (p, 1 << 22), (gz, 7777)):
        parts = list(iter_candump_chunks(path, chunk_bytes=cb))
        fa = FrameArrays.concat([c.frames for c in parts])
        assert sum(c.n_unparsed for c in parts) == 1 == one.n_unparsed
        assert [u.line for c in parts for u in c.unparsed] == [501]
        for k in ("ts_ns", "can_id", "dlc", "data", "flags", "line"):
            assert np.array_equal(getattr(fa, k), getattr(one.frames, k)), k


def test_fallback_and_fast_path_agree(monkeypatch):
    msgs = synth_messages(0.5)
    import io
    buf = io.StringIO()
    from tools.logs.logio import format_candump_line
    text = "".join(format_candump_line(m) for m in msgs).encode()
    fast = parse_candump_bytes(text).frames
    monkeypatch.setattr(fd, "MIN_GROUP", 10 ** 9)
    slow = parse_candump_bytes(text).frames
    for k in ("ts_ns", "can_id", "dlc", "data", "flags", "line", "channel"):
        assert np.array_equal(getattr(fast, k), getattr(slow, k)), k


# --------------------------------------------------------------------------- decoding vs cantools

def _assert_decoder_equals_cantools(db, frames: FrameArrays):
    dec = BatchDecoder(Contract(db, require_cycle_times=False))
    out = dec.decode(frames)
    checked = 0
    for m in db.messages:
        block = out[m.name]
        for j, r in enumerate(block.rows.tolist()):
            payload = bytes(frames.data[r, :m.length])
            ref = m.decode(payload, decode_choices=False, scaling=True)
            for name, v in ref.items():
                got = block.signals[name][j]
                if isinstance(v, float) and math.isnan(v):
                    assert math.isnan(got), (m.name, name)
                else:
                    assert got == v, (m.name, name, r, got, v)
                    assert isinstance(v, float) or float(got).is_integer()
                checked += 1
    return checked


def test_decoder_equals_cantools_on_trike_log(tmp_path):
    msgs = synth_messages(2.0)
    p = tmp_path / "t.log"
    write_candump(p, msgs)
    frames, _ = read_log(p)
    db = cantools.database.load_file(str(DBC_PATH))
    n = _assert_decoder_equals_cantools(db, frames)
    assert n > 40 * 200


def _random_frames(db, n_per_msg: int, seed: int):
    rng = np.random.default_rng(seed)
    msgs = []
    t = 1_700_000_000.0
    for k in range(n_per_msg):
        for m in db.messages:
            data = rng.integers(0, 256, m.length, dtype=np.uint8).tobytes()
            if k < 8:   # extremes: all zeros, all ones, sign bits
                data = bytes([[0x00, 0xFF, 0x80, 0x7F][k % 4]]) * m.length
            t += 0.0001
            msgs.append(can.Message(timestamp=round(t, 6), arbitration_id=m.frame_id,
                                    is_extended_id=m.is_extended_frame, data=data))
    return msgs


def test_decoder_equals_cantools_big_endian_signed_float_test_dbc(tmp_path):
    db = cantools.database.load_file(str(TEST_DBC))
    msgs = _random_frames(db, 400, seed=7)
    p = tmp_path / "e.log"
    write_candump(p, msgs)
    frames, s = read_log(p)
    assert s.n_unparsed == 0 and len(frames) == len(msgs)
    n = _assert_decoder_equals_cantools(db, frames)
    assert n == 400 * sum(len(m.signals) for m in db.messages)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(list(range(6))), st.binary(min_size=8, max_size=8))
def test_decoder_equals_cantools_hypothesis(k, payload):
    db = _TEST_DB
    m = db.messages[k]
    data = np.frombuffer(payload.ljust(8, b"\0"), np.uint8).copy()
    data[m.length:] = 0
    md = BatchDecoder(Contract(db, require_cycle_times=False)).messages[m.name]
    got = md.decode_data(data[None, :])
    ref = m.decode(payload[:m.length], decode_choices=False, scaling=True)
    for name, v in ref.items():
        g = got[name][0]
        assert (math.isnan(v) and math.isnan(g)) if isinstance(v, float) and math.isnan(v) else g == v


_TEST_DB = cantools.database.load_file(str(TEST_DBC))


def test_wrong_dlc_frames_are_not_decoded():
    db = cantools.database.load_file(str(DBC_PATH))
    c = load_contract()
    text = b"(1.000000) vcan0 110#0011223344\n(1.010000) vcan0 110#0011223344556677\n"
    f = parse_candump_bytes(text).frames
    out = BatchDecoder(Contract(db, require_cycle_times=False)).decode(f)
    assert out["Imu"].rows.tolist() == [1]


# --------------------------------------------------------------------------- the numpy parser is the per-line one

def _reference(text: bytes):
    """Frames and unparsed line numbers as the per-line parser reads ``text`` (LF lines, CR stripped)."""
    frames, bad = [], []
    for no, raw in enumerate(text.split(b"\n")[:-1] if text.endswith(b"\n") else text.split(b"\n"), 1):
        if not raw.strip():
            continue
        try:
            ts, cid, ln, payload, fl, ch = parse_candump_line(raw)
        except ValueError:
            bad.append(no)
            continue
        frames.append((no, ts, cid, ln, payload[:8].ljust(8, b"\0"), fl, ch))
    return frames, bad


def _parsed(text: bytes):
    ch = parse_candump_bytes(text)
    f = ch.frames
    got = [(int(f.line[i]), int(f.ts_ns[i]), int(f.can_id[i]), int(f.dlc[i]), bytes(f.data[i, :8]), int(f.flags[i]),
            f.channels[int(f.channel[i])]) for i in range(len(f))]
    return got, [u.line for u in ch.unparsed]


MUTANTS = b" \n\r\tG0aF#.()xR"


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 39), st.integers(0, 45), st.sampled_from(list(MUTANTS))), max_size=4),
       st.booleans())
def test_numpy_parser_equals_the_per_line_parser_on_damaged_lines(damage, two_ids):
    """Lines of one length (the uniform fast path) with a few bytes replaced -- blanks in the
    interface name, LFs and CRs inside a line, bad digits -- parse exactly as line by line."""
    lines = [bytearray(b"(1700000000.%06d) vcan0 %03X#%016X" % (i * 1000, 0x100 + (i % 3 if two_ids else 0),
                                                              i * 0x0101010101)) for i in range(40)]
    for line, col, byte in damage:
        lines[line][col] = byte
    text = b"\n".join(bytes(x) for x in lines) + b"\n"
    assert _parsed(text) == _reference(text)


def test_times_beyond_int64_nanoseconds_are_reported_not_wrapped():
    line = b"(9999999999.000000) vcan0 123#00"
    for reps in (1, 40):
        ch = parse_candump_bytes(b"\n".join([line] * reps) + b"\n")
        assert len(ch.frames) == 0 and ch.n_unparsed == reps and "2262" in ch.unparsed[0].reason
    ok = b"(9223372035.999999) vcan0 123#00"
    assert int(parse_candump_bytes(b"\n".join([ok] * 40) + b"\n").frames.ts_ns[0]) == 9223372035999999000
