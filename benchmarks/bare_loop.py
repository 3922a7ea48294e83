"""The floor under `trike timing --processes`: a bare Python loop, no CAN, no RCU.

A fixed-rate loop on the same scheduler and clock as the RCU (dbc.clock's
FixedRateScheduler on WallClock: sleep, then spin the last 0.2 ms) doing 0.2 ms of
busy work per cycle, in its own process beside N CPU-hog processes, once as an
ordinary process (SCHED_OTHER) and once with the real-time options of
firmware_py/realtime.py. What the RCU's figures add on top of these is what
python-can, the codec and the filter cost; what these figures themselves show
beyond facts.md's quiet-machine 0.6 / 1.9 / 3.8 us is the machine's load.

    .venv/bin/python benchmarks/bare_loop.py [--rate 100] [--duration 60] [--load 2] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

WORK_S = 2e-4


def child(rate: float, duration: float, realtime: bool) -> dict:
    import numpy as np

    from dbc.clock import FixedRateScheduler, WallClock
    from firmware_py.realtime import RealtimeOptions, apply_realtime, loop_gc

    opts = RealtimeOptions.deployed() if realtime else RealtimeOptions(gc_control=False)
    options = apply_realtime(opts)
    n = int(round(rate * duration))
    lat = np.full(n, np.nan)
    with loop_gc(opts):
        sched = FixedRateScheduler(WallClock(), 1.0 / rate, keep=2)
        sched.t0 += 0.05
        pc = time.perf_counter
        for i in range(n):
            sched.wait_next()
            lat[i] = sched.lateness[-1]
            end = pc() + WORK_S
            while pc() < end:
                pass
    us = lat * 1e6
    return {"options": options, "lateness_us": {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
                                               "max": float(us.max()), "n": n},
            "deadline_misses": sched.deadline_misses}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--load", type=int, default=2, help="CPU-hog processes beside the loop (default 2)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--child", choices=("other", "realtime"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.rate, args.duration, args.child == "realtime")))
        return 0
    from tools.bench.timing import CpuHogs

    out = {"rate_hz": args.rate, "duration_s": args.duration, "load_processes": args.load, "runs": {}}
    with CpuHogs(args.load):
        for kind in ("other", "realtime"):
            la = os.getloadavg()[0]
            r = subprocess.run([sys.executable, __file__, "--child", kind, "--rate", str(args.rate),
                                "--duration", str(args.duration)], capture_output=True, text=True, check=True)
            out["runs"][kind] = json.loads(r.stdout) | {"loadavg_before": round(la, 2),
                                                       "loadavg_after": round(os.getloadavg()[0], 2)}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"bare loop at {args.rate:g} Hz, {args.duration:g} s, 0.2 ms work per cycle, beside {args.load} CPU hog(s)")
    for kind, r in out["runs"].items():
        q = r["lateness_us"]
        print(f"  {kind:<9} lateness p50 / p99 / max {q['p50']:8.1f} / {q['p99']:8.1f} / {q['max']:8.1f} us, "
              f"missed {r['deadline_misses']}, load {r['loadavg_before']} -> {r['loadavg_after']}")
    print("  options (realtime): " + "; ".join(f"{k} {v}" for k, v in out["runs"]["realtime"]["options"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
