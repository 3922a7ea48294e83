"""Benchmark: real-time factor of the plant alone (no CAN) at 1 kHz, and the per-tick cost
of its CAN node (truth, sensors, encode + send on python-can's virtual bus).

    .venv/bin/python benchmarks/plant.py [--seconds 5] [--repeats 5] [--json]

Goal (issue 3): >= 20x real time on one core, i.e. <= 50 us of CPU per 1 ms physics step.

How it measures. CPU time of this process (time.process_time: the plant is single-
threaded, so other processes on a shared machine do not count, though they still slow
it through shared caches and clocks), and wall time beside it. The timed loop is exactly
``Plant._substep()`` repeated for ``--seconds`` of simulated time (hydraulics, steering,
RK4, contact events, statistics), on a fresh Plant each time. Both stepping paths are
timed in the same run, interleaved, and the best of ``--repeats`` is kept for each:
``reference`` = rk4_step(derivatives) + contact_events (the readable code),
``fast`` = plant_sim.fast_step (the default; the same numbers to the last bit, which the
benchmark also checks on the runs it times).

What limits it. The reference path is CPython's bytecode (~30 ns per floating-point
operation, ~1000 per step). The fast path is the same functions compiled by numba
(plant_sim/fast_step.py): what is left per step is the call into the compiled code
(unboxing the state and the parameter tuple, ~2 us) and the Plant's Python bookkeeping
around it (hydraulics, steering, statistics).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import timeit

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

CASES = (("dlc", 3.0), ("dlc", 3.5))     # no lift; lift + roll mode + touchdown
PATHS = ("reference", "fast")


def _run_plant(name: str, amp: float, seconds: float, fast: bool):
    from plant_sim.maneuvers import make_maneuver
    from plant_sim.simulation import Plant

    p = Plant(None, make_maneuver(name, amplitude_deg=amp), seed=0, fast=fast)
    n = int(round(seconds / p.dt))
    substep = p._substep
    c0, w0 = time.process_time(), time.perf_counter()
    while p.k < n:
        substep()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return p, cpu, wall


def bench_plant(seconds: float, repeats: int) -> dict:
    """Best-of-``repeats`` CPU and wall time per step, both paths interleaved."""
    best: dict[tuple[str, str], list[float]] = {}
    out: dict[str, dict] = {}
    for _ in range(repeats):
        for name, amp in CASES:
            final = {}
            for path in PATHS:
                p, cpu, wall = _run_plant(name, amp, seconds, path == "fast")
                b = best.setdefault((f"{name} {amp:g} deg", path), [float("inf"), float("inf")])
                b[0], b[1] = min(b[0], cpu), min(b[1], wall)
                final[path] = (p.x, p.events, p.outcome, p.k, p.t)
            key = f"{name} {amp:g} deg"
            ref, fast = final["reference"], final["fast"]
            out.setdefault(key, {})["identical"] = bool((ref[0] == fast[0]).all()) and ref[1:3] == fast[1:3]
            out[key]["sim_s"], out[key]["outcome"] = final["fast"][4], final["fast"][2]
            out[key]["_k"] = final["fast"][3]
    for (key, path), (cpu, wall) in best.items():
        k = out[key]["_k"]
        t = out[key]["sim_s"]
        out[key][path] = {"us_per_step_cpu": 1e6 * cpu / k, "us_per_step_wall": 1e6 * wall / k,
                          "rtf_cpu": t / cpu, "rtf_wall": t / wall}
    for v in out.values():
        del v["_k"]
        v["speedup_cpu"] = v["reference"]["us_per_step_cpu"] / v["fast"]["us_per_step_cpu"]
    return out


def bench_parts(repeats: int) -> dict:
    """One derivative evaluation, one reference RK4 step, one fast step (CPU, best of N)."""
    from plant_sim.dynamics import Inputs, ModelParams, contact_events, derivatives, initial_state
    from plant_sim.fast_step import make_step
    from plant_sim.integrator import rk4_step
    from plant_sim.params import load_vehicle

    mp = ModelParams.from_config(load_vehicle())
    x = initial_state(13.9, mp)
    x[1], x[2], x[12] = 0.1, 0.2, 2.0
    u = Inputs(0.02, 20.0, 20.0, 0.0, 5.0, 0)
    fast = make_step(mp, 0.001)
    n = 20000

    def best(f, k):
        return min(timeit.repeat(f, number=k, repeat=repeats, timer=time.process_time)) / k * 1e6

    def ref_step():
        contact_events(rk4_step(derivatives, x, u, mp, 0.001), 0, mp)

    return {"derivatives_us": best(lambda: derivatives(x, u, mp), n),
            "reference_step_us": best(ref_step, n // 4),
            "fast_step_us": best(lambda: fast(x, u), n // 4)}


def bench_node(ticks: int, repeats: int) -> dict:
    """Per control tick (10 ms): build + send the 8 frames, then advance 10 physics steps
    (brake unit + hydraulics + plant), for both stepping paths (best of N, CPU)."""
    import can

    from plant_sim.node import PlantNode

    res = {}
    for _ in range(repeats):
        for path in PATHS:
            bus = can.Bus(interface="virtual", channel="bench-plant", preserve_timestamps=True)
            sink = can.Bus(interface="virtual", channel="bench-plant", preserve_timestamps=True)
            try:
                node = PlantNode(bus, None, "dlc", seed=0)
                node.plant.fast = path == "fast"
                c0 = time.process_time()
                for _ in range(ticks):
                    node.frames()            # truth + sensors + encode, no send
                t_frames = time.process_time() - c0
                f0 = node.frames_sent
                t_pub = t_adv = 0.0
                for _ in range(ticks):       # a real tick: publish, drain, advance
                    c0 = time.process_time()
                    node.publish()
                    while sink.recv(timeout=0) is not None:
                        pass
                    c1 = time.process_time()
                    node.advance()
                    c2 = time.process_time()
                    t_pub += c1 - c0
                    t_adv += c2 - c1
                n_frames = node.frames_sent - f0
            finally:
                bus.shutdown()
                sink.shutdown()
            r = {"us_per_frame_build": 1e6 * t_frames / (ticks * 8),
                 "us_per_frame_publish": 1e6 * t_pub / n_frames, "us_per_tick_advance": 1e6 * t_adv / ticks,
                 "us_per_tick_total": 1e6 * (t_pub + t_adv) / ticks}
            old = res.get(path)
            res[path] = r if old is None else {k: min(old[k], r[k]) for k in r}
    for r in res.values():
        r["node_rtf_cpu"] = 1e4 / r["us_per_tick_total"]
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per plant run")
    ap.add_argument("--repeats", type=int, default=5, help="best of N (interleaved) against machine noise")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    res = {"plant": bench_plant(a.seconds, a.repeats), "parts": bench_parts(a.repeats),
           "node": bench_node(300, max(1, a.repeats // 2)), "load_avg": [load0, os.getloadavg()[0]],
           "cpus": os.cpu_count()}
    ok = min(v["fast"]["rtf_cpu"] for v in res["plant"].values()) >= 20.0
    res["goal_met"] = ok
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"plant alone, 1 kHz RK4, best of {a.repeats} (load average {load0:.2f} -> "
          f"{res['load_avg'][1]:.2f} on {res['cpus']} CPUs):")
    for k, v in res["plant"].items():
        for path in PATHS:
            r = v[path]
            print(f"  {k:<12} {path:<9} {r['us_per_step_cpu']:6.1f} us/step CPU -> x{r['rtf_cpu']:5.1f} real time "
                  f"(wall x{r['rtf_wall']:5.1f})")
        print(f"  {'':<12} fast/reference x{v['speedup_cpu']:.2f}, {v['outcome']}, "
              f"results {'identical' if v['identical'] else 'DIFFER'}")
    p = res["parts"]
    print(f"  parts: derivatives {p['derivatives_us']:.1f} us, reference step {p['reference_step_us']:.1f} us, "
          f"fast step {p['fast_step_us']:.1f} us (CPU)")
    for path in PATHS:
        n = res["node"][path]
        print(f"CAN node ({path}): {n['us_per_frame_build']:.1f} us/frame to build (truth, sensors, encode), "
              f"{n['us_per_frame_publish']:.1f} us/frame built + sent; advance {n['us_per_tick_advance']:.0f} us/tick; "
              f"whole tick {n['us_per_tick_total']:.0f} us -> x{n['node_rtf_cpu']:.1f} real time")
    print("goal >= 20x real time (fast path):", "met" if ok else "NOT met")
    return 0 if all(v["identical"] for v in res["plant"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
