"""The RCU as a measured real-time process, for ``trike timing --processes``.

``python -m tools.bench.timing_node --rate 100 --duration 60 --realtime --samples F``
builds the RCU (imports, calibration, codec, bus: all of start-up), applies the
real-time options (:mod:`firmware_py.realtime`, each reported applied or refused),
listens to the plant's first Syncs to find its tick grid (:func:`plant_grid`) and then runs
``Rcu.cycle(now)`` on a :class:`dbc.clock.FixedRateScheduler` for ``duration`` s, its phase
locked to that grid plus ``--phase-us`` (the plant publishes a period's frames just before the
cycle that uses them). It measures each cycle where it happens -- wake-up lateness,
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
from tools.bench.process_group import rss_bytes

SYNC_WAIT_S = 120.0     # the plant may take long to start (20-40x longer in the emulated VM)
GRID_SYNCS = 50         # Syncs listened to before the loop starts, to find the plant's grid


def _sync_arrivals(bus, sync_id: int, n: int, timeout: float) -> list[float]:
    """Arrival times (``time.monotonic`` s) of the next ``n`` Sync frames on the bus."""
    end = time.monotonic() + timeout
    out: list[float] = []
    while len(out) < n:
        if time.monotonic() >= end:
            raise TimeoutError(f"the plant sent {len(out)} of {n} Syncs within {timeout:g} s")
        m = bus.recv(timeout=0.05)
        if m is not None and m.arbitration_id == sync_id and not m.is_error_frame:
            # the bus stamps arrival on the epoch clock; move it onto the monotonic one
            out.append(time.monotonic() - max(0.0, time.time() - float(m.timestamp)))
    return out


def plant_grid(arrivals: list[float], period: float) -> float:
    """A time on the plant's tick grid, from Sync arrivals: the least late one. A Sync is
    never early, only late (the plant was pre-empted, or its first tick paid first-call
    costs), so the least late one marks the grid best; locking on the first alone kept
    its lateness as a standing phase error (measured: 2.2 ms of data age at p50 with a
    0.5 ms phase).

    Which one is least late is read on the circle of phases (arrival modulo the period):
    the grid is where the lateness begins, just after the widest empty arc. Taking the
    smallest phase in [-period/2, period/2) instead mistook a Sync more than half a period
    late for an early one (beside two CPU hogs the plant's wake-ups are up to a few ms
    late: measured 6.4 ms of standing data age at 100 Hz)."""
    t0 = arrivals[0]
    phases = sorted((t - t0) % period for t in arrivals)
    gaps = [(phases[0] + period - phases[-1], phases[0])]          # the arc across the wrap
    gaps += [(b - a, b) for a, b in zip(phases, phases[1:])]
    return t0 + max(gaps)[1]


def wait_plant_grid(bus, sync_id: int, period: float, n: int, timeout: float) -> float:
    """Listen to ``n`` Syncs; a time on the plant's grid (monotonic s)."""
    return plant_grid(_sync_arrivals(bus, sync_id, n, timeout), period)


def first_slot(t_sync: float, phase: float, period: float, now: float | None = None) -> float:
    """The first cycle start ``t_sync + phase + j * period`` (j >= 0) still ahead of now:
    the loop keeps the plant's phase and does not begin with a missed deadline."""
    now = time.monotonic() if now is None else now
    t0 = t_sync + phase
    if t0 <= now:
        t0 += (int((now - t0) // period) + 1) * period
    return t0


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


def measured_loop(rcu, rate_hz: float, duration: float, t0: float | None = None,
                  stop: threading.Event | None = None, rss_every: float = 1.0) -> dict:
    """``rcu.cycle`` at ``rate_hz`` for ``duration`` s from ``t0`` (monotonic), measured.

    Returns the samples (arrays), the scheduler's counts and this process's RSS sampled
    every ``rss_every`` s of loop time (between cycles, after the cycle's work)."""
    from dbc.clock import FixedRateScheduler, WallClock

    n = int(round(duration * rate_hz))
    s = LoopSamples(n)
    rss_t, rss_v = np.full(int(duration / rss_every) + 2, np.nan), np.full(int(duration / rss_every) + 2, np.nan)
    sched = FixedRateScheduler(WallClock(), 1.0 / rate_hz, t0=t0, keep=2)
    thread_time, perf, epoch, mono = time.thread_time, time.perf_counter, time.time, time.monotonic
    end = sched.deadline(n)
    lat, cpu, wall, starts = s.lateness, s.cpu, s.wall, s.starts
    next_rss, j, i = sched.t0, 0, 0
    while i < n and not (stop is not None and stop.is_set()):
        t = sched.wait_next()
        if t >= end:
            break
        lat[i] = sched.lateness[-1]
        rcu.report_deadline_misses(sched.deadline_misses)
        c0, w0 = thread_time(), perf()
        starts[i] = epoch()
        rcu.cycle(t)
        cpu[i] = thread_time() - c0
        wall[i] = perf() - w0
        i += 1
        if t >= next_rss and j < rss_t.size:
            rss_t[j], rss_v[j] = mono() - sched.t0, rss_bytes() or np.nan
            j += 1
            next_rss += rss_every
    s.n = i
    # the last tick's lateness belongs to no cycle (it is the wake-up that ended the loop)
    return {"samples": s.trimmed(), "deadline_misses": sched.deadline_misses, "skipped": sched.skipped,
            "ticks": sched.ticks, "rss_t": rss_t[:j], "rss": rss_v[:j]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.timing_node", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    from dbc.bus import add_bus_arguments
    add_bus_arguments(p)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--law", default="paper")
    p.add_argument("--phase-us", type=float, default=500.0,
                   help="cycle k starts this long after the plant's Sync k (default 500 us)")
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
        period = 1.0 / args.rate
        t_sync = wait_plant_grid(bus, contract["Sync"].frame_id, period, GRID_SYNCS, SYNC_WAIT_S)
        with loop_gc(opts):
            res = measured_loop(rcu, args.rate, args.duration, t0=first_slot(t_sync, args.phase_us * 1e-6, period))
        np.savez(args.samples, rss_t=res["rss_t"], rss=res["rss"], **res["samples"])
        out.update({k: res[k] for k in ("deadline_misses", "skipped", "ticks")})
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
