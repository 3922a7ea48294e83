"""The stall probe: a missed deadline is described from what the loop measured, and its
cause named -- our own work, a blocking call, a collection -- from the thread's counters."""
from __future__ import annotations

import gc
import time

import numpy as np
import pytest

from tools.bench.stall_probe import COUNTERS, cause_of, miss_report
from tools.bench.timing_node import measured_loop


class _Rcu:
    """Rcu.cycle's shape; cycle ``slow_at`` takes 25 ms (``how``: spin, sleep or collect+sleep)."""

    def __init__(self, slow_at: int, how: str) -> None:
        self.k, self.slow_at, self.how = 0, slow_at, how

    def report_deadline_misses(self, n: int) -> None:
        self.misses = n

    def cycle(self, now: float) -> None:
        if self.k == self.slow_at:
            if self.how == "spin":
                end = time.thread_time() + 0.025
                while time.thread_time() < end:
                    pass
            else:
                if self.how == "collect":
                    # the youngest generation only: a full collection after a thousand tests
                    # can outlast the 0.6 s loop (CI: the miss fell after its last wake-up)
                    gc.collect(0)
                time.sleep(0.025)
        self.k += 1


@pytest.mark.parametrize("how,cause", [("spin", "ours"),   # "ours: the cycle's own work" or "ours or the machine"
                                       ("sleep", "ours: blocked in a system call"),
                                       ("collect", "ours: a garbage collection")])
def test_a_slow_cycle_is_a_miss_and_its_cause_is_named(how, cause):
    res = measured_loop(_Rcu(20, how), 100.0, 0.6)
    res["probe"].close()
    s, probe = res["samples"], res["probe"].arrays(res["samples"]["cpu"].size)
    assert res["deadline_misses"] == 1 and probe["missed"].sum() == 1
    assert np.isfinite(probe["counters"][: s["cpu"].size]).all()          # every reading taken
    (m,) = miss_report(s, probe, 0.01)
    assert m["cycle"] == 20 and m["cause"].startswith(cause), m
    assert m["late_cycle"]["wall_us"] > 20_000 and m["window_epoch"][1] - m["window_epoch"][0] > 0.02
    if how == "spin":
        assert m["late_cycle"]["cpu_us"] > 20_000 and m["in_cycle"]["voluntary_switches"] == 0


def test_causes_outside_the_process_are_told_apart():
    zero = dict.fromkeys(COUNTERS, 0.0)
    queued = zero | {"runq_ns": 12e6}
    assert cause_of(0.013, 0.0003, 0.0003, queued, zero, 0.01).startswith("the guest: woke 13.0 ms late")
    assert cause_of(0.013, 0.0003, 0.0003, zero, zero, 0.01).startswith("not ours: woke 13.0 ms late")
    assert cause_of(0.0, 0.0003, 0.012, zero, zero, 0.01).startswith("the host: off the CPU")
    assert cause_of(0.0, 0.008, 0.008, zero, zero, 0.01, typical_cpu=0.0002).startswith("ours or the machine")
    assert cause_of(0.0, 0.008, 0.008, zero, zero | {"voluntary": 1}, 0.01, 0.0002).startswith("ours: the cycle's")
    assert cause_of(0.0, 0.0003, 0.012, zero, queued, 0.01).startswith("the guest: off the CPU")
    assert cause_of(0.0, 0.0003, 0.012, zero, zero | {"major_faults": 3}, 0.01).startswith("ours: 3 major page")
    assert cause_of(0.0, 0.0003, 0.012, zero, zero | {"minor_faults": 3}, 0.01).startswith("the host")


def test_the_witness_stalls_are_matched_to_a_miss_window():
    from tools.bench.timing import witness_during

    seen = {"at": np.array([100.010, 100.500, 101.0]), "late": np.array([0.008, 0.002, 0.003])}
    got = witness_during([100.005, 100.020], seen)["witness_stalls"]
    assert got == [{"ms": 8.0, "ended_ms_after_window_start": 5.0}]        # 100.002-100.010 overlaps
    assert witness_during([100.6, 100.9], seen)["witness_stalls"] == []
    assert witness_during([100.6, 100.9], None) == {}


def test_the_witness_notes_only_its_late_wake_ups(tmp_path):
    from tools.bench.stall_witness import run

    res = run(1000.0, 0.3, threshold=1.0)            # nothing is a second late
    assert res["lateness"].size == 0 and int(res["wakeups"]) >= 290
    res = run(1000.0, 0.05, threshold=0.0)           # every wake-up is later than 0
    assert res["lateness"].size == int(res["wakeups"]) and np.all(res["woke_at_epoch"] > 1e9)


def test_a_stall_that_shows_as_steal_on_the_rcus_cpu_is_the_hosts():
    from tools.bench.stall_probe import _with_steal

    text = "not ours: woke 92.5 ms late, not queued in the guest"
    assert _with_steal(text, 0.0925, [0.0, 0.100], 1).startswith("the host: the RCU's vCPU (CPU 1) was not run for 92.5")
    assert _with_steal(text, 0.0925, [0.100, 0.0], 1) == text          # steal on the other CPU: not this one
    assert _with_steal("ours: the cycle's own work", 0.02, [0.1, 0.1], 1).startswith("ours")
    assert _with_steal(text, 0.0925, None, 1) == text


def test_a_stall_the_bus_shows_too_is_named_guest_wide():
    from tools.bench.timing import _guest_wide

    m = {"cause": "ours or the machine: the cycle took 20.7 ms of CPU", "late_cycle": {"lateness_us": 3.0,
         "wall_us": 20_720.0}, "bus_in_window": {"plant_frames": 0, "longest_bus_silence_ms": 20.1}}
    assert _guest_wide(dict(m))["cause"].endswith("the plant stalled too (guest-wide)")
    m["bus_in_window"] = {"plant_frames": 2, "longest_bus_silence_ms": 9.0}
    assert "guest-wide" not in _guest_wide(dict(m))["cause"]


def test_the_loop_starts_on_the_next_slot_of_its_grid_when_setting_up_took_longer():
    # the loop's arrays are allocated after the caller chose t0; a t0 already passed (here by
    # 1 s, as a slow allocation under mlockall would make it) must not count as missed cycles
    t0 = time.monotonic() - 1.0
    res = measured_loop(_Rcu(-1, "spin"), 100.0, 0.05, t0=t0)
    res["probe"].close()
    assert res["deadline_misses"] < 3 and res["skipped"] < 3       # not the ~100 slots already past
    assert res["samples"]["cpu"].size >= 3
