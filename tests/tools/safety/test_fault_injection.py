"""The fault injector on real python-can virtual buses: every kind does what it says,
E2E stays honest (value faults keep a valid CRC, transport faults break it), and
everything is deterministic for a seed."""
import itertools
import json
import math

import can
import pytest

from dbc.codec import DecodeStatus, FrameDecoder, FrameEncoder, load_contract
from dbc.e2e import crc_ok
from tools.safety.fault_injection import (CAN_ERR_BUSOFF, CAN_ERR_FLAG, CAN_ERR_RESTARTED, KINDS, FaultInjector,
                                   FaultKind, FaultScenario, SteppedClock, load_scenarios)

C = load_contract()
PERIOD = 0.01
_chan = itertools.count()


class Rig:
    """A sender bus and a receiver bus on one virtual channel; the receiver is wrapped."""

    def __init__(self, *scenarios, side="rcu", filters=None):
        ch = f"test-faults-{next(_chan)}"
        kw = dict(interface="virtual", channel=ch, preserve_timestamps=True, receive_own_messages=False)
        self.tx = can.Bus(**kw)
        self.inner = can.Bus(**kw)
        if filters is not None:
            self.inner.set_filters(filters)
        self.clock = SteppedClock()
        self.inj = FaultInjector(scenarios, C, clock=self.clock)
        self.rx = self.inj.wrap(self.inner, side)
        self.enc = FrameEncoder(C)
        self.dec = FrameDecoder(C)

    def send(self, name, values=None, t=None):
        t = self.clock.t if t is None else t
        self.tx.send(self.enc.encode(name, values or {}, timestamp=t))

    def drain(self):
        out = []
        while (m := self.rx.recv(timeout=0)) is not None:
            out.append(m)
        return out

    def tick(self, k, names=("Imu",), values=None):
        """Tick k: set the clock, send one frame of each message, drain."""
        self.clock.set(k * PERIOD)
        for n in names:
            self.send(n, (values or {}).get(n, {}))
        return self.drain()

    def close(self):
        self.tx.shutdown()
        self.rx.shutdown()


@pytest.fixture
def rigs():
    made = []

    def make(*scenarios, **kw):
        r = Rig(*scenarios, **kw)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


def names_of(frames):
    return [C.by_id[m.arbitration_id].name if m.arbitration_id in C.by_id and not m.is_error_frame else m.arbitration_id
            for m in frames]


def sc(kind, target="", onset=0.05, duration=0.05, **params):
    return FaultScenario(FaultKind(kind), target, onset, duration, params, seed=7)


# ---------------------------------------------------------------- scenario definition

def test_every_kind_has_a_behaviour_and_a_summary():
    assert len(FaultKind) >= 23
    for k in FaultKind:
        assert KINDS[k].summary


def test_scenario_validation_is_explicit():
    with pytest.raises(ValueError, match="unknown fault kind"):
        FaultScenario("melted_wire")
    with pytest.raises(ValueError, match="unknown parameter"):
        FaultScenario(FaultKind.DELAY, "Imu", params={"dealy": 0.1})
    with pytest.raises(ValueError, match="duration"):
        FaultScenario(FaultKind.DELAY, "Imu", duration=0)
    with pytest.raises(ValueError, match="Sync is the bench"):
        FaultInjector([FaultScenario(FaultKind.DROP_MESSAGE, "Sync")], C)
    with pytest.raises(ValueError, match="Message.Signal"):
        FaultInjector([FaultScenario(FaultKind.STUCK_SIGNAL, "Imu.Nope")], C)
    with pytest.raises(ValueError, match="not a DBC node"):
        FaultInjector([FaultScenario(FaultKind.DROP_NODE, "Imu")], C)   # the node is IMU
    with pytest.raises(ValueError, match="inside"):
        FaultInjector([FaultScenario(FaultKind.OUT_OF_RANGE, "Imu.YawRate", params={"value": 1.0})], C)


def test_scenarios_load_from_toml_and_json(tmp_path):
    toml = tmp_path / "f.toml"
    toml.write_text('[[fault]]\nkind = "stuck_signal"\ntarget = "Imu.YawRate"\nonset = 1.5\nduration = 0.5\n'
                    'seed = 3\n[fault.params]\nvalue = 0.2\n\n'
                    '[[fault]]\nkind = "drop_node"\ntarget = "WSS"\n')
    a, b = load_scenarios(toml)
    assert (a.kind, a.target, a.onset, a.duration, dict(a.params), a.seed) == \
        (FaultKind.STUCK_SIGNAL, "Imu.YawRate", 1.5, 0.5, {"value": 0.2}, 3)
    assert b.kind is FaultKind.DROP_NODE and math.isinf(b.duration)
    js = tmp_path / "f.json"
    js.write_text(json.dumps({"faults": [a.to_dict(), b.to_dict()]}))
    assert load_scenarios(js) == [a, b]
    with pytest.raises(ValueError, match="unknown key"):
        FaultScenario.from_dict({"kind": "delay", "target": "Imu", "onsett": 1})


# ---------------------------------------------------------------- loss

def test_pass_through_outside_the_window_is_bit_exact(rigs):
    r = rigs(sc("corrupt_crc", "Imu", onset=0.05, duration=0.03))
    seen = {k: r.tick(k, values={"Imu": {"YawRate": 0.01 * k}}) for k in range(12)}
    sent = FrameEncoder(C)
    for k, frames in seen.items():
        ref = sent.encode("Imu", {"YawRate": 0.01 * k})
        assert len(frames) == 1
        assert (bytes(frames[0].data) == bytes(ref.data)) == (k not in (5, 6, 7)), k


def test_drop_message_node_and_all(rigs):
    names = ("Sync", "Steering", "Imu", "WheelSpeeds", "BrakeStatus")
    for scen, expect_lost in ((sc("drop_message", "Steering"), {"Steering"}),
                              (sc("drop_node", "WSS"), {"WheelSpeeds"}),
                              (sc("drop_all"), set(names) - {"Sync"})):
        r = rigs(scen)
        for k in range(15):
            got = set(names_of(r.tick(k, names)))
            lost = set(names) - got
            assert lost == (expect_lost if 5 <= k < 10 else set()), (scen.kind, k, lost)


def test_burst_loss_loses_exactly_count_frames(rigs):
    r = rigs(sc("burst_loss", "Imu", onset=0.03, count=4))
    got = [len(r.tick(k)) for k in range(12)]
    assert got == [1, 1, 1, 0, 0, 0, 0, 1, 1, 1, 1, 1]


def test_delay_holds_frames_and_restamps_them(rigs):
    r = rigs(sc("delay", "Imu", onset=0.05, duration=0.02, delay=0.03))
    arrivals = {k: r.tick(k) for k in range(12)}
    assert [len(arrivals[k]) for k in range(12)] == [1, 1, 1, 1, 1, 0, 0, 1, 2, 2, 1, 1]
    late = arrivals[8][0]
    assert late.timestamp == pytest.approx(0.08)   # arrival time, frame of tick 5
    assert r.dec.decode(arrivals[8][0]).ok


def test_duplicate_and_reorder_are_counter_errors_with_valid_crc(rigs):
    r = rigs(sc("duplicate", "Imu", onset=0.02, duration=0.02))
    st = [r.dec.decode(m).status for k in range(5) for m in r.tick(k)]
    assert st == [DecodeStatus.OK] * 3 + [DecodeStatus.COUNTER_REPEATED, DecodeStatus.OK,
                                          DecodeStatus.COUNTER_REPEATED, DecodeStatus.OK]
    r = rigs(sc("reorder", "Imu", onset=0.02, duration=0.01))
    frames = [m for k in range(5) for m in r.tick(k)]
    counters = [m.data[1] & 0xF for m in frames]
    assert counters == [0, 1, 3, 2, 4]
    assert [r.dec.decode(m).status for m in frames].count(DecodeStatus.COUNTER_JUMP) >= 1


# ---------------------------------------------------------------- transport corruption

def test_corrupt_crc_and_wrong_dlc_fail_validation(rigs):
    r = rigs(sc("corrupt_crc", "Imu", onset=0.0, duration=1.0))
    assert all(r.dec.decode(m).status is DecodeStatus.CRC_ERROR for k in range(5) for m in r.tick(k))
    r = rigs(sc("wrong_dlc", "Imu", onset=0.0, duration=1.0, dlc=5))
    frames = [m for k in range(3) for m in r.tick(k)]
    assert all(m.dlc == 5 and r.dec.decode(m).status is DecodeStatus.WRONG_DLC for m in frames)


@pytest.mark.parametrize("bits", [1, 2])
def test_one_and_two_bit_flips_are_always_caught(rigs, bits):
    for seed in range(60):
        r = rigs(FaultScenario(FaultKind.BIT_FLIP, "Imu", 0.0, 1.0, {"bits": bits}, seed=seed))
        (m,) = r.tick(0, values={"Imu": {"YawRate": 0.1 * seed / 60, "AccelLat": 2.0}})
        assert r.dec.decode(m).status is DecodeStatus.CRC_ERROR, seed
        r.close()


def test_e2e_profile2_residual_errors_over_bytes_1_to_7():
    """Exhaustive: every 1-, 2- and 3-bit error in bytes 1..7 is detected, whatever the
    alive counter. With Data IDs of the form base + counter, 38 of the 27 720 3-bit
    patterns passed: each flipped a counter bit, which selected a Data ID differing in
    that same bit, a 4-bit error to the CRC (its Hamming distance). trike.dbc's
    E2EDataIDList values were searched so that no such pair exists (docs/safety.md)."""
    import itertools

    for name, counter in (("Imu", 0), ("BrakeStatus", 7), ("Steering", 13)):
        spec = C[name]
        base = bytearray(FrameEncoder(C).encode(name, {}, counter=counter).data)
        passed = {1: [], 2: [], 3: []}
        for n in passed:
            for bits in itertools.combinations(range(8, 64), n):
                d = bytearray(base)
                for b in bits:
                    d[b // 8] ^= 1 << (b % 8)
                if crc_ok(bytes(d), spec.data_ids):
                    passed[n].append(bits)
        assert passed == {1: [], 2: [], 3: []}, (name, {k: len(v) for k, v in passed.items()})


def test_bit_flip_is_deterministic_per_seed(rigs):
    def flipped(seed):
        r = rigs(FaultScenario(FaultKind.BIT_FLIP, "Imu", 0.0, 1.0, {"bits": 2}, seed=seed))
        return [bytes(m.data) for k in range(5) for m in r.tick(k)]
    assert flipped(1) == flipped(1)
    assert flipped(1) != flipped(2)


# ---------------------------------------------------------------- E2E-valid faults (a sensor computes its CRC)

def _values(r, frames, sig):
    dec = FrameDecoder(C)   # a fresh one: the rig's decoder has seen these counters already
    return [dec.decode(m).signals[sig] for m in frames]


def test_counter_frozen_and_jump_keep_a_valid_crc(rigs):
    r = rigs(sc("counter_frozen", "Imu", onset=0.02, duration=1.0))
    frames = [m for k in range(6) for m in r.tick(k)]
    assert all(crc_ok(bytes(m.data), C["Imu"].data_ids) for m in frames)
    st = [r.dec.decode(m).status for m in frames]
    assert st[:3] == [DecodeStatus.OK] * 3 and set(st[3:]) == {DecodeStatus.COUNTER_REPEATED}
    r = rigs(sc("counter_jump", "Imu", onset=0.02, duration=1.0, step=5))
    frames = [m for k in range(6) for m in r.tick(k)]
    assert all(crc_ok(bytes(m.data), C["Imu"].data_ids) for m in frames)
    assert [m.data[1] & 0xF for m in frames] == [0, 1, 2, 7, 12, 1]
    st = [r.dec.decode(m).status for m in frames]
    assert st[:3] == [DecodeStatus.OK] * 3 and set(st[3:]) == {DecodeStatus.COUNTER_JUMP}


def test_stuck_signal_holds_the_onset_value_and_passes_e2e(rigs):
    r = rigs(sc("stuck_signal", "Imu.YawRate", onset=0.03, duration=0.04))
    frames = [m for k in range(10) for m in r.tick(k, values={"Imu": {"YawRate": 0.1 * k, "AccelLat": k}})]
    assert all(r.dec.decode(m).ok for m in frames)
    yaw = _values(r, frames, "YawRate")
    assert yaw == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.3, 0.3, 0.3, 0.7, 0.8, 0.9], abs=1e-4)
    assert _values(r, frames, "AccelLat") == pytest.approx(list(range(10)), abs=1e-3)  # others untouched


def test_out_of_range_reaches_the_wire_with_a_valid_crc(rigs):
    r = rigs(sc("out_of_range", "Imu.YawRate", onset=0.0, duration=1.0))
    (m,) = r.tick(0)
    assert crc_ok(bytes(m.data), C["Imu"].data_ids)
    res = r.dec.decode(m)
    assert res.status is DecodeStatus.OUT_OF_RANGE and res.signals["YawRate"] > 3.0


def test_bias_drift_and_noise_spike(rigs):
    r = rigs(sc("bias_step", "Imu.AccelLat", onset=0.02, duration=0.03, bias=1.5))
    frames = [m for k in range(7) for m in r.tick(k, values={"Imu": {"AccelLat": 1.0}})]
    assert _values(r, frames, "AccelLat") == pytest.approx([1, 1, 2.5, 2.5, 2.5, 1, 1], abs=1e-3)
    r = rigs(sc("drift", "Imu.YawRate", onset=0.02, duration=1.0, rate=1.0))
    frames = [m for k in range(6) for m in r.tick(k)]
    assert _values(r, frames, "YawRate") == pytest.approx([0, 0, 0, 0.01, 0.02, 0.03], abs=2e-4)
    r = rigs(sc("noise_spike", "Imu.YawRate", onset=0.02, duration=1.0, amplitude=0.8, frames=2))
    frames = [m for k in range(6) for m in r.tick(k)]
    assert all(r.dec.decode(m).ok for m in frames)
    v = _values(r, frames, "YawRate")
    assert [abs(x) for x in v] == pytest.approx([0, 0, 0.8, 0.8, 0, 0], abs=1e-4)


def test_spoofed_frame_wins_and_the_genuine_one_is_rejected(rigs):
    """E2E is no security: a third node with the DBC forges a frame the receiver accepts."""
    r = rigs(sc("spoofed_frame", "Imu.YawRate", onset=0.02, duration=1.0, value=1.2))
    frames = [m for k in range(5) for m in r.tick(k, values={"Imu": {"YawRate": 0.05}})]
    res = [r.dec.decode(m) for m in frames]
    accepted = [x.signals["YawRate"] for x in res if x.ok]
    assert accepted == pytest.approx([0.05, 0.05, 1.2, 1.2, 1.2], abs=1e-4)
    assert [x.status for x in res].count(DecodeStatus.COUNTER_REPEATED) == 3   # the genuine ones


# ---------------------------------------------------------------- bus-level faults

def test_babbling_node_floods_and_starves_both_ways(rigs):
    r = rigs(sc("babbling_node", onset=0.02, duration=0.03, rate=1000.0))
    other = can.Bus(interface="virtual", channel=r.tx.channel_id, preserve_timestamps=True)
    try:
        got = [r.tick(k) for k in range(7)]
        floods = [sum(1 for m in g if m.arbitration_id == 0) for g in got]
        assert floods[:2] == [0, 0] and floods[6] == 0
        assert floods[5] > 0              # sent in the fault's last period, drained after it
        assert sum(floods) == 30          # 1000/s for 30 ms
        assert [sum(1 for m in g if m.arbitration_id == C["Imu"].frame_id) for g in got] == [1, 1, 0, 0, 0, 1, 1]
        r.clock.set(0.03)
        r.rx.send(r.enc.encode("BrakeCmd", {}))      # loses arbitration: never on the bus
        r.clock.set(0.06)
        r.rx.send(r.enc.encode("RcuStatus", {}))
        seen = [m.arbitration_id for m in iter(lambda: other.recv(timeout=0), None)]
        assert C["BrakeCmd"].frame_id not in seen and C["RcuStatus"].frame_id in seen
    finally:
        other.shutdown()


def test_injected_frames_pass_the_nodes_acceptance_filter_but_error_frames_always_arrive(rigs):
    imu_only = [{"can_id": C["Imu"].frame_id, "can_mask": 0x7FF, "extended": False}]
    r = rigs(sc("babbling_node", onset=0.0, duration=1.0, rate=1000.0, starve=False), filters=imu_only)
    assert {m.arbitration_id for k in range(3) for m in r.tick(k)} == {C["Imu"].frame_id}
    r = rigs(sc("error_frames", "rcu", onset=0.0, duration=1.0, loss=0.0), filters=imu_only)
    frames = [m for k in range(3) for m in r.tick(k)]
    assert sum(m.is_error_frame for m in frames) == 3 and sum(not m.is_error_frame for m in frames) == 3


def test_error_frames_in_both_encodings_and_seeded_loss(rigs):
    r = rigs(sc("error_frames", "rcu", onset=0.0, duration=1.0, loss=0.5))
    frames = [m for k in range(40) for m in r.tick(k)]
    errs = [m for m in frames if m.is_error_frame]
    assert len(errs) == 40
    assert {m.is_extended_id for m in errs} == {True, False}
    assert all(m.arbitration_id & CAN_ERR_FLAG for m in errs if m.is_extended_id)
    assert all(r.dec.decode(m).status is DecodeStatus.ERROR_FRAME for m in errs)
    data = [m for m in frames if not m.is_error_frame]
    assert 8 < len(data) < 32        # about half destroyed ...
    r2 = rigs(sc("error_frames", "rcu", onset=0.0, duration=1.0, loss=0.5))
    assert len([m for k in range(40) for m in r2.tick(k) if not m.is_error_frame]) == len(data)  # ... reproducibly


def test_bus_off_silences_the_node_and_its_sends_fail(rigs):
    r = rigs(sc("bus_off", "rcu", onset=0.02, duration=0.03))
    got = [r.tick(k) for k in range(7)]
    errs = [[m.arbitration_id for m in g if m.is_error_frame] for g in got]
    assert any(i & CAN_ERR_BUSOFF for i in errs[2]) and errs[3] == [] and errs[4] == []
    assert any(i & CAN_ERR_RESTARTED for i in errs[5])
    assert [sum(not m.is_error_frame for m in g) for g in got] == [1, 1, 0, 0, 0, 1, 1]
    r.clock.set(0.03)
    with pytest.raises(can.CanOperationError):
        r.rx.send(r.enc.encode("RcuStatus", {}))
    r.clock.set(0.06)
    r.rx.send(r.enc.encode("RcuStatus", {}))        # after the restart it sends again


def test_controller_overrun_withholds_sync_and_queues_the_rest(rigs):
    r = rigs(sc("controller_overrun", onset=0.02, duration=0.03))
    got = [names_of(r.tick(k, ("Imu", "Sync"))) for k in range(7)]
    assert got[2] == got[3] == got[4] == []
    assert got[5] == ["Imu", "Imu", "Imu", "Imu", "Sync"]       # the FIFO, then this tick's Sync
    assert got[1] == got[6] == ["Imu", "Sync"]
    # the plant side is not the controller: nothing withheld there
    r = rigs(sc("controller_overrun", onset=0.0, duration=1.0), side="plant")
    assert names_of(r.tick(0, ("BrakeCmd",))) == ["BrakeCmd"]


def test_brake_stuck_uses_the_brake_unit_hook():
    class Unit:
        stuck_side = None

        def inject_stuck(self, side, pressure=None):
            self.stuck_side = side

    class Plant:
        def __init__(self):
            self.brake_unit = Unit()
            self.t = 0.0

    clock = SteppedClock()
    inj = FaultInjector([FaultScenario(FaultKind.BRAKE_STUCK, "right", 0.05, 0.05)], C, clock=clock)
    p = Plant()
    states = []
    for k in range(12):
        p.t = k * PERIOD
        inj.on_tick(p, None, k)
        states.append(p.brake_unit.stuck_side)
    assert states == [None] * 5 + ["right"] * 5 + [None] * 2
    with pytest.raises(ValueError, match="left' or 'right"):
        FaultInjector([FaultScenario(FaultKind.BRAKE_STUCK, "middle")], C)


def test_deliveries_are_recorded_for_the_oracle(rigs):
    r = rigs(sc("drop_message", "Imu", onset=0.01, duration=0.01))
    for k in range(3):
        r.tick(k)
    assert [d.origin for d in r.inj.deliveries] == ["genuine", "lost", "genuine"]
    assert r.inj.effects() == [{"name": "drop_message@Imu", "affected": 1, "first_effect": pytest.approx(0.01)}]


def test_bench_frames_are_never_faulted(rigs):
    """Sync and PlantTruth* are the bench's (time base, instrumentation), not the vehicle's."""
    bench = ("Sync", "PlantTruthA", "PlantTruthB", "PlantTruthC")
    for scen in (sc("drop_all"), sc("babbling_node"), sc("bus_off", "rcu"), sc("error_frames", "rcu", loss=1.0)):
        r = rigs(scen)
        for k in range(8):
            got = [n for n in names_of(r.tick(k, bench + ("Imu",))) if isinstance(n, str)]
            assert [n for n in got if n in bench] == list(bench), (scen.kind, k, got)
    with pytest.raises(ValueError, match="bench frame"):
        FaultInjector([sc("corrupt_crc", "PlantTruthA")], C)
    with pytest.raises(ValueError, match="never faulted"):
        FaultInjector([sc("drop_node", "PLANT")], C)


def test_mask_mode_delivers_only_the_untouched_genuine_frames(rigs):
    """The twin run: what a fault changed or injected is dropped, losses stay."""
    cases = {"corrupt_crc": ("Imu", {}, 0), "duplicate": ("Imu", {}, 1), "babbling_node": ("", {"rate": 1000.0}, 0),
             "spoofed_frame": ("Imu.YawRate", {"value": 1.0}, 1)}
    for kind, (target, kw, n_in_window) in cases.items():
        plain, twin = rigs(sc(kind, target, **kw)), rigs(sc(kind, target, **kw))
        twin.inj.mask = True
        for k in range(12):
            a = [m for m in plain.tick(k) if m.arbitration_id != 0]   # without the flood
            b = twin.tick(k)
            if 5 <= k < 10:
                assert len(b) == n_in_window, (kind, k, b)
                if b:   # the genuine frame, bit for bit
                    assert bytes(b[0].data) == bytes(a[-1].data if kind == "spoofed_frame" else a[0].data)
            else:
                assert [bytes(m.data) for m in b] == [bytes(m.data) for m in a], (kind, k)
