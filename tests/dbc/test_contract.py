"""The DBC itself: loads in cantools, is complete, and follows the contract's rules."""
import subprocess
import sys

import cantools
import pytest

from dbc import DBC_PATH
from dbc.codec import load_contract

REQUIRED = {  # ID -> (sender) from the foundation issue's table
    0x080: "PLANT", 0x0A0: "RCU", 0x0B0: "BRAKE", 0x100: "SAS", 0x110: "IMU",
    0x120: "WSS", 0x300: "RCU", 0x301: "RCU", 0x7F0: "PLANT",
}
CONSUMED_BY_RCU_OR_BRAKE = {"Sync", "BrakeStatus", "Steering", "Imu", "WheelSpeeds"}
SECURED = {"BrakeCmd": (4, 48, 8, 24), "SecOcSync": (2, 24, 24, 24)}   # SecOC instead of E2E (see the DBC)
CYCLE_MS = {"SecOcSync": 100}   # one SecOC epoch; every other message 10 ms


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC_PATH))


def test_required_messages_and_senders(db):
    for fid, sender in REQUIRED.items():
        m = db.get_message_by_frame_id(fid)
        assert m.senders == [sender], m.name
        assert not m.is_extended_frame


def test_every_message_has_cycle_sender_length_comments(db):
    for m in db.messages:
        assert m.cycle_time == CYCLE_MS.get(m.name, 10), m.name
        assert m.senders, m.name
        assert m.length == 8, m.name
        assert m.comment, m.name
        for s in m.signals:
            assert s.comment, f"{m.name}.{s.name} has no comment"


def test_bus_attributes(db):
    assert db.dbc.attributes["Baudrate"].value == 500000


def test_enumerations_have_value_tables(db):
    for msg, sig in [("RcuStatus", "RcuMode"), ("RcuStatus", "FilterState"),
                     ("RcuStatus", "ControlLaw"), ("Imu", "ImuStatus"), ("PlantTruthB", "RolledOver")]:
        assert db.get_message_by_name(msg).get_signal_by_name(sig).choices, f"{msg}.{sig}"


def test_resolutions_at_least_as_fine_as_required(db):
    # BrakeCmd traded 0.01 bar for SecOC's 4 bytes: 0.05 bar (12 bits over 0..200 bar)
    need = {("BrakeCmd", "PressureDemandLeft"): 0.05, ("BrakeCmd", "PressureDemandRight"): 0.05,
            ("Steering", "SteerAngle"): 1e-4, ("Imu", "YawRate"): 1e-4, ("Imu", "AccelLat"): 1e-3,
            ("Imu", "AccelLong"): 1e-3, ("WheelSpeeds", "WheelSpeedFront"): 0.01,
            ("WheelSpeeds", "WheelSpeedRearLeft"): 0.01, ("WheelSpeeds", "WheelSpeedRearRight"): 0.01}
    for (msg, sig), res in need.items():
        s = db.get_message_by_name(msg).get_signal_by_name(sig)
        assert s.scale <= res * (1 + 1e-12), f"{msg}.{sig}"
    cmd = db.get_message_by_name("BrakeCmd").get_signal_by_name("PressureDemandLeft")
    assert cmd.minimum == 0 and cmd.maximum >= 200 and cmd.unit == "bar"


def test_e2e_layout_on_every_consumed_message():
    c = load_contract()
    for name in CONSUMED_BY_RCU_OR_BRAKE:
        spec = c[name]
        assert spec.protected and len(spec.data_ids) == 16, name
        sig = {s.name: s for s in spec.cantools_message.signals}
        assert (sig["CRC"].start, sig["CRC"].length) == (0, 8)
        assert (sig["Counter"].start, sig["Counter"].length) == (8, 4)
    all_ids = [d for s in c.by_name.values() if s.protected for d in s.data_ids]
    assert len(all_ids) == len(set(all_ids)), "Data IDs must be unique across messages"


def test_secoc_layout_of_the_secured_messages():
    from dbc.secoc import SecuredMessage

    c = load_contract()
    for name, (payload, fv, fv_tx, auth) in SECURED.items():
        sm = SecuredMessage.of(c, name)
        assert (sm.payload_length, sm.freshness_bits, sm.freshness_tx_bits, sm.auth_tx_bits) == (payload, fv, fv_tx, auth)
        assert not c[name].protected, f"{name}: the MAC replaces E2E"
        sig = {s.name: s for s in c[name].cantools_message.signals}
        assert (sig["Authenticator"].start, sig["Authenticator"].length, sig["Authenticator"].byte_order) == \
            (47, 24, "big_endian")
    assert SecuredMessage.of(c, "BrakeCmd").data_id != SecuredMessage.of(c, "SecOcSync").data_id


def test_cantools_dump_works():
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
                         capture_output=True, text=True, check=True).stdout
    assert "BrakeCmd" in out and "RcuEstimate" in out


def test_consumed_and_sent_lists_come_from_the_dbc_receivers_and_senders():
    from dbc.codec import PLANT_NODES, RCU_NODE, default_contract
    c = default_contract()
    db = c.db
    rx = {m.name for m in db.messages if any(RCU_NODE in s.receivers for s in m.signals)}
    tx = {m.name for m in db.messages if RCU_NODE in m.senders}
    assert set(c.consumed_by(RCU_NODE)) == rx - tx and set(c.sent_by(RCU_NODE)) == tx
    assert set(c.consumed_by(RCU_NODE)) == {"Sync", "Steering", "Imu", "WheelSpeeds", "BrakeStatus", "SecOcSync"}
    assert c.consumed_by(*PLANT_NODES) == ("BrakeCmd",)     # what the plant process takes from the RCU
    # the firmware's and the tools' lists are the contract's
    from firmware_py.input_validation import CONSUMED, REQUIRED
    from tools.logs.replay import INPUTS, OUTPUTS
    # SecOcSync goes to the RCU's SecOC signer, not to input validation
    assert INPUTS == c.consumed_by(RCU_NODE) and OUTPUTS == c.sent_by(RCU_NODE)
    assert CONSUMED == tuple(n for n in INPUTS if n != "SecOcSync")
    assert set(REQUIRED) == set(CONSUMED) - {"Sync"}


def test_foreign_dbc_without_cycle_times_loads_and_a_broken_one_is_a_clear_error(tmp_path):
    import pytest
    from dbc.codec import load_foreign_contract
    p = tmp_path / "f.dbc"
    p.write_text('VERSION ""\n\nBU_: A B\n\nBO_ 1 M: 8 A\n SG_ S : 0|8@1+ (1,0) [0|255] "" B\n')
    c = load_foreign_contract(p)
    assert c["M"].cycle_time is None and c.consumed_by("B") == ("M",)
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ this is not a dbc")
    with pytest.raises(ValueError, match="bad.dbc"):
        load_foreign_contract(bad)
