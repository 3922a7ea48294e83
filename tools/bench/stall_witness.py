"""A witness beside the RCU: a bare loop on the other CPU that notes when it, too, stalled.

``python -m tools.bench.stall_witness --cpu 0 --duration 70 --out W.npz`` sleeps to
absolute deadlines at ``--rate`` (1 kHz) with no work and no spin (SCHED_FIFO one below
the RCU's, pinned to ``--cpu``, 1 ns timer slack, gc frozen: ~1-2 % of that CPU), and
keeps every wake-up later than ``--threshold-us`` (epoch time and lateness). Nothing in
it uses CAN, the codec or the RCU: when it stalls in the same window as a missed
deadline of the RCU on the other CPU, the stall was the guest's or the host's, not the
RCU's code (``trike timing --processes --witness``).
"""
from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

import numpy as np

FIFO_BELOW_RCU = 1        # its priority is the RCU's minus this
MAX_STALLS = 100_000


def run(rate: float, duration: float, threshold: float, stop: list[bool] | None = None) -> dict[str, np.ndarray]:
    """Wake-ups later than ``threshold`` s over ``duration`` s at ``rate`` Hz (or until
    ``stop[0]`` is set: SIGINT, the orchestrator's polite stop)."""
    from dbc.clock import FixedRateScheduler, WallClock

    at, late = np.full(MAX_STALLS, np.nan), np.full(MAX_STALLS, np.nan)
    sched = FixedRateScheduler(WallClock(spin=0.0), 1.0 / rate, keep=2)
    n, j = int(round(rate * duration)), 0
    epoch = time.time
    stop = stop or [False]
    for _ in range(n):
        if stop[0]:
            break
        sched.wait_next()
        lat = sched.lateness[-1]
        if lat > threshold and j < MAX_STALLS:
            at[j], late[j] = epoch(), lat
            j += 1
    return {"woke_at_epoch": at[:j], "lateness": late[:j], "deadline_misses": np.array(sched.deadline_misses),
            "wakeups": np.array(sched.ticks)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.stall_witness", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cpu", type=int, required=True)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--threshold-us", type=float, default=300.0,
                   help="note wake-ups later than this (default 300 us; its usual lateness is tens of us)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    from firmware_py.realtime import FIFO_PRIORITY, RealtimeOptions, apply_realtime, loop_gc

    opts = RealtimeOptions(fifo=FIFO_PRIORITY - FIFO_BELOW_RCU, cpu=args.cpu, timer_slack_ns=1)
    options = apply_realtime(opts)
    stop = [False]
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__(0, True))
    with loop_gc(opts):
        res = run(args.rate, args.duration, args.threshold_us * 1e-6, stop)
    np.savez(args.out, **res, options=np.array(list(options.items())))
    print(f"witness: {res['lateness'].size} wake-ups later than {args.threshold_us:g} us of {int(res['wakeups'])}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
