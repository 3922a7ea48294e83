"""Scheduler on simulated and wall clocks: exact ticks, no drift, skips instead of bursts."""
import time

import numpy as np

from dbc.clock import FixedRateScheduler, SimClock, WallClock


def test_simclock_ticks_are_exact_and_deterministic():
    def run():
        clk = SimClock()
        s = FixedRateScheduler(clk, 0.01, t0=0.0)
        return [s.wait_next() for _ in range(1000)], s
    a, s = run()
    b, _ = run()
    assert a == b
    assert a[0] == 0.0 and a[-1] == 999 * 0.01  # absolute deadlines: k * period, no accumulation
    assert s.deadline_misses == 0 and s.skipped == 0 and max(s.lateness) == 0.0


def test_simclock_late_caller_skips_not_bursts():
    clk = SimClock()
    s = FixedRateScheduler(clk, 0.002, t0=0.0)
    s.wait_next()
    clk.advance(0.015)  # the work took 15 ms
    t = s.wait_next()
    # deadlines 2..12 ms fell inside the stall and are skipped; 14 ms runs (1 ms late)
    assert s.skipped == 6 and s.deadline_misses == 1
    assert t == 7 * 0.002 and abs(s.lateness[-1] - 0.001) < 1e-12
    assert s.wait_next() == 8 * 0.002


def test_wallclock_no_drift_and_stall_counted_as_skipped():
    clk = WallClock()
    s = FixedRateScheduler(clk, 0.002)
    times = np.array([s.wait_next() for _ in range(500)])
    woke = np.array(s.lateness) + times
    k = np.round((times - s.t0) / 0.002)
    # drift = slope of wake-up time against the tick's index (robust to the odd late
    # wake-up on a shared machine; absolute deadlines keep it at the nominal period)
    slope = np.polyfit(k, woke, 1)[0]
    assert abs(slope - 0.002) / 0.002 < 0.01, slope
    assert np.all(np.diff(times) > 0) and np.allclose(np.diff(times) / 0.002, np.round(np.diff(times) / 0.002))
    before = s.skipped
    time.sleep(0.015)  # injected stall
    t_after = s.wait_next()
    gap = s.skipped - before
    assert gap >= 6, gap           # ~7 deadlines fell inside the stall
    assert s.deadline_misses >= 1
    nxt = s.wait_next()
    # no burst: the tick after the stall is a whole number of periods later (one unless
    # the machine stalled us again), never the skipped deadlines run back to back
    assert nxt > t_after and round((nxt - t_after) / 0.002) >= 1


def test_the_first_tick_is_never_a_missed_deadline():
    """Every real-clock run used to start with one deadline miss (the microseconds between
    building the scheduler and the first wait_next), which put the RCU in DEGRADED for the
    first second of every fault-free `trike hil --clock real`."""
    clk = SimClock()
    s = FixedRateScheduler(clk, 0.01, t0=0.0)
    clk.advance(1e-6)                          # set-up after construction
    assert s.wait_next() == 0.0 and s.deadline_misses == 0 and s.skipped == 0
    clk.advance(0.002)
    assert s.wait_next() == 0.01 and s.deadline_misses == 0
    # a loop that starts whole periods after t0 starts on the current period, with no miss
    clk = SimClock()
    late = FixedRateScheduler(clk, 0.01, t0=0.0)
    clk.advance(0.0255)
    assert late.wait_next() == 0.02 and late.deadline_misses == 0 and late.skipped == 0
    assert late.wait_next() == 0.03
    # from the second tick on, an overrun is a miss as before
    clk.advance(0.025)                         # the cycle took 25 ms: the 40 ms deadline is skipped
    assert late.wait_next() == 0.05
    assert late.deadline_misses == 1 and late.skipped == 1
    wall = FixedRateScheduler(WallClock(), 0.002)
    wall.wait_next()
    assert wall.deadline_misses == 0
