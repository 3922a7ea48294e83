"""The RCU as a measured real-time process, for ``trike timing --processes``.

``python -m tools.bench.timing_node --rate 100 --duration 60 --realtime --samples F``
builds the RCU (imports, calibration, codec, bus: all of start-up), applies the
real-time options (:mod:`firmware_py.realtime`, each reported applied or refused),
listens to the plant's first Syncs to find its tick grid (:func:`plant_grid`) and then runs
``Rcu.cycle(now)`` on a :class:`dbc.clock.FixedRateScheduler` for ``duration`` s, its phase
locked to that grid plus a phase (:mod:`tools.bench.cycle_phase`: from the delays of the Syncs
it listened to, re-estimated in the loop; or ``--phase-us``), so that the plant's frames of a
tick are in just before the cycle that uses them. It measures each cycle where it happens -- wake-up lateness,
thread CPU time, wall time, the start on the bus clock -- into arrays allocated
before the loop (the loop allocates nothing that lives), samples its own RSS, and
writes the samples to ``--samples`` (``.npz``) and one JSON line to stdout.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from firmware_py.realtime import RealtimeOptions, add_realtime_arguments, apply_realtime, loop_gc, options_from_args
from tools.bench.cycle_phase import RETUNE_EVERY, PhaseChoice, PhaseTracker, first_slot, plant_grid
from tools.bench.process_group import rss_bytes
from tools.bench.stall_probe import END, WAKE, StallProbe, miss_report, steal_summary

SYNC_WAIT_S = 120.0     # the plant may take long to start (20-40x longer in the emulated VM)
GRID_SYNCS = 50         # Syncs listened to before the loop starts, to find the plant's grid and its jitter...
GRID_LISTEN_S = 3.0     # ...and for at least this long (300 Syncs at 100 Hz: the phase's quantile needs them),
GRID_SKIP_S = 1.0       # after the plant's first second (its first ticks pay first-call costs)
WARMUP_S = 0.5          # s of cycles on the schedule before the measured loop (the first pays first-call costs)


def _sync_arrivals(bus, sync_id: int, n: int, timeout: float, min_s: float = 0.0, skip_s: float = 0.0) -> list[float]:
    """Arrival times (``time.monotonic`` s) of ``n`` Sync frames on the bus (and of all that
    come within ``min_s`` s, if that is more), after those of the first ``skip_s`` s from
    the first one (the plant's first ticks pay its first-call costs: not its jitter)."""
    end = time.monotonic() + timeout
    out: list[float] = []
    first = None
    while first is None or len(out) < n or time.monotonic() < first + skip_s + min_s:
        if time.monotonic() >= end:
            raise TimeoutError(f"the plant sent {len(out)} of {n} Syncs within {timeout:g} s")
        m = bus.recv(timeout=0.05)
        if m is not None and m.arbitration_id == sync_id and not m.is_error_frame:
            # the bus stamps arrival (the kernel's receive time) on the epoch clock; move it onto the monotonic one
            t = time.monotonic() - max(0.0, time.time() - float(m.timestamp))
            first = t if first is None else first
            if t >= first + skip_s:
                out.append(t)
    return out


def watch_syncs(bus, sync_id: int, tracker: PhaseTracker) -> None:
    """Every Sync the RCU reads from now on adds its delay to ``tracker`` (the bus's
    ``recv`` wrapped: ~0.3 us a frame, nothing kept)."""
    inner, epoch, mono = bus.recv, time.time, time.monotonic

    def recv(timeout=None):
        m = inner(timeout)
        if m is not None and m.arbitration_id == sync_id:
            tracker.add(float(m.timestamp) - epoch() + mono())
        return m
    bus.recv = recv


class LoopSamples:
    """Per-cycle figures in arrays allocated (and touched) before the loop."""

    def __init__(self, n: int) -> None:
        self.lateness = np.full(n, np.nan)   # s, woke - deadline
        self.cpu = np.full(n, np.nan)        # s, thread CPU time of rcu.cycle
        self.wall = np.full(n, np.nan)       # s, wall time of rcu.cycle
        self.starts = np.full(n, np.nan)     # time.time() at each cycle start (the bus's clock)
        self.n = 0

    def trimmed(self) -> dict[str, np.ndarray]:
        n = self.n
        return {"lateness": self.lateness[:n], "cpu": self.cpu[:n], "wall": self.wall[:n], "starts": self.starts[:n]}


def warm_up_cycles(rcu, period: float, t0: float, n: int) -> dict:
    """``n`` cycles on the loop's schedule from ``t0`` (monotonic), before the measured loop:
    the RCU's first cycles pay first-call costs (measured here: the first one 2.0 ms of CPU
    and 94 page faults, against 0.16 ms at p50) that are start-up, not the loop's timing.
    Reported, with their missed deadlines; the gc then freezes what they allocated."""
    from dbc.clock import FixedRateScheduler, WallClock

    sched = FixedRateScheduler(WallClock(), period, t0=t0, keep=2)
    cpu = []
    for _ in range(n):
        t = sched.wait_next()
        c0 = time.thread_time()
        rcu.cycle(t)
        cpu.append(time.thread_time() - c0)
    return {"cycles": n, "deadline_misses": sched.deadline_misses,
            "cpu_us": [round(c * 1e6, 1) for c in cpu[:3]] + ([round(max(cpu[3:]) * 1e6, 1)] if n > 3 else []),
            "note": "the first three cycles' CPU and the most of the rest; not in the loop's figures"}


def measured_loop(rcu, rate_hz: float, duration: float, t0: float | None = None,
                  stop: threading.Event | None = None, rss_every: float = 1.0,
                  tracker: PhaseTracker | None = None) -> dict:
    """``rcu.cycle`` at ``rate_hz`` for ``duration`` s from ``t0`` (monotonic), measured.

    Returns the samples (arrays), the scheduler's counts, what the stall probe saw
    (:class:`tools.bench.stall_probe.StallProbe`) and this process's RSS sampled every
    ``rss_every`` s of loop time (between cycles, after the cycle's work). With a
    ``tracker`` the phase is re-estimated every ``RETUNE_EVERY`` s (the scheduler's grid
    moves by the bounded step it returns)."""
    from dbc.clock import FixedRateScheduler, WallClock

    n = int(round(duration * rate_hz))
    s = LoopSamples(n)
    probe = StallProbe(n, int(duration / rss_every) + 2)
    if t0 is not None:   # the arrays above (MB, faulted in under mlockall) can take longer than a period:
        t0 = first_slot(t0, 0.0, 1.0 / rate_hz, time.monotonic())   # start on the next slot of the same grid
    sched = FixedRateScheduler(WallClock(), 1.0 / rate_hz, t0=t0, keep=2)
    thread_time, perf, epoch, mono = time.thread_time, time.perf_counter, time.time, time.monotonic
    end = sched.deadline(n)
    lat, cpu, wall, starts = s.lateness, s.cpu, s.wall, s.starts
    next_rss, next_tune, misses, i = sched.t0, sched.t0 + RETUNE_EVERY, 0, 0
    while i < n and not (stop is not None and stop.is_set()):
        t = sched.wait_next()
        if t >= end:
            break
        lat[i] = sched.lateness[-1]
        probe.take(i, WAKE, sched.deadline_misses != misses)
        misses = sched.deadline_misses
        rcu.report_deadline_misses(misses)
        c0, w0 = thread_time(), perf()
        starts[i] = epoch()
        rcu.cycle(t)
        cpu[i] = thread_time() - c0
        wall[i] = perf() - w0
        probe.take(i, END)
        i += 1
        if t >= next_rss:
            probe.second(mono() - sched.t0)
            next_rss += rss_every
        if tracker is not None and t >= next_tune:
            sched.t0 += tracker.retune(t - sched.t0)   # the grid moves: the next deadline with it
            next_tune += RETUNE_EVERY
    s.n = i
    # the last tick's lateness belongs to no cycle (it is the wake-up that ended the loop)
    return {"samples": s.trimmed(), "deadline_misses": sched.deadline_misses, "skipped": sched.skipped,
            "ticks": sched.ticks, "probe": probe}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.timing_node", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    from dbc.bus import add_bus_arguments
    add_bus_arguments(p)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--law", default="paper")
    p.add_argument("--phase-us", type=float, default=None,
                   help="cycle k starts this long after the plant's tick k (default: measured from the Syncs' "
                        "delays, tools/bench/cycle_phase.py, and re-estimated in the loop)")
    p.add_argument("--no-phase-retune", action="store_true", help="keep the measured phase for the whole run")
    p.add_argument("--samples", type=Path, required=True, help=".npz file for the per-cycle samples")
    p.add_argument("--ready-file", type=Path, default=None)
    from dbc.secoc import add_key_argument
    add_key_argument(p)
    add_realtime_arguments(p, "this process")
    args = p.parse_args(argv)
    opts: RealtimeOptions = options_from_args(args)

    from dbc.bus import open_bus
    from dbc.codec import load_contract
    from dbc.secoc import SYNC, node_key
    from firmware_py.calibration import load_calibration
    from firmware_py.input_validation import CONSUMED
    from firmware_py.rcu import Rcu

    key = node_key(args.key, None, "for the timing node")
    contract = load_contract()
    bus = open_bus(args.interface, args.channel, consumed_ids=contract.ids(list(CONSUMED) + [SYNC]))
    out: dict = {"pid": os.getpid(), "bus": bus.trike_bus.describe(),
                 "receive_filter": getattr(bus, "kernel_filter", "kernel (SocketCAN)" if bus.trike_bus.interface ==
                                           "socketcan" else "none"), "error": ""}
    try:
        rcu = Rcu(bus, load_calibration(), law=args.law, rate_hz=args.rate, contract=contract, key=key)
        out["options"] = apply_realtime(opts)     # start-up done: now the process becomes real-time
        out["rss_after_startup"] = rss_bytes()
        if args.ready_file:
            args.ready_file.write_text(f"{os.getpid()}\n")
        period, sync_id = 1.0 / args.rate, contract["Sync"].frame_id
        arrivals = _sync_arrivals(bus, sync_id, GRID_SYNCS, SYNC_WAIT_S, min_s=GRID_LISTEN_S,
                                  skip_s=GRID_SKIP_S)
        grid = plant_grid(arrivals, period)
        choice = (PhaseChoice.measured(arrivals, grid, period) if args.phase_us is None
                  else PhaseChoice.fixed(args.phase_us * 1e-6, arrivals, grid, period))
        tracker = PhaseTracker(choice, grid, period, enabled=args.phase_us is None and not args.no_phase_retune)
        watch_syncs(bus, sync_id, tracker)
        with loop_gc(opts):    # collected and frozen first: the warm-up settles the allocator, not a collection
            out["warmup"] = warm_up_cycles(rcu, period, first_slot(grid, choice.phase, period, time.monotonic()),
                                           int(round(WARMUP_S * args.rate)))
            res = measured_loop(rcu, args.rate, args.duration, tracker=tracker,
                                t0=first_slot(grid, tracker.phase, period, time.monotonic()))
        res["probe"].close()
        probe = res["probe"].arrays(res["samples"]["cpu"].size)
        np.savez(args.samples, rss_t=probe["sec_t"], rss=probe["rss"], **res["samples"],
                 **{f"probe_{k}": v for k, v in probe.items()})
        out.update({k: res[k] for k in ("deadline_misses", "skipped", "ticks")})
        out["phase"] = choice.describe(period) | tracker.describe()
        out["grid_epoch"] = grid + time.time() - time.monotonic()   # the plant's tick grid as the RCU found it
        out["misses"] = miss_report(res["samples"], probe, period, opts.cpu)
        out["steal"] = steal_summary(probe)
        out["cycles"] = int(res["samples"]["cpu"].size)
        out["rcu"] = {k: v for k, v in rcu.summary().items() if k in ("mode", "faults", "counters", "frames_rejected",
                                                                      "last_error", "filter_state")}
    except Exception as exc:   # one line, and the orchestrator stops the others
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        bus.shutdown()
    print(json.dumps(out, default=str))
    return 1 if out["error"] else 0


if __name__ == "__main__":
    sys.exit(main())
