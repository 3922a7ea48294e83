"""SecOC (dbc/secoc.py): the authenticator against cantools, freshness rules, keys."""
import os
import stat

import pytest
from hypothesis import given, settings, strategies as st

from dbc.codec import FrameEncoder, load_contract
from dbc.secoc import (CommandSigner, CommandVerifier, Key, SecOcKeyError, SecuredMessage, Verdict,
                       freshness_value, write_new_key)

C = load_contract()
KEY = Key(bytes(range(16)))      # a fixed key for these tests only
OTHER = Key(bytes(range(1, 17)))


def pair(key=KEY, window=16):
    unit, rcu = CommandVerifier(key, C, trip=7, window=window), CommandSigner(key, C)
    assert rcu.on_sync(bytes(unit.new_epoch())) is Verdict.OK
    return unit, rcu


def cmd(rcu, left=10.0, right=0.0, echo=0):
    m = FrameEncoder(C).encode("BrakeCmd", {"PressureDemandLeft": left, "PressureDemandRight": right,
                                            "SyncEcho": echo})
    return bytes(rcu.sign(m.data))


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["BrakeCmd", "SecOcSync"]), st.binary(min_size=8, max_size=8),
       st.integers(0, (1 << 48) - 1))
def test_aligned_path_is_cantools_apply_and_verify_authenticator(name, payload, fv):
    sm = SecuredMessage.of(C, name)
    fv &= (1 << sm.freshness_bits) - 1
    cmac = KEY.cmac()
    frame = sm.apply(cmac, payload, fv)
    assert frame == sm.apply_reference(cmac, payload, fv)
    assert sm.verify(cmac, bytes(frame), fv)
    import cantools
    assert cantools.autosar.verify_authenticator(bytes(frame), sm.dbmsg, cmac.authenticator_fn, fv)
    assert sm.tx_freshness(bytes(frame)) == fv & ((1 << sm.freshness_tx_bits) - 1)


def test_cmac_is_aes_cmac_rfc4493_example():
    # RFC 4493 example 2: K = 2b7e1516..., M = 6bc1bee2 2e409f96 e93d7e11 7393172a
    k = Key(bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c"))
    assert k.cmac().mac(bytes.fromhex("6bc1bee22e409f96e93d7e117393172a")).hex() == \
        "070a16b46b4d4144f79bdd9dd04a287c"


def test_authentic_frames_pass_once_and_a_replay_is_stale():
    unit, rcu = pair()
    frames = [cmd(rcu) for _ in range(5)]
    assert [unit.verify(f) for f in frames] == [Verdict.OK] * 5
    assert all(unit.verify(f) is Verdict.FRESHNESS for f in frames)   # every replay, any order


@pytest.mark.parametrize("byte", range(8))
def test_any_single_bit_flip_is_rejected(byte):
    for bit in range(8):
        unit, rcu = pair()
        f = bytearray(cmd(rcu, 55.0, 3.0))
        f[byte] ^= 1 << bit
        assert unit.verify(bytes(f)) in (Verdict.MAC, Verdict.FRESHNESS)


def test_wrong_key_and_forged_mac_fail_the_mac():
    unit, _ = pair()
    _, mallory = pair(OTHER)
    mallory.epoch = (unit.trip, unit.reset)     # knows the epoch from the bus, not the key
    assert unit.verify(cmd(mallory)) is Verdict.MAC


def test_frames_lost_within_the_window_are_tolerated_beyond_it_rejected():
    unit, rcu = pair(window=4)
    fs = [cmd(rcu) for _ in range(12)]
    assert unit.verify(fs[0]) is Verdict.OK
    assert unit.verify(fs[4]) is Verdict.OK        # 3 lost: advance of 4
    assert unit.verify(fs[9]) is Verdict.FRESHNESS  # advance of 5 > window
    assert unit.verify(fs[8]) is Verdict.OK


def test_the_previous_epoch_is_accepted_until_a_frame_of_the_new_one():
    unit, rcu = pair()
    old = [cmd(rcu) for _ in range(3)]
    assert unit.verify(old[0]) is Verdict.OK
    sync = bytes(unit.new_epoch())                  # the RCU has not seen it yet
    assert unit.verify(old[1]) is Verdict.OK
    assert rcu.on_sync(sync) is Verdict.OK
    assert unit.verify(cmd(rcu)) is Verdict.OK
    assert unit.verify(old[2]) is Verdict.MAC        # the new epoch has started: rebuilt into it, wrong MAC


def test_a_new_trip_makes_every_earlier_frame_stale():
    unit, rcu = pair()
    tape = [cmd(rcu) for _ in range(5)]
    unit.new_trip()
    rcu2 = CommandSigner(KEY, C)
    assert rcu2.on_sync(bytes(unit.new_epoch())) is Verdict.OK
    # the same (reset, message) counts as the tape, only the trip differs: the MAC tells
    assert all(unit.verify(f) is Verdict.MAC for f in tape)
    assert unit.verify(cmd(rcu2)) is Verdict.OK     # the rejected replays did not advance the freshness


def test_the_rcu_never_goes_back_to_an_older_epoch_and_rejects_a_tampered_sync():
    unit = CommandVerifier(KEY, C)
    rcu = CommandSigner(KEY, C)
    s0, s1 = bytes(unit.new_epoch()), bytes(unit.new_epoch())
    assert rcu.on_sync(s1) is Verdict.OK and rcu.on_sync(s0) is Verdict.FRESHNESS and rcu.epoch == (1, 1)
    assert rcu.on_sync(s1) is Verdict.REPEAT
    t = bytearray(unit.new_epoch())
    t[4] ^= 0x40
    assert rcu.on_sync(bytes(t)) is Verdict.MAC and rcu.epoch == (1, 1)


def test_the_rcu_stops_signing_when_an_epoch_is_used_up():
    _, rcu = pair()
    payload = FrameEncoder(C).encode("BrakeCmd", {}).data
    assert all(rcu.sign(payload) is not None for _ in range(256))
    assert rcu.sign(payload) is None


def test_no_key_applies_nothing():
    unit = CommandVerifier(None, C)
    _, rcu = pair()
    assert unit.new_epoch() is None and unit.verify(cmd(rcu)) is Verdict.NO_KEY


def test_keys_never_show_and_files_are_checked(tmp_path):
    p = write_new_key(tmp_path / "k")
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    k = Key.load(p)
    text = p.read_text().strip()
    assert len(text) == 32 and text not in repr(k) and text not in str(k) and repr(k) == "Key(<hidden>)"
    with pytest.raises(SecOcKeyError, match="already exists"):
        write_new_key(p)
    assert p.read_text().strip() == text          # not overwritten
    bad = tmp_path / "bad"
    bad.write_text("00" * 15 + "zz\n")
    with pytest.raises(SecOcKeyError) as e:
        Key.load(bad)
    assert "128-bit" in str(e.value) and "zz" not in str(e.value)
    with pytest.raises(SecOcKeyError, match="not found"):
        Key.load(tmp_path / "missing")
    with pytest.raises(SecOcKeyError, match="directory"):
        Key.load(tmp_path)
    with pytest.raises(SecOcKeyError, match="does not exist"):
        write_new_key(tmp_path / "no" / "such" / "k")


def test_freshness_value_layout():
    assert freshness_value(0xABCD, 0x123456, 0x78) == 0xABCD12345678
