"""What held up a cycle: the evidence a missed deadline leaves, taken at every wake-up.

A deadline is missed when cycle i-1 ends after cycle i's start: it woke late, or its
work took long (its CPU time), or it was off the CPU in the middle of it. At every
wake-up and at the end of every cycle's work the RCU's loop reads, into arrays allocated
before the loop (~3 us a reading):

- its thread's run-queue wait so far (``/proc/thread-self/schedstat``, ns): time it was
  runnable but another task of this guest held its CPU;
- its page faults (minor, major), voluntary and involuntary context switches
  (``getrusage(RUSAGE_THREAD)``): a major fault is ours (memory not locked), a voluntary switch
  in a cycle is ours (a blocking system call), an involuntary one another task
  pre-empting it;
- the garbage collections so far (``gc.callbacks``): 0 with the gc frozen and off;

and once a second the host's steal time of every CPU (``/proc/stat``: time a vCPU was
runnable but the host ran something else; the kernel counts it in 10 ms ticks) with the
process's RSS. :func:`miss_report` names each miss's cause from them: ours (CPU work,
page faults, gc, a blocking call), the guest (the run queue), or not ours: not running
and not queued in the guest -- the timer's interrupt came late, i.e. the vCPU was not
running (the host) or the kernel held interrupts off; the witness
(:mod:`tools.bench.stall_witness`) on the other CPU tells a guest-wide stall from one vCPU's.
"""
from __future__ import annotations

import gc
import os
import resource

import numpy as np

from tools.bench.process_group import rss_bytes

MAX_REPORTED = 20     # misses described one by one (the count is always complete)
SLOW_FACTOR = 4.0     # a cycle this many times its median CPU with nothing to show for it ran slow, not long


def _steal_ticks() -> list[float]:
    """Steal time of each CPU so far, in the kernel's clock ticks (/proc/stat)."""
    try:
        with open("/proc/stat", "rb") as f:
            lines = f.read().split(b"\n")
    except OSError:
        return []
    return [float(ln.split()[8]) for ln in lines if ln[:3] == b"cpu" and ln[3:4].isdigit()]


COUNTERS = ("runq_ns", "minor_faults", "major_faults", "voluntary", "involuntary", "gcs")
WAKE, END = 0, 1      # where in a cycle a reading is taken: its wake-up, the end of its work


class StallProbe:
    """Run-queue wait, faults, switches and gc count at every wake-up and cycle end;
    steal and RSS once a second."""

    def __init__(self, n: int, seconds: int) -> None:
        self.c = np.full((n, 2, len(COUNTERS)), np.nan)   # cumulative counters, [cycle, WAKE/END, counter]
        self.missed = np.zeros(n, bool)    # a missed deadline right before this wake-up
        ncpu = len(_steal_ticks()) or 1
        self.sec_t = np.full(seconds, np.nan)      # s of loop time
        self.rss = np.full(seconds, np.nan)        # bytes
        self.steal = np.full((seconds, ncpu), np.nan)   # ticks, cumulative, per CPU
        self.j = 0
        self._gc = [0]
        gc.callbacks.append(self._on_gc)
        try:
            self._schedstat = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._schedstat = None

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._gc[0] += 1

    def take(self, i: int, where: int, missed: bool = False) -> None:
        """Cycle i's counters at its wake-up (``WAKE``) or at the end of its work (``END``)."""
        ru = resource.getrusage(resource.RUSAGE_THREAD)
        row = self.c[i, where]
        if self._schedstat is not None:
            row[0] = int(os.pread(self._schedstat, 64, 0).split()[1])
        row[1] = ru.ru_minflt
        row[2] = ru.ru_majflt
        row[3] = ru.ru_nvcsw
        row[4] = ru.ru_nivcsw
        row[5] = self._gc[0]
        if where == WAKE:
            self.missed[i] = missed

    def second(self, t: float) -> None:
        """Once a second, between cycles: RSS and every CPU's steal so far."""
        if self.j < self.sec_t.size:
            self.sec_t[self.j], self.rss[self.j] = t, rss_bytes() or np.nan
            st = _steal_ticks()
            if len(st) == self.steal.shape[1]:
                self.steal[self.j] = st
            self.j += 1

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        if self._schedstat is not None:
            os.close(self._schedstat)
            self._schedstat = None

    def arrays(self, n: int) -> dict[str, np.ndarray]:
        j = self.j
        return {"counters": self.c[:n], "missed": self.missed[:n], "sec_t": self.sec_t[:j], "rss": self.rss[:j],
                "steal": self.steal[:j]}


def _delta(c: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> dict[str, float]:
    """Counters at reading b minus at reading a (0 where unknown)."""
    if a[0] < 0 or b[0] >= c.shape[0]:
        return {k: 0.0 for k in COUNTERS}
    d = c[b] - c[a]
    return {k: float(v) if np.isfinite(v) else 0.0 for k, v in zip(COUNTERS, d)}


def cause_of(lateness: float, cpu: float, wall: float, sleep: dict[str, float], cycle: dict[str, float],
             period: float, typical_cpu: float = 0.0) -> str:
    """What made a cycle end after the next one's start, from its figures (s) and the
    probe's deltas over the sleep before it (``sleep``) and over its work (``cycle``);
    ``typical_cpu``: the loop's median CPU time per cycle."""
    half = period / 2
    if cycle["gcs"] > 0:
        return "ours: a garbage collection in the cycle"
    if cpu > half:
        if typical_cpu > 0 and cpu > SLOW_FACTOR * typical_cpu and not (cycle["minor_faults"] or cycle["voluntary"]
                                                                      or cycle["involuntary"]):
            return (f"ours or the machine: the cycle took {cpu * 1e3:.1f} ms of CPU, {cpu / typical_cpu:.0f}x its "
                    f"median, with no fault, gc or switch (a slow path of ours, interrupts -- a kernel without "
                    f"IRQ time accounting counts them as the task's -- or a slowed vCPU)")
        return f"ours: the cycle's own work ({cpu * 1e3:.1f} ms of CPU)"
    off = wall - cpu
    if cycle["major_faults"] > 0 and off > half:      # a minor fault costs ~1 us; a major one waits for a read
        return f"ours: {cycle['major_faults']:.0f} major page fault(s) in a {wall * 1e3:.1f} ms cycle"
    if off > half:
        if cycle["voluntary"] > 0:
            return f"ours: blocked in a system call {off * 1e3:.1f} ms mid-cycle ({cycle['voluntary']:.0f} waits)"
        queued = cycle["runq_ns"] * 1e-9
        return (f"the guest: off the CPU {off * 1e3:.1f} ms mid-cycle, {queued * 1e3:.1f} ms of it queued behind "
                f"another task" if queued > off / 2 else
                f"the host: off the CPU {off * 1e3:.1f} ms mid-cycle and not queued in the guest (the vCPU not "
                f"running: with paravirt time accounting the task's clock leaves out the host's steal)")
    if lateness > half:
        queued = sleep["runq_ns"] * 1e-9
        return (f"the guest: woke {lateness * 1e3:.1f} ms late, {queued * 1e3:.1f} ms of it runnable and queued "
                f"behind another task" if queued > lateness / 2 else
                f"not ours: woke {lateness * 1e3:.1f} ms late, not queued in the guest ({queued * 1e3:.2f} ms): the "
                f"timer's interrupt came late (the vCPU not running: the host; or interrupts held off in the kernel)")
    return (f"none clear: woke {lateness * 1e3:.2f} ms late, ran {wall * 1e3:.2f} ms "
            f"({cpu * 1e3:.2f} ms CPU) against a {period * 1e3:g} ms period")


def miss_report(samples: dict[str, np.ndarray], probe: dict[str, np.ndarray], period: float,
                cpu_index: int | None = None) -> list[dict]:
    """Each missed deadline (up to MAX_REPORTED): the cycle before it (the one that ended
    late), the probe's deltas over its sleep and its work, the steal of every CPU in the
    second that holds it, and the cause. With the RCU pinned (``cpu_index``), a stall not
    ours whose second shows at least half its length as steal on that CPU is the host's."""
    lat, cpu, wall, starts = samples["lateness"], samples["cpu"], samples["wall"], samples["starts"]
    c, steal, sec_t = probe["counters"], probe["steal"], probe["sec_t"]
    tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
    per_sec = np.diff(steal, axis=0) * tick_s if steal.shape[0] > 1 else np.zeros((0, steal.shape[1]))
    out = []
    typical = float(np.nanmedian(cpu)) if cpu.size else 0.0
    for i in np.flatnonzero(probe["missed"])[:MAX_REPORTED]:
        p = int(i) - 1
        if p < 0:
            continue
        sleep, cycle = _delta(c, (p - 1, END), (p, WAKE)), _delta(c, (p, WAKE), (p, END))
        t_loop = float(starts[p] - starts[0])
        k = int(np.searchsorted(sec_t, t_loop)) - 1       # the sampled second that holds it
        st = per_sec[k] if 0 <= k < per_sec.shape[0] else None
        out.append({
            "cycle": p, "t_s": round(t_loop, 3),
            # from the deadline of the cycle that ended late to the wake-up after it (the bus's clock)
            "window_epoch": [float(starts[p] - lat[p]), float(starts[p + 1])],
            "late_cycle": {"lateness_us": round(float(lat[p]) * 1e6, 1), "cpu_us": round(float(cpu[p]) * 1e6, 1),
                           "wall_us": round(float(wall[p]) * 1e6, 1)},
            "next_lateness_us": round(float(lat[p + 1]) * 1e6, 1),
            "sleep_before": {"run_queue_wait_us": round(sleep["runq_ns"] / 1e3, 1),
                             "involuntary_switches": int(sleep["involuntary"])},
            "in_cycle": {"run_queue_wait_us": round(cycle["runq_ns"] / 1e3, 1),
                         "page_faults": [int(cycle["minor_faults"]), int(cycle["major_faults"])],   # minor, major
                         "voluntary_switches": int(cycle["voluntary"]),
                         "involuntary_switches": int(cycle["involuntary"]), "gc_collections": int(cycle["gcs"])},
            "steal_ms_that_second_by_cpu": None if st is None else [round(float(x) * 1e3, 1) for x in st],
            "cause": _with_steal(cause_of(float(lat[p]), float(cpu[p]), float(wall[p]), sleep, cycle, period, typical),
                                 max(float(lat[p]), float(wall[p] - cpu[p])), st, cpu_index)})
    return out


def _with_steal(cause: str, stall: float, steal_s, cpu_index: int | None) -> str:
    """``cause``, made the host's when the RCU's CPU shows the stall as steal that second
    (the kernel counts steal in 10 ms ticks: shorter stalls rarely show)."""
    if cause.startswith("ours") or steal_s is None or cpu_index is None or cpu_index >= len(steal_s):
        return cause
    st = float(steal_s[cpu_index])
    if stall > 0 and st >= stall / 2:
        return (f"the host: the RCU's vCPU (CPU {cpu_index}) was not run for {stall * 1e3:.1f} ms -- {st * 1e3:.0f} ms "
                f"of steal on it that second")
    return cause


def steal_summary(probe: dict[str, np.ndarray]) -> dict:
    """Steal per CPU over the loop, ms, and its worst second."""
    steal = probe["steal"]
    if steal.shape[0] < 2 or not np.isfinite(steal).all():
        return {}
    tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
    per_sec = np.diff(steal, axis=0) * tick_s
    return {"total_ms_by_cpu": [round(float(x) * 1e3, 1) for x in (steal[-1] - steal[0]) * tick_s],
            "worst_second_ms_by_cpu": [round(float(x) * 1e3, 1) for x in per_sec.max(axis=0)],
            "seconds": int(per_sec.shape[0])}
