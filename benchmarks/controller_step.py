"""CPU time of one full RCU cycle, against the budget at 100 Hz and at 1 kHz.

One cycle = RX of 5 frames (Steering, Imu, WheelSpeeds, BrakeStatus, Sync) from a
python-can ``virtual`` bus, decode + E2E, validation, ZOH discretisation, Kalman
filter, rollover index, control law, allocation, and TX of 3 frames (BrakeCmd,
RcuStatus, RcuEstimate) -- ``Rcu.cycle(now)`` exactly as ``trike controller`` runs it.
The sensor node's own sends are outside the timed region. The sensor values carry one
LSB of alternating dither (a bit-identical stream is judged frozen and the RCU would time
its DEGRADED path); every recorded cycle must end ACTIVE. The garbage collector is
disabled as in ``run_controller`` (openpilot practice). Times are the thread's CPU
time (``time.thread_time_ns``), so other processes on the machine do not inflate
them; wall time is shown beside.

Variants, run side by side in one process (interleaved in rounds, so a change of
machine load hits all of them alike):

- bus: ``virtual`` (python-can's virtual channel, as in the sim/HIL; the RCU's end opened
  the way trike opens it, ``dbc.bus.open_bus`` -> ``dbc.virtual_bus.VirtualNode``, whose
  sends copy each frame without ``copy.deepcopy``; the sensor node is python-can's own
  ``VirtualBus``) and ``memory`` (a zero-cost driver: the RCU's own CPU time);
- codec: ``fast`` (dbc.codec's generated shift-and-mask path, the default) and
  ``cantools`` (``fast=False``: the cantools reference path the codec had before).

Then the in-cycle breakdown (stages timed inside real cycles; the timers' own cost
is calibrated and subtracted) and the stages alone (median of batches, best of 5).

    .venv/bin/python benchmarks/controller_step.py [--cycles 10000] [--law paper] [--json]
    .venv/bin/python benchmarks/controller_step.py --baseline main --rounds 3 --cycles 3000   # old vs new
"""
from __future__ import annotations

import argparse
import collections
import gc
import json
import math
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402
import numpy as np  # noqa: E402

from dbc.bus import open_bus  # noqa: E402
from dbc.secoc import CommandSigner, CommandVerifier, Key  # noqa: E402
from dbc.codec import FrameDecoder, FrameEncoder, load_contract  # noqa: E402
from firmware_py.bicycle_model import BicycleModel  # noqa: E402
from firmware_py.calibration import load_calibration  # noqa: E402
from firmware_py.input_validation import CONSUMED  # noqa: E402
from firmware_py.rcu import Rcu  # noqa: E402
from firmware_py.state_estimator import StateEstimator  # noqa: E402
from firmware_py.control_laws import LAW_NAMES

BUDGET_US = {"100 Hz": 10_000.0, "1 kHz": 1_000.0}
TARGET_P99_US = 200.0
VARIANTS = (("virtual", "fast"), ("memory", "fast"), ("virtual", "cantools"), ("memory", "cantools"))
tt = time.thread_time_ns


def pct(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(p * (len(s) - 1) + 0.5))]


class _MemoryBus(can.BusABC):
    """A bus driver that costs (almost) nothing: frames in a deque, sent frames counted.
    Shows the RCU's own CPU time without python-can's virtual-bus copy and queue."""

    def __init__(self) -> None:
        super().__init__(channel="memory")
        self.rx: collections.deque = collections.deque()
        self.sent = 0

    def send(self, msg, timeout=None) -> None:
        self.sent += 1

    def _recv_internal(self, timeout):
        return (self.rx.popleft() if self.rx else None), False


class _MemoryNode:
    def __init__(self, bus: _MemoryBus) -> None:
        self.bus = bus
        self._seen = 0

    def send(self, msg) -> None:
        self.bus.rx.append(msg)

    def recv(self, timeout=None):
        if self._seen < self.bus.sent:
            self._seen += 1
            return True
        return None

    def shutdown(self) -> None:
        pass


class Bench:
    """One RCU on one bus with one codec path, and the sensor node that feeds it."""

    def __init__(self, driver: str, codec: str, law: str) -> None:
        contract = load_contract()
        self.cal = cal = load_calibration()
        if driver == "virtual":
            ch = f"bench-step-{driver}-{codec}-{time.monotonic_ns()}"
            self.rcu_bus = open_bus("virtual", ch, receive_own_messages=False)   # trike's rule: VirtualNode
            self.node = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        else:
            self.rcu_bus = _MemoryBus()
            self.node = _MemoryNode(self.rcu_bus)
        key = Key.generate()   # SecOC: the cycle signs its BrakeCmd (a throwaway key; the bench is the brake unit)
        self.unit = CommandVerifier(key, contract)
        self.sync_id = contract["SecOcSync"].frame_id
        self.rcu = Rcu(self.rcu_bus, cal, law=law, rate_hz=100.0, contract=contract, key=key)
        if codec == "cantools":   # the reference path of the same codec (what the RCU used before)
            self.rcu._encoder = FrameEncoder(contract, fast=False)
            self.rcu._decoder = FrameDecoder(contract, consumed=CONSUMED, fast=False)
        self.enc = FrameEncoder(contract)
        self.gain = BicycleModel(cal.vehicle).steady_state_yaw_rate(1.0, 13.9)
        # one LSB (DBC resolution) of alternating dither: a real sensor is never noise-free, and
        # a bit-identical stream is rightly judged frozen (redundancy.py: DEGRADED, not the ACTIVE path)
        self.lsb = {sig: float(contract[msg].cantools_message.get_signal_by_name(sig).scale)
                    for msg, sig in (("Imu", "YawRate"), ("Imu", "AccelLat"), ("Steering", "SteerAngle"))}
        self.not_active = 0            # recorded cycles that ended outside ACTIVE
        self.k = 0
        self.cpu: list[float] = []    # thread CPU time per cycle, µs
        self.wall: list[float] = []   # wall time per cycle, µs (includes preemption)

    def run(self, n: int, record: bool = True) -> None:
        rcu, node, enc = self.rcu, self.node, self.enc
        for _ in range(n):
            k = self.k
            self.k += 1
            t = k * 0.01
            r = 0.2 * math.sin(2 * math.pi * 0.3 * t)
            v = 13.9
            left, right = rcu.last_demand
            d = k % 2
            lsb = self.lsb
            frames = [
                enc.encode("Steering", {"SteerAngle": r / self.gain + d * lsb["SteerAngle"], "SteerRate": 0.0},
                           timestamp=t),
                enc.encode("Imu", {"YawRate": r + d * lsb["YawRate"], "AccelLat": v * r + d * lsb["AccelLat"]},
                           timestamp=t),
                # rear wheels consistent with the yaw rate (the RCU cross-checks the gyro against them)
                enc.encode("WheelSpeeds", {"WheelSpeedFront": v, "WheelSpeedRearLeft": v - r * self.cal.vehicle.b_l,
                                           "WheelSpeedRearRight": v + r * self.cal.vehicle.b_r}, timestamp=t),
                enc.encode("BrakeStatus", {"PressureLeft": left, "PressureRight": right}, timestamp=t),
                enc.encode("Sync", {"SyncCounter": k % 65536, "SimTime": t}, timestamp=t),
            ]
            if k % 10 == 0:    # the brake unit's SecOcSync every 100 ms: a new epoch
                frames.insert(0, can.Message(arbitration_id=self.sync_id, data=self.unit.new_epoch(),
                                             is_extended_id=False, timestamp=t))
            for m in frames:
                node.send(m)
            c0, w0 = tt(), time.perf_counter_ns()
            rcu.cycle(t)
            w1, c1 = time.perf_counter_ns(), tt()
            got = 0
            while node.recv(timeout=0) is not None:
                got += 1
            assert got == 3, got
            if record:
                self.cpu.append((c1 - c0) / 1e3)
                self.wall.append((w1 - w0) / 1e3)
                if rcu.mode.name != "ACTIVE":
                    self.not_active += 1

    def check(self) -> None:
        assert self.rcu.mode.name == "ACTIVE" and self.not_active == 0, \
            (self.rcu.mode, self.not_active, self.rcu.reasons)
        assert self.rcu.frames_rejected == 0

    def close(self) -> None:
        self.rcu_bus.shutdown()
        self.node.shutdown()


def _summary(xs: list[float]) -> dict:
    return {"n": len(xs), "p50": pct(xs, 0.5), "p99": pct(xs, 0.99), "max": max(xs), "mean": statistics.fmean(xs)}


def full_cycles(n: int, law: str, variants=VARIANTS, rounds: int = 20) -> dict[str, dict]:
    """``n`` recorded cycles per variant, the variants interleaved in ``rounds`` rounds."""
    benches = {v: Bench(*v, law) for v in variants}
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for b in benches.values():
            b.run(200, record=False)       # warm-up: filter converged, mode ACTIVE, caches warm
        per = [n // rounds + (1 if i < n % rounds else 0) for i in range(rounds)]
        for m in per:
            for b in benches.values():
                b.run(m)
    finally:
        if gc_was:
            gc.enable()
    out = {}
    for (driver, codec), b in benches.items():
        b.check()
        out[f"{driver}/{codec}"] = dict(_summary(b.cpu), wall=_summary(b.wall))
        b.close()
    return out


def _timer_cost() -> float:
    """CPU µs a timed call reports for a function that does nothing: the timer and the
    wrapper's call into the function (subtracted from each timed call)."""
    acc = [0, 0]

    def noop(*a, **kw):
        return None

    def timed(*a, _f=noop, **kw):
        t0 = tt()
        try:
            return _f(*a, **kw)
        finally:
            acc[0] += tt() - t0
            acc[1] += 1
    best = math.inf
    for _ in range(5):
        acc[0] = acc[1] = 0
        for _ in range(5000):
            timed(1, 2)
        best = min(best, acc[0] / acc[1] / 1e3)
    return best


# stage -> the calls it times, as (path from the Rcu, method)
_STAGES = {
    "rx": [("", "_drain")],
    "recv": [("_bus", "recv")],
    "decode": [("_decoder", "decode")],
    "on_frame": [("_val", "on_frame")],
    "evaluate": [("_val", "evaluate")],
    "plausibility": [("_val", "plausibility")],
    "zoh": [("_model", "zoh")],
    "estimator": [("_est", "step")],
    "kalman": [("_est", "_advance")],
    "process": [("", "_process")],
    "tx": [("", "_transmit")],
    "encode": [("_encoder", "encode")],
    "sign": [("_signer", "sign")],
    "send": [("_bus", "send")],
}


def in_cycle_breakdown(n: int, law: str, driver: str = "virtual") -> tuple[list[tuple[str, float]], float]:
    """Mean thread-CPU µs per cycle of each stage, timed inside real cycles (fast codec).
    One stage is timed per pass (timers perturb what runs around them), each over ``n``
    cycles; the timer's own calibrated cost is subtracted."""
    b = Bench(driver, "fast", law)
    rcu = b.rcu
    cost = _timer_cost()
    gc_was = gc.isenabled()
    gc.disable()
    per: dict[str, float] = {}
    try:
        b.run(300, record=False)
        b.cpu.clear()
        b.run(n)
        whole = statistics.fmean(b.cpu)
        for label, calls in _STAGES.items():
            acc = [0, 0]
            undo = []
            for path, attr in calls:
                obj = rcu
                for part in filter(None, path.split(".")):
                    obj = getattr(obj, part)
                f = getattr(obj, attr)

                def timed(*a, _f=f, **kw):
                    t0 = tt()
                    try:
                        return _f(*a, **kw)
                    finally:
                        acc[0] += tt() - t0
                        acc[1] += 1
                setattr(obj, attr, timed)
                undo.append((obj, attr))
            b.run(100, record=False)
            acc[0] = acc[1] = 0
            b.run(n, record=False)
            for obj, attr in undo:
                delattr(obj, attr)     # back to the class's method
            per[label] = (acc[0] / 1e3 - acc[1] * cost) / n
    finally:
        if gc_was:
            gc.enable()
    b.check()
    b.close()
    top = ("rx", "process", "tx")
    proc_rest = per["process"] - sum(per[k] for k in ("on_frame", "evaluate", "plausibility", "zoh", "estimator"))
    rows = [
        ("RX: drain (bus recv x6, decode x5, bookkeeping)", per["rx"]),
        ("  bus recv x6 (python-can)", per["recv"]),
        ("  decode + E2E check x5", per["decode"]),
        ("validation: frames x5 (E2E, content, rate)", per["on_frame"]),
        ("validation: cycle (timeouts, stuck, brake faults)", per["evaluate"]),
        ("validation: yaw-rate plausibility", per["plausibility"]),
        ("ZOH discretisation (closed form)", per["zoh"]),
        ("state estimator step", per["estimator"]),
        ("  Kalman predict + update (traced from filterpy)", per["kalman"]),
        ("RI, supervisor, law, allocation, bookkeeping", proc_rest),
        ("TX: encode x3 + bus send x3", per["tx"]),
        ("  encode + E2E protect x3", per["encode"]),
        ("  SecOC sign BrakeCmd (freshness + AES-128-CMAC)", per["sign"]),
        ("  bus send x3 (python-can)", per["send"]),
        ("not attributed (whole - RX - process - TX; timer noise)", whole - sum(per[k] for k in top)),
        ("whole cycle (mean, untimed)", whole),
    ]
    return rows, cost


def stage(fn, n: int = 5000, repeats: int = 5) -> float:
    """Thread-CPU µs per call of ``fn()``: median over batches of 50, best of ``repeats``."""
    for _ in range(200):
        fn()
    best = math.inf
    for _ in range(repeats):
        out = []
        for _ in range(n // 50 // repeats or 1):
            t0 = tt()
            for _ in range(50):
                fn()
            out.append((tt() - t0) / 50 / 1e3)
        best = min(best, statistics.median(out))
    return best


def stages() -> list[tuple[str, float]]:
    contract = load_contract()
    cal = load_calibration()
    model = BicycleModel(cal.vehicle)
    est = StateEstimator(cal)
    est.step(0.01, 13.9, 0.01, 0.0, (0.1, 1.4), active=True)
    ch = f"bench-stage-{time.monotonic_ns()}"
    a = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    rows = []
    for codec in ("fast", "cantools"):
        fast = codec == "fast"
        enc = FrameEncoder(contract, fast=fast)
        dec = FrameDecoder(contract, consumed=CONSUMED, max_counter_jump=16, fast=fast)
        imus = [enc.encode("Imu", {"YawRate": 0.1 + 0.01 * i, "AccelLat": 1.4}) for i in range(16)]
        it = iter(range(1 << 62))
        rows.append((f"decode + E2E check, 1 frame ({codec})", stage(lambda: dec.decode(imus[next(it) & 15]))))
        rows.append((f"encode + E2E protect, 1 frame ({codec})",
                     stage(lambda: enc.encode("RcuStatus", {"RcuMode": 2, "RiControl": 0.1, "RcuFaults": 0,
                                                            "DeadlineMisses": 0, "FilterState": 0,
                                                            "ControlLaw": 1}))))
    imu = imus[0]
    signer = CommandSigner(Key.generate(), contract)
    signer.epoch = (1, 0)
    cmd = FrameEncoder(contract).encode("BrakeCmd", {"PressureDemandLeft": 40.0}).data

    def sign():
        signer.msg = 0
        return signer.sign(cmd)
    rows.append(("SecOC sign BrakeCmd (freshness + AES-128-CMAC)", stage(sign)))

    def send_recv():
        a.send(imu)
        b.recv(timeout=0)

    rows.append(("virtual bus send + recv, 1 frame (python-can)", stage(send_recv)))
    fast_a = open_bus("virtual", ch, receive_own_messages=False)

    def node_send_recv():
        fast_a.send(imu)
        b.recv(timeout=0)
        a.recv(timeout=0)      # the plain bus hears it too: keep its queue empty

    rows.append(("virtual bus send + recv, 1 frame (VirtualNode send, 2 receivers)", stage(node_send_recv)))
    rows.append(("virtual bus recv of an empty queue", stage(lambda: b.recv(timeout=0))))

    dm = model.discretize(13.9, 0.01)
    Q = est.process_noise(dm, 13.9)
    H = est.measurement_matrix(13.9)
    z = np.array([[0.1], [1.4]])
    kf = est.kf

    def filterpy_only():
        kf.predict(u=est._u, B=dm.Gamma, F=dm.Phi, Q=Q)
        kf.update(z, R=est._R, H=H)

    gen, Qt, Ht = est._fast, tuple(Q.ravel().tolist()), tuple(H.ravel().tolist())

    def generated_only():
        prior = gen.predict(*est.x, *est.P, *dm.raw[:8], 0.01, 0.0, *Qt)
        return gen.update(*prior, 0.1, 1.4, *Ht, *est._Rt)

    ref = StateEstimator(cal, fast=False)
    ref.step(0.01, 13.9, 0.01, 0.0, (0.1, 1.4), active=True)

    rows += [
        ("ZOH discretisation, closed form, scalars (zoh)", stage(lambda: model.zoh(13.9, 0.01))),
        ("ZOH discretisation, closed form, arrays", stage(lambda: model.discretize(13.9, 0.01))),
        ("ZOH discretisation, scipy expm (reference)", stage(lambda: model.discretize_expm(13.9, 0.01), 1000)),
        ("filterpy predict + update alone", stage(filterpy_only)),
        ("the same, traced from filterpy (kalman_scalar)", stage(generated_only)),
        ("state estimator step (incl. ZOH, Q, NIS)", stage(lambda: est.step(0.01, 13.9, 0.01, 0.0, (0.1, 1.4),
                                                                             active=True))),
        ("the same on filterpy (fast=False, the reference)",
         stage(lambda: ref.step(0.01, 13.9, 0.01, 0.0, (0.1, 1.4), active=True))),
    ]
    for bus in (a, b, fast_a):
        bus.shutdown()
    return rows


# --- old vs new: this bench on another revision's code, in alternating processes ----------

_AB_VARIANTS = (("virtual", "fast"), ("memory", "fast"))
_AB_CHILD = ("import json, runpy, sys; m = runpy.run_path(sys.argv[1]); "
             "print(json.dumps(m['full_cycles'](int(sys.argv[2]), sys.argv[3], variants=m['_AB_VARIANTS'])))")


def _cycles_in_process(bench: Path, n: int, law: str) -> dict:
    """:func:`full_cycles` (virtual and memory bus, fast codec) of the code next to
    ``bench`` (a copy of this file in that tree), in a fresh process."""
    out = subprocess.run([sys.executable, "-c", _AB_CHILD, str(bench), str(n), law],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def against_baseline(rev: str, rounds: int, n: int, law: str) -> list[dict]:
    """This tree and revision ``rev`` (exported with ``git archive``), each measured by
    this same bench (dither included) in its own process, alternating, ``rounds`` times."""
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(prefix="controller-step-") as tmp:
        tree = Path(tmp)
        archive = subprocess.run(["git", "-C", str(root), "archive", rev], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
        shutil.copy(__file__, tree / "benchmarks" / "_controller_step_ab.py")
        out = []
        for i in range(rounds):
            for label, bench in ((rev, tree / "benchmarks" / "_controller_step_ab.py"), ("this tree", Path(__file__))):
                load = _load()
                out.append({"round": i + 1, "code": label, "load": load, **_cycles_in_process(bench, n, law)})
    return out


def _print_against(rows: list[dict]) -> None:
    print(f"{'round':<7}{'code':<14}{'load':>6}" + "".join(f"{v + ' p50/p99/max us':>30}" for v, _ in _AB_VARIANTS))
    for r in rows:
        cells = "".join(f"{r[f'{v}/{c}']['p50']:>12.1f}{r[f'{v}/{c}']['p99']:>9.1f}{r[f'{v}/{c}']['max']:>9.1f}"
                        for v, c in _AB_VARIANTS)
        print(f"{r['round']:<7}{r['code'][:13]:<14}{r['load']:>6}{cells}")


def _load() -> str:
    try:
        return Path("/proc/loadavg").read_text().split()[0]
    except OSError:
        return "?"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=int, default=10_000, help="recorded cycles per variant")
    p.add_argument("--law", choices=LAW_NAMES, default="paper")
    p.add_argument("--json", action="store_true")
    p.add_argument("--baseline", metavar="REV", help="instead: full cycles of this tree against git revision REV, "
                   "alternating processes (each measured by this bench), --rounds times")
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    if args.baseline:
        rows = against_baseline(args.baseline, args.rounds, args.cycles, args.law)
        if args.json:
            print(json.dumps(rows))
        else:
            _print_against(rows)
        return 0
    load_before = _load()
    res = full_cycles(args.cycles, args.law)
    breakdown, timer_cost = in_cycle_breakdown(max(args.cycles // 4, 500), args.law)
    st = stages()
    main_v = res["virtual/fast"]
    if args.json:
        print(json.dumps({"full_cycle_us": main_v, "variants_us": res, "in_cycle_breakdown_us": dict(breakdown),
                          "stages_us": dict(st), "budget_us": BUDGET_US, "target_p99_us": TARGET_P99_US,
                          "timer_cost_us": timer_cost, "load": [load_before, _load()]}))
        return 0
    print(f"RCU full cycle (law={args.law}, {main_v['n']} cycles per variant, variants interleaved, gc off): "
          f"RX 5 frames .. TX 3 frames")
    print(f"{'bus':<9}{'codec':<10}{'p50 us':>9}{'p99 us':>9}{'max us':>9}{'mean us':>9}   (thread CPU time)")
    for name, r in res.items():
        bus, codec = name.split("/")
        print(f"{bus:<9}{codec:<10}{r['p50']:>9.1f}{r['p99']:>9.1f}{r['max']:>9.1f}{r['mean']:>9.1f}")
    w = main_v["wall"]
    print(f"wall time, virtual/fast: p50 {w['p50']:.1f}  p99 {w['p99']:.1f}  max {w['max']:.1f} us "
          f"(includes preemption; load {load_before} -> {_load()})")
    print()
    print(f"{'budget':<10}{'period us':>10}{'p50 %':>10}{'p99 %':>10}{'max %':>10}   (virtual/fast)")
    for name, b in BUDGET_US.items():
        print(f"{name:<10}{b:>10.0f}{100 * main_v['p50'] / b:>10.1f}{100 * main_v['p99'] / b:>10.1f}"
              f"{100 * main_v['max'] / b:>10.1f}")
    verdict = "meets" if main_v["p99"] <= TARGET_P99_US else "MISSES"
    print(f"\np99 {main_v['p99']:.1f} us {verdict} the {TARGET_P99_US:.0f} us target "
          f"(zero-cost bus: p99 {res['memory/fast']['p99']:.1f} us)")
    print(f"\nin-cycle breakdown, virtual bus, fast codec (mean thread-CPU us per cycle, one stage timed "
          f"per pass, {timer_cost:.2f} us per timed call subtracted):")
    for name, us in breakdown:
        print(f"  {name:<52}{us:>8.1f}")
    print("\nstages alone (median us per call, best of 5):")
    for name, us in st:
        print(f"  {name:<52}{us:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
