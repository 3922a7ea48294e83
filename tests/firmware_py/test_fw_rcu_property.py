"""Property: whatever frames arrive (IDs, DLCs, payloads, corrupt E2E, error/remote/
extended frames, mixed with good ones), the loop never raises, always sends its three
frames, and never raises a pressure from data that failed validation."""
import math

import can
from hypothesis import HealthCheck, given, settings, strategies as st

from dbc.secoc import CommandVerifier, resolve_key
from dbc.codec import FrameEncoder
from firmware_py.calibration import load_calibration
from firmware_py.rcu import Rcu
from firmware_py.supervisor import Mode
from fw_helpers import CONTRACT, virtual_pair

CAL = load_calibration()
PMAX = CAL.actuator.pressure_max_bar
IDS = [s.frame_id for s in CONTRACT.by_name.values()] + [0x000, 0x7FF, 0x123, 0x0A1]
INPUTS = ("Steering", "Imu", "WheelSpeeds", "BrakeStatus", "Sync")


def _signals(name):
    m = CONTRACT[name].cantools_message
    return [s for s in m.signals if s.name not in ("CRC", "Counter")]


@st.composite
def good_frame(draw):
    name = draw(st.sampled_from(INPUTS))
    vals = {}
    for s in _signals(name):
        vals[s.name] = draw(st.one_of(st.floats(s.minimum, s.maximum), st.just(0.0)))
    return ("good", name, vals)


raw_frame = st.tuples(st.just("raw"), st.sampled_from(IDS), st.integers(0, 8), st.binary(min_size=8, max_size=8),
                      st.sampled_from(["data", "data", "remote", "error", "extended"]))
corrupt_frame = st.tuples(st.just("flip"), good_frame(), st.integers(0, 63))

junk = st.lists(st.one_of(good_frame(), raw_frame, corrupt_frame), max_size=6)
# per cycle: which of the consistent scene's frames are sent (so the RCU does get ACTIVE
# and then loses inputs), then junk, in either order
cycle_frames = st.tuples(st.lists(st.booleans(), min_size=5, max_size=5).map(
    tuple), junk, st.booleans())

SCENE = {"Steering": {"SteerAngle": 0.0297},
         "Imu": {"YawRate": 0.2, "AccelLat": 2.78},
         "WheelSpeeds": {"WheelSpeedFront": 13.9, "WheelSpeedRearLeft": 13.9, "WheelSpeedRearRight": 13.9},
         "BrakeStatus": {}}


def build(enc, item, t):
    kind = item[0]
    if kind == "good":
        return enc.encode(item[1], item[2], timestamp=t)
    if kind == "flip":
        m = build(enc, item[1], t)
        m.data[item[2] // 8] ^= 1 << (item[2] % 8)
        return m
    _, fid, dlc, data, how = item
    if how == "remote":
        return can.Message(arbitration_id=fid, is_remote_frame=True, dlc=dlc, is_extended_id=False)
    if how == "error":
        return can.Message(arbitration_id=0x20000004, is_error_frame=True, dlc=8, data=data)
    if how == "extended":
        return can.Message(arbitration_id=fid | 0x10000, is_extended_id=True, dlc=dlc, data=data[:dlc])
    return can.Message(arbitration_id=fid, dlc=dlc, data=data[:dlc], is_extended_id=False)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.sampled_from(["paper", "threshold"]), st.integers(0, 10),
       st.lists(cycle_frames, min_size=1, max_size=40))
def test_random_frames_never_raise_nor_brake_on_invalid_data(law, n_clean, cycles):
    rcu_bus, node = virtual_pair()
    try:
        key = resolve_key(None)
        unit = CommandVerifier(key, CONTRACT)   # the brake unit's syncs, every 10 cycles
        rcu = Rcu(rcu_bus, CAL, law=law, contract=CONTRACT, key=key)
        enc = FrameEncoder(CONTRACT)
        prev = (0.0, 0.0)
        clean = [([True] * 5, [], False)] * n_clean
        active_seen = 0
        for k, (send, extra, junk_first) in enumerate(clean + cycles):
            t = k * 0.01
            scene = [enc.encode(n, dict(SCENE[n], PressureLeft=prev[0], PressureRight=prev[1])
                                if n == "BrakeStatus" else SCENE[n], timestamp=t)
                     for n, on in zip(SCENE, send) if on]
            if send[4]:
                scene.append(enc.encode("Sync", {"SyncCounter": k, "SimTime": t}))
            if k % 10 == 0:
                scene.insert(0, can.Message(arbitration_id=CONTRACT["SecOcSync"].frame_id, is_extended_id=False,
                                            data=unit.new_epoch(), timestamp=t))
            junk_msgs = [build(enc, item, t) for item in extra]
            for m in (junk_msgs + scene if junk_first else scene + junk_msgs):
                node.send(m)
            rcu.cycle(t)
            active_seen += rcu.mode in (Mode.ACTIVE, Mode.DEGRADED)
            out = []
            while (m := node.recv(timeout=0)) is not None:
                out.append(m.arbitration_id)
            assert sorted(out) == [0x0A0, 0x300, 0x301]          # status always sent
            l, r = rcu.last_demand
            assert 0.0 <= l <= PMAX and 0.0 <= r <= PMAX and math.isfinite(l + r)
            if rcu.mode not in (Mode.ACTIVE, Mode.DEGRADED):
                # no valid inputs -> no new pressure: only the ramp down
                assert l <= prev[0] + 1e-12 and r <= prev[1] + 1e-12
            prev = (l, r)
        assert "exception" not in rcu.counters.get("rcu", {}), rcu.last_error
        if n_clean >= 5:
            assert active_seen  # the property is exercised with the RCU braking, not only idle
    finally:
        rcu_bus.shutdown()
        node.shutdown()


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(IDS), st.integers(0, 8), st.binary(min_size=8, max_size=8)),
                min_size=1, max_size=300))
def test_pure_garbage_never_brakes(frames):
    rcu_bus, node = virtual_pair()
    try:
        rcu = Rcu(rcu_bus, CAL, law="paper", contract=CONTRACT, key=resolve_key(None))
        for i, (fid, dlc, data) in enumerate(frames):
            node.send(can.Message(arbitration_id=fid, dlc=dlc, data=data[:dlc], is_extended_id=False))
            if i % 10 == 9:
                rcu.cycle(i * 0.001)
        rcu.cycle(1.0)
        assert rcu.last_demand == (0.0, 0.0) and rcu.mode in (Mode.INIT, Mode.FAILSAFE)
        assert "exception" not in rcu.counters.get("rcu", {}), rcu.last_error
    finally:
        rcu_bus.shutdown()
        node.shutdown()
