"""CPU time of one full RCU cycle, against the budget at 100 Hz and at 1 kHz.

One cycle = RX of 5 frames (Steering, Imu, WheelSpeeds, BrakeStatus, Sync) from a
python-can ``virtual`` bus, decode + E2E, validation, ZOH discretisation, Kalman
filter, rollover index, control law, allocation, and TX of 3 frames (BrakeCmd,
RcuStatus, RcuEstimate) -- ``Rcu.cycle(now)`` exactly as ``trike controller`` runs it.
The sensor node's own sends are outside the timed region. The garbage collector is
disabled as in ``run_controller`` (openpilot practice). Times are the thread's CPU
time (``time.thread_time_ns``), so other processes on the machine do not inflate
them; wall time is shown beside. Then the stages alone.

    .venv/bin/python benchmarks/controller_step.py [--cycles 10000] [--law paper] [--json]
"""
from __future__ import annotations

import argparse
import collections
import gc
import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402
import numpy as np  # noqa: E402

from dbc.codec import FrameDecoder, FrameEncoder, load_contract  # noqa: E402
from firmware_py.bicycle_model import BicycleModel  # noqa: E402
from firmware_py.calibration import load_calibration  # noqa: E402
from firmware_py.input_validation import CONSUMED  # noqa: E402
from firmware_py.rcu import Rcu  # noqa: E402
from firmware_py.state_estimator import StateEstimator  # noqa: E402

BUDGET_US = {"100 Hz": 10_000.0, "1 kHz": 1_000.0}
TARGET_P99_US = 200.0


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


def full_cycle(n: int, law: str, driver: str = "virtual") -> dict:
    contract = load_contract()
    cal = load_calibration()
    ch = f"bench-step-{time.monotonic_ns()}"
    if driver == "virtual":
        rcu_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        node = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    else:
        rcu_bus = _MemoryBus()
        node = _MemoryNode(rcu_bus)
    rcu = Rcu(rcu_bus, cal, law=law, rate_hz=100.0, contract=contract)
    enc = FrameEncoder(contract)
    gain = BicycleModel(cal.vehicle).steady_state_yaw_rate(1.0, 13.9)
    times: list[float] = []     # thread CPU time, µs
    walls: list[float] = []     # wall time, µs (includes preemption by other processes)
    warm = 200
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for k in range(n + warm):
            t = k * 0.01
            r = 0.2 * math.sin(2 * math.pi * 0.3 * t)
            v = 13.9
            left, right = rcu.last_demand
            frames = [
                enc.encode("Steering", {"SteerAngle": r / gain, "SteerRate": 0.0}, timestamp=t),
                enc.encode("Imu", {"YawRate": r, "AccelLat": v * r}, timestamp=t),
                enc.encode("WheelSpeeds", {"WheelSpeedFront": v, "WheelSpeedRearLeft": v,
                                           "WheelSpeedRearRight": v}, timestamp=t),
                enc.encode("BrakeStatus", {"PressureLeft": left, "PressureRight": right}, timestamp=t),
                enc.encode("Sync", {"SyncCounter": k % 65536, "SimTime": t}, timestamp=t),
            ]
            for m in frames:
                node.send(m)
            c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
            rcu.cycle(t)
            w1, c1 = time.perf_counter_ns(), time.thread_time_ns()
            dt, dw = (c1 - c0) / 1e3, (w1 - w0) / 1e3
            got = 0
            while node.recv(timeout=0) is not None:
                got += 1
            assert got == 3, got
            if k >= warm:
                times.append(dt)
                walls.append(dw)
    finally:
        if gc_was:
            gc.enable()
        rcu_bus.shutdown()
        node.shutdown()
    assert rcu.mode.name == "ACTIVE", (rcu.mode, rcu.reasons)
    assert rcu.frames_rejected == 0
    return {"n": len(times), "p50": pct(times, 0.5), "p99": pct(times, 0.99), "max": max(times),
            "mean": statistics.fmean(times),
            "wall": {"p50": pct(walls, 0.5), "p99": pct(walls, 0.99), "max": max(walls)}}


def stage(fn, n: int = 5000) -> float:
    """Median thread-CPU µs of ``fn()`` over n calls, batches of 50."""
    for _ in range(200):
        fn()
    out = []
    for _ in range(n // 50):
        t0 = time.thread_time_ns()
        for _ in range(50):
            fn()
        out.append((time.thread_time_ns() - t0) / 50 / 1e3)
    return statistics.median(out)


def stages() -> list[tuple[str, float]]:
    contract = load_contract()
    cal = load_calibration()
    enc = FrameEncoder(contract)
    model = BicycleModel(cal.vehicle)
    est = StateEstimator(cal)
    est.step(0.01, 13.9, 0.01, 0.0, (0.1, 1.4), active=True)
    imu = enc.encode("Imu", {"YawRate": 0.1, "AccelLat": 1.4})
    dec = FrameDecoder(contract, consumed=CONSUMED, max_counter_jump=16)
    ch = f"bench-stage-{time.monotonic_ns()}"
    a = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)

    def send_recv():
        a.send(imu)
        b.recv(timeout=0)

    dm = model.discretize(13.9, 0.01)
    Q = est.process_noise(dm, 13.9)
    H = est.measurement_matrix(13.9)
    z = np.array([[0.1], [1.4]])
    kf = est.kf

    def filterpy_only():
        kf.predict(u=est._u, B=dm.Gamma, F=dm.Phi, Q=Q)
        kf.update(z, R=est._R, H=H)

    rows = [
        ("decode + E2E check, 1 frame", stage(lambda: dec.decode(imu))),
        ("encode + E2E protect, 1 frame", stage(lambda: enc.encode("RcuStatus", {"RiControl": 0.1}))),
        ("virtual bus send + recv, 1 frame", stage(send_recv)),
        ("ZOH discretisation, closed form", stage(lambda: model.discretize(13.9, 0.01))),
        ("ZOH discretisation, scipy expm (reference)", stage(lambda: model.discretize_expm(13.9, 0.01), 1000)),
        ("filterpy predict + update alone", stage(filterpy_only)),
        ("state estimator step (incl. ZOH, Q, NIS)", stage(lambda: est.step(0.01, 13.9, 0.01, 0.0, (0.1, 1.4),
                                                                             active=True))),
    ]
    a.shutdown()
    b.shutdown()
    return rows


def _load() -> str:
    try:
        return Path("/proc/loadavg").read_text().split()[0]
    except OSError:
        return "?"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=int, default=10_000)
    p.add_argument("--law", choices=("paper", "threshold", "off"), default="paper")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    res = full_cycle(args.cycles, args.law)
    mem = full_cycle(args.cycles, args.law, driver="memory")
    st = stages()
    if args.json:
        print(json.dumps({"full_cycle_us": res, "full_cycle_memory_bus_us": mem, "stages_us": dict(st),
                          "budget_us": BUDGET_US, "target_p99_us": TARGET_P99_US}))
        return 0
    print(f"RCU full cycle (law={args.law}, {res['n']} cycles, gc off): RX 5 frames .. TX 3 frames")
    print(f"{'':<10}{'p50 us':>10}{'p99 us':>10}{'max us':>10}")
    print(f"{'CPU':<10}{res['p50']:>10.1f}{res['p99']:>10.1f}{res['max']:>10.1f}   (thread CPU time)")
    w = res["wall"]
    print(f"{'wall':<10}{w['p50']:>10.1f}{w['p99']:>10.1f}{w['max']:>10.1f}   (includes preemption; load "
          f"{_load()})")
    print()
    print(f"{'budget':<10}{'period us':>10}{'p50 %':>10}{'p99 %':>10}{'max %':>10}")
    for name, b in BUDGET_US.items():
        print(f"{name:<10}{b:>10.0f}{100 * res['p50'] / b:>10.1f}{100 * res['p99'] / b:>10.1f}"
              f"{100 * res['max'] / b:>10.1f}")
    verdict = "meets" if res["p99"] <= TARGET_P99_US else "MISSES"
    print(f"\np99 {res['p99']:.1f} us {verdict} the {TARGET_P99_US:.0f} us target")
    print(f"same cycle on a zero-cost bus driver (no virtual-bus copy/queue): CPU p50 {mem['p50']:.1f} "
          f"p99 {mem['p99']:.1f} max {mem['max']:.1f} us")
    print("\nstages (median us per call):")
    for name, us in st:
        print(f"  {name:<46}{us:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
