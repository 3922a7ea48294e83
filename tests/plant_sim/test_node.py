"""The plant as a CAN node: publish order, lock-step protocol, determinism, the brake
unit's SecOC rejection and its 100 ms command timeout."""
import itertools
import threading
import time

import can
import pytest

from dbc.bus import open_bus
from dbc.codec import FrameDecoder, FrameEncoder, load_contract
from dbc.secoc import CommandSigner, resolve_key
from plant_sim.brake_unit import FAULT_CMD_REJECTED, FAULT_CMD_TIMEOUT
from plant_sim.maneuvers import make_maneuver
from plant_sim.node import PUBLISH_ORDER, LockstepStalled, PlantNode, run_plant, ticks_per_frame

C = load_contract()
KEY = resolve_key(None)   # the test key (tests/conftest.py)
_ch = itertools.count()
SECOC_SYNC_ID = C["SecOcSync"].frame_id


class Signer:
    """The RCU's SecOC side for a fake RCU: follows the plant's SecOcSync, signs BrakeCmd."""

    def __init__(self):
        self.enc, self.secoc = FrameEncoder(C), CommandSigner(KEY, C)

    def see(self, m):
        if m.arbitration_id == SECOC_SYNC_ID:
            self.secoc.on_sync(bytes(m.data))

    def cmd(self, timestamp=0.0, **values):
        m = self.enc.encode("BrakeCmd", values, timestamp=timestamp)
        m.data = self.secoc.sign(m.data)
        return m


@pytest.fixture
def buses():
    ch = f"plant-test-{next(_ch)}"
    kw = dict(interface="virtual", channel=ch, preserve_timestamps=True, receive_own_messages=False)
    plant_bus = open_bus(consumed_ids=C.ids(["BrakeCmd"]), **kw)
    rcu_bus = open_bus(**kw)
    yield plant_bus, rcu_bus
    plant_bus.shutdown()
    rcu_bus.shutdown()


class FakeRcu:
    """Answers each Sync with a BrakeCmd echoing its counter."""

    def __init__(self, bus, left=0.0, right=0.0):
        self.bus, self.left, self.right = bus, left, right
        self.signer = Signer()
        self.dec = FrameDecoder(C)   # consumes everything: checks every frame the plant sends
        self.seen = []
        self.status = []

    def service(self, corrupt=False, silent=False):
        while (m := self.bus.recv(timeout=0)) is not None:
            r = self.dec.decode(m)
            self.seen.append(r)
            self.signer.see(m)
            if r.name == "BrakeStatus" and r.ok:
                self.status.append(r.signals)
            if r.name == "Sync" and r.ok and not silent:
                cmd = self.signer.cmd(m.timestamp, PressureDemandLeft=self.left, PressureDemandRight=self.right,
                                      SyncEcho=int(r.signals["SyncCounter"]) % 256)
                if corrupt:
                    data = bytearray(cmd.data)
                    data[3] ^= 0x10
                    cmd = can.Message(arbitration_id=cmd.arbitration_id, data=data, is_extended_id=False,
                                      timestamp=cmd.timestamp)
                self.bus.send(cmd)


def test_publish_order_sync_last_timestamps_are_sim_time(buses):
    pb, rb = buses
    node = PlantNode(pb, None, make_maneuver("dlc"), seed=0, key=KEY)
    rcu = FakeRcu(rb)
    for _ in range(3):
        node.publish()
        rcu.service()
        assert node.receive() is True
        node.advance()
    names = [r.name for r in rcu.seen]
    assert names[:9] == list(PUBLISH_ORDER)          # SecOcSync at tick 0, then every 100 ms
    assert all(r.ok for r in rcu.seen)
    syncs = [r for r in rcu.seen if r.name == "Sync"]
    assert [s.signals["SyncCounter"] for s in syncs] == [0, 1, 2]
    assert [s.signals["SimTime"] for s in syncs] == pytest.approx([0.0, 0.01, 0.02])
    assert [r.timestamp for r in rcu.seen[9:17]] == [0.01] * 8
    assert node.tick == 3 and node.t == pytest.approx(0.03)


@pytest.mark.parametrize("period", [0.01, 0.008, 0.002, 0.001])   # 125 Hz: 10 ms sensors every tick
def test_the_plant_honours_the_dbc_cycle_times_and_sends_sync_every_tick(buses, period):
    """Each message goes out every (its GenMsgCycleTime / control period) ticks -- the
    10 ms sensors and PlantTruth once in ten ticks at 1 kHz, SecOcSync every 100 ms --
    and Sync, the bench's time base, every tick."""
    pb, rb = buses
    node = PlantNode(pb, None, make_maneuver("dlc"), seed=0, control_period=period, physics_dt=0.001, key=KEY)
    rcu = FakeRcu(rb)
    ticks = int(round(0.2 / period))
    for _ in range(ticks):
        node.publish()
        rcu.service()
        node.receive()
        node.advance()
    counts = {n: sum(r.name == n for r in rcu.seen) for n in PUBLISH_ORDER}
    for n in PUBLISH_ORDER:
        every = 1 if n == "Sync" else max(1, int(C[n].cycle_time / period + 1e-9))   # never rarer than the DBC
        assert counts[n] == -(-ticks // every), n      # ticks 0, every, 2 every, ...
    assert ticks_per_frame(C, period)["Imu"] == int(0.01 / period + 1e-9) and counts["Sync"] == ticks
    assert all(r.ok for r in rcu.seen)                 # E2E counters count frames sent, not ticks
    imu = [r.timestamp for r in rcu.seen if r.name == "Imu"]
    step = ticks_per_frame(C, period)["Imu"] * period
    assert imu == pytest.approx([step * j for j in range(len(imu))]) and step <= 0.01 + 1e-12


def test_receive_false_without_matching_sync_echo(buses):
    pb, rb = buses
    node = PlantNode(pb, None, "dlc", seed=0, key=KEY)
    signer = Signer()
    for m in node.publish():
        signer.see(m)
    rb.send(signer.cmd(SyncEcho=7))                           # answers some other Sync
    assert node.receive() is False
    rb.send(signer.cmd(SyncEcho=0))
    assert node.receive() is True


def test_a_plant_without_a_key_applies_nothing(buses):
    pb, rb = buses
    node = PlantNode(pb, None, make_maneuver("constant", amplitude_deg=0.0), seed=0)   # no key
    rcu = FakeRcu(rb, left=30.0, right=30.0)
    rcu.signer.secoc.on_sync(bytes(__import__("dbc.secoc", fromlist=["x"]).CommandVerifier(KEY, C).new_epoch()))
    for _ in range(20):
        node.publish()
        rcu.service()
        assert node.receive() is False
        node.advance()
    bu = node.brake_unit
    assert bu.counters.accepted == 0 and bu.counters.auth_by_reason == {"no_key": 20}
    assert node.plant.brake_pressures == (0.0, 0.0)


def _frames(seed, ticks=60):
    node = PlantNode(None, None, make_maneuver("dlc"), seed=seed, key=KEY)
    out = []
    for _ in range(ticks):
        out += [(m.arbitration_id, bytes(m.data), m.timestamp) for m in node.publish()]
        node.advance()
    return out


def test_same_seed_identical_frames_different_seed_different_noise():
    a, b, c = _frames(1), _frames(1), _frames(2)
    assert a == b
    imu = C["Imu"].frame_id
    assert [f for f in a if f[0] == imu] != [f for f in c if f[0] == imu]
    truth = C["PlantTruthA"].frame_id
    assert [f for f in a if f[0] == truth] == [f for f in c if f[0] == truth]   # truth has no noise


def test_corrupted_brakecmd_rejected_and_counted(buses):
    pb, rb = buses
    node = PlantNode(pb, None, make_maneuver("constant", amplitude_deg=0.0), seed=0, key=KEY)
    rcu = FakeRcu(rb, left=30.0, right=30.0)
    for _ in range(20):
        node.publish()
        rcu.service(corrupt=True)
        assert node.receive() is False
        node.advance()
    bu = node.brake_unit
    # no E2E on BrakeCmd: the flipped bit is caught by the MAC
    assert bu.counters.auth_rejected == 20 and bu.counters.accepted == 0 and bu.counters.rejected == 0
    assert bu.counters.auth_by_reason == {"mac": 20}
    assert node.plant.brake_pressures == (0.0, 0.0)           # never applied
    node.publish()
    rcu.service()
    st = rcu.status[-1]
    assert st["AuthRejected"] == 20 and st["AuthFault"] == 1 and int(st["BrakeFaults"]) & FAULT_CMD_REJECTED


def test_silence_on_brakecmd_releases_within_100ms(buses):
    pb, rb = buses
    node = PlantNode(pb, None, make_maneuver("constant", amplitude_deg=0.0), seed=0, key=KEY)
    rcu = FakeRcu(rb, left=40.0, right=20.0)
    for _ in range(40):
        node.publish()
        rcu.service()
        node.receive()
        node.advance()
    assert node.plant.brake_pressures[0] > 35.0
    t_last = node.brake_unit.last_valid_t
    released_at = None
    for _ in range(40):                                       # the RCU goes silent
        node.publish()
        rcu.service(silent=True)
        node.receive()
        for _ in range(node.n_sub):                           # watch every physics step
            t = node.plant.t
            dl, dr = node.brake_unit.update(t)
            if released_at is None and dl == 0.0 and dr == 0.0:
                released_at = t
            node.plant._substep()
        node.tick += 1
    assert released_at is not None and released_at - t_last <= 0.100 + 1e-9
    assert node.brake_unit.counters.timeouts == 1
    # the pressure then falls with the hydraulics (dead time + lag) to nothing
    assert node.plant.brake_pressures[0] < 0.5
    node.publish()
    rcu.service(silent=True)
    assert int(rcu.status[-1]["BrakeFaults"]) & FAULT_CMD_TIMEOUT


def test_run_plant_lockstep_with_rcu_in_a_thread(buses):
    pb, rb = buses
    rcu = FakeRcu(rb, left=0.0, right=0.0)
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            m = rb.recv(timeout=0.01)
            if m is not None:
                r = rcu.dec.decode(m)
                rcu.signer.see(m)
                if r.name == "Sync" and r.ok:
                    rb.send(rcu.signer.cmd(SyncEcho=int(r.signals["SyncCounter"]) % 256))

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        res = run_plant(pb, None, make_maneuver("dlc"), seed=0, clock="lockstep", duration=0.5, key=KEY)
    finally:
        stop.set()
        th.join(2)
    assert res["ticks"] == 50
    assert res["brake_unit"]["accepted"] >= 50 and res["outcome"] == "no lift"


def test_lockstep_waits_for_a_slow_rcu_and_never_steps_without_its_command(buses):
    """A BrakeCmd that comes 1.2 wall seconds late (the old 1 s timeout then advanced
    without it) is waited for: the run is the same as with a fast RCU."""
    pb, rb = buses
    waits: list[float] = []

    def serve(delay_at: int):
        rcu = FakeRcu(rb)    # a fresh decoder: each run's alive counters start at 0
        n = 0
        while n < 5:
            m = rb.recv(timeout=1.0)
            if m is None:
                return
            r = rcu.dec.decode(m)
            rcu.signer.see(m)
            if r.name == "Sync" and r.ok:
                if n == delay_at:
                    time.sleep(1.2)
                rb.send(rcu.signer.cmd(SyncEcho=int(r.signals["SyncCounter"]) % 256,
                                       PressureDemandLeft=20.0, PressureDemandRight=20.0))
                n += 1

    results = []
    for delay_at in (None, 2):
        th = threading.Thread(target=serve, args=(delay_at,), daemon=True)
        th.start()
        results.append(run_plant(pb, None, "dlc", clock="lockstep", duration=0.05, lockstep_timeout=10,
                                 on_wait=waits.append, key=KEY))
        th.join(3)
        while rb.recv(timeout=0) is not None:
            pass
    fast, slow = results
    assert fast["ticks"] == slow["ticks"] == 5 and max(waits) > 1.0
    assert fast["brake_unit"] == slow["brake_unit"] and fast["stats"] == slow["stats"]


def test_lockstep_without_an_rcu_is_a_liveness_failure(buses):
    pb, _ = buses
    with pytest.raises(LockstepStalled, match="Sync 0"):
        run_plant(pb, None, "dlc", clock="lockstep", duration=0.05, lockstep_timeout=0.02)


def test_run_plant_real_clock_rtf(buses):
    pb, _ = buses
    res = run_plant(pb, None, "dlc", clock="real", duration=0.2)
    assert res["ticks"] == 20 and res["real_time_factor"] > 0   # reported, never asserted (machine load)
    assert "overruns" in res
