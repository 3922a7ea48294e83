"""Benchmark: real-time factor of the plant alone (no CAN) at 1 kHz, and the per-frame
cost of its CAN node (encode + send on python-can's virtual bus).

    .venv/bin/python benchmarks/plant.py [--seconds 5] [--json]

Reports CPU time (time.process_time) as well as wall time: on a shared machine wall
time also counts other processes. Goal (issue 3): >= 20x real time on one core.

What limits it (profiled): CPython bytecode, not maths. One derivative evaluation is
~10 us (three Magic-Formula tyres with combined slip, loads, roll, 15 states; the
same as the simpler sketch of facts.md), RK4 needs four (~40 us), and RK4's stage
arithmetic on 15-element float lists costs another ~12 us; contact events, hydraulics
and bookkeeping ~5 us. numpy is slower at this size. Ways past it: a compiled path
(numba, needs the dependency; tests would have to run both paths), or taking the
kinematics (psi, X, Y, which feed nothing back) out of the RK4 state.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import timeit

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def bench_plant(seconds: float) -> dict:
    from plant_sim.maneuvers import make_maneuver
    from plant_sim.simulation import Plant

    out = {}
    for name, amp in (("dlc", 3.0), ("dlc", 3.5)):   # no lift; lift + roll mode + touchdown
        p = Plant(None, make_maneuver(name, amplitude_deg=amp), seed=0)
        n = int(round(seconds / p.dt))
        c0, w0 = time.process_time(), time.perf_counter()
        while p.k < n:
            p._substep()
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        out[f"{name} {amp:g} deg"] = {"sim_s": p.t, "us_per_step_cpu": 1e6 * cpu / p.k, "us_per_step_wall": 1e6 * wall / p.k,
                     "rtf_cpu": p.t / cpu, "rtf_wall": p.t / wall, "outcome": p.outcome}
    return out


def bench_parts() -> dict:
    from plant_sim.dynamics import Inputs, ModelParams, derivatives, initial_state
    from plant_sim.integrator import rk4_step
    from plant_sim.params import load_vehicle

    mp = ModelParams.from_config(load_vehicle())
    x = initial_state(13.9, mp)
    x[1], x[2], x[12] = 0.1, 0.2, 2.0
    u = Inputs(0.02, 20.0, 20.0, 0.0, 5.0, 0)
    n = 20000

    def best(f, k):
        return min(timeit.repeat(f, number=k, repeat=5, timer=time.process_time)) / k * 1e6

    return {"derivatives_us": best(lambda: derivatives(x, u, mp), n),
            "rk4_step_us": best(lambda: rk4_step(derivatives, x, u, mp, 0.001), n // 4)}


def bench_node(ticks: int) -> dict:
    import can

    from plant_sim.node import PlantNode

    bus = can.Bus(interface="virtual", channel="bench-plant", preserve_timestamps=True)
    sink = can.Bus(interface="virtual", channel="bench-plant", preserve_timestamps=True)
    try:
        node = PlantNode(bus, None, "dlc", seed=0)
        c0 = time.process_time()
        f0 = node.frames_sent
        for _ in range(ticks):
            node.frames()            # truth + sensors + encode, no send
        t_frames = time.process_time() - c0
        c0 = time.process_time()
        for _ in range(ticks):
            node.publish()
            while sink.recv(timeout=0) is not None:
                pass
        t_pub = time.process_time() - c0
        n_frames = node.frames_sent - f0
        c0 = time.process_time()
        for _ in range(ticks):
            node.advance()
        t_adv = time.process_time() - c0
    finally:
        bus.shutdown()
        sink.shutdown()
    per_tick = (t_pub + t_adv) / ticks
    return {"frames_per_tick": 8, "us_per_frame_build": 1e6 * t_frames / (ticks * 8),
            "us_per_frame_publish": 1e6 * t_pub / n_frames, "us_per_tick_advance": 1e6 * t_adv / ticks,
            "us_per_tick_total": 1e6 * per_tick, "node_rtf_cpu": 0.01 / per_tick}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per plant run")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = {"plant": bench_plant(a.seconds), "parts": bench_parts(), "node": bench_node(300),
           "load_avg": os.getloadavg()[0]}
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"plant alone, 1 kHz RK4 (load average {res['load_avg']:.2f}):")
    for k, v in res["plant"].items():
        print(f"  {k:<12} {v['us_per_step_cpu']:6.1f} us/step CPU -> x{v['rtf_cpu']:5.1f} real time "
              f"(wall x{v['rtf_wall']:5.1f}), {v['outcome']}")
    p = res["parts"]
    print(f"  derivatives {p['derivatives_us']:.1f} us, rk4_step {p['rk4_step_us']:.1f} us (CPU, best of 5)")
    n = res["node"]
    print(f"CAN node: {n['us_per_frame_build']:.1f} us/frame to build (truth, sensors, encode), "
          f"{n['us_per_frame_publish']:.1f} us/frame built + sent; advance {n['us_per_tick_advance']:.0f} us/tick; "
          f"whole tick {n['us_per_tick_total']:.0f} us -> x{n['node_rtf_cpu']:.1f} real time")
    ok = min(v["rtf_cpu"] for v in res["plant"].values()) >= 20.0
    print("goal >= 20x real time:", "met" if ok else "NOT met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
