"""When in the plant's tick the RCU's cycle starts: its phase, from the measured jitter.

The plant sends tick k's frames (sensors, then ``Sync`` last) at ``t_k + d_k``: its
tick grid ``t_k`` plus a delay ``d_k >= 0`` (its wake-up lateness, its own work before
the send, the bus). The RCU's cycle k starts at ``t_k + phase``. If ``d_k <= phase`` the
cycle uses tick k's data and the sensor -> BrakeCmd latency is about
``phase - d_k + processing``; if ``d_k > phase`` it uses tick k-1's, a period older
(about 10 ms more at 100 Hz). So the p99 of that latency is set by two things: the
phase itself, and the share of Syncs later than it -- once more than 1 % are, the p99
jumps by a period. The phase is therefore the ``PHASE_QUANTILE`` quantile of the
measured delays plus ``PHASE_MARGIN`` (what the quantile's estimate may be off by,
and the RCU's own wake-up and reading of the frames), within ``[PHASE_MARGIN,
PHASE_MAX_SHARE * period]`` (the cycle must answer before the plant's next tick takes
the command). Nothing is tuned to one load: with no hog the delays are short and so is
the phase (fresh data, low latency); beside hogs they are long and the phase follows
them, saying so, rather than using stale data in more than ``100 - PHASE_QUANTILE`` %
of the cycles.

:class:`PhaseTracker` re-estimates it during the run, slowly and bounded: every Sync the
RCU receives adds its delay to a histogram whose counts decay by ``RETUNE_DECAY`` at each
re-estimate (every ``RETUNE_EVERY`` s: a memory of about a minute), and the phase moves
toward the new quantile by at most ``RETUNE_STEP_SHARE`` of a period per re-estimate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

PHASE_QUANTILE = 99.5      # %: the share of Syncs the cycle starts after
PHASE_MARGIN = 250e-6      # s beyond the quantile
PHASE_MAX_SHARE = 0.5      # of a period: the latest start that still answers before the next tick
RETUNE_EVERY = 5.0         # s between re-estimates in the loop
RETUNE_DECAY = 0.9         # each re-estimate keeps this share of the histogram's counts (~50 s of memory)
RETUNE_STEP_SHARE = 0.05   # of a period: the most the phase moves per re-estimate (100 Hz: 500 us)
HISTOGRAM_BIN = 25e-6      # s
EARLY_SHARE = 0.1          # of a period: a Sync this little before the grid is early (0 delay), not a period late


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


def sync_delays(arrivals, grid: float, period: float) -> np.ndarray:
    """Each Sync's delay after its tick on the grid, s, in [-EARLY_SHARE, 1 - EARLY_SHARE)
    periods: one that comes a little before the grid is early (negative), not a period
    late -- the grid is the least late of the Syncs listened to before the loop, later
    ones may be earlier still (the plant's first seconds are its slowest), and rounding
    puts the grid's own Sync just below a period."""
    d = np.mod(np.asarray(arrivals, dtype=float) - grid, period)
    return np.where(d >= (1.0 - EARLY_SHARE) * period, d - period, d)


def bounded_phase(quantile_s: float, period: float) -> float:
    """The quantile plus the margin, within [margin, PHASE_MAX_SHARE * period]."""
    return float(min(max(quantile_s + PHASE_MARGIN, PHASE_MARGIN), PHASE_MAX_SHARE * period))


def first_slot(t_sync: float, phase: float, period: float, now: float) -> float:
    """The first cycle start ``t_sync + phase + j * period`` (j >= 0) still ahead of now:
    the loop keeps the plant's phase and does not begin with a missed deadline."""
    t0 = t_sync + phase
    if t0 <= now:
        t0 += (int((now - t0) // period) + 1) * period
    return t0


@dataclass
class PhaseChoice:
    """The phase a run starts with, and where it came from (reported as applied)."""

    phase: float                        # s after the plant's tick
    source: str                         # "measured" or "--phase-us"
    delays: np.ndarray = field(default_factory=lambda: np.zeros(0))   # the warm-up Syncs' delays, s

    @classmethod
    def measured(cls, arrivals: list[float], grid: float, period: float) -> "PhaseChoice":
        d = sync_delays(arrivals, grid, period)
        return cls(bounded_phase(float(np.percentile(d, PHASE_QUANTILE)), period), "measured", d)

    @classmethod
    def fixed(cls, phase: float, arrivals: list[float], grid: float, period: float) -> "PhaseChoice":
        return cls(phase, "--phase-us", sync_delays(arrivals, grid, period))

    def describe(self, period: float) -> dict:
        d = self.delays * 1e6
        q = (lambda p: round(float(np.percentile(d, p)), 1)) if d.size else (lambda p: None)
        return {"source": self.source, "applied_us": round(self.phase * 1e6, 1),
                "rule": (f"p{PHASE_QUANTILE:g} of the Syncs' delay after the plant's tick + "
                         f"{PHASE_MARGIN * 1e6:.0f} us, within [{PHASE_MARGIN * 1e6:.0f}, "
                         f"{PHASE_MAX_SHARE * period * 1e6:.0f}] us" if self.source == "measured"
                         else "fixed by --phase-us"),
                "warmup_syncs": int(d.size),
                "warmup_sync_delay_us": {"p50": q(50), "p99": q(99), f"p{PHASE_QUANTILE:g}": q(PHASE_QUANTILE),
                                         "max": q(100)}}


class PhaseTracker:
    """Re-estimates the phase from the Syncs the RCU receives in the loop.

    ``add`` is O(1) and allocates nothing that lives (one histogram bin +1); ``retune``
    (every ``RETUNE_EVERY`` s) returns how far to move the cycle's start, bounded."""

    def __init__(self, choice: PhaseChoice, grid: float, period: float, enabled: bool = True) -> None:
        self.grid, self.period, self.enabled = grid, period, enabled
        self._early = (1.0 - EARLY_SHARE) * period
        self.phase = choice.phase
        self.bins = np.zeros(int(math.ceil(period / HISTOGRAM_BIN)))
        for d in choice.delays:
            self.bins[min(max(int(d / HISTOGRAM_BIN), 0), self.bins.size - 1)] += 1.0
        self.history: list[tuple[float, float]] = []   # (loop time s, phase s) after each move
        self.seen = 0
        self.later = 0      # Syncs that came after the cycle's start: their tick's data missed that cycle

    def add(self, arrival: float) -> None:
        """A Sync received at ``arrival`` (monotonic s)."""
        d = (arrival - self.grid) % self.period
        if d >= self._early:     # early (see sync_delays): on time, bin 0
            d = 0.0
        self.bins[min(int(d / HISTOGRAM_BIN), self.bins.size - 1)] += 1.0
        self.seen += 1
        self.later += d > self.phase

    def quantile(self) -> float:
        """The histogram's PHASE_QUANTILE quantile, s (the upper edge of its bin)."""
        c = np.cumsum(self.bins)
        if c[-1] <= 0:
            return 0.0
        i = int(np.searchsorted(c, c[-1] * PHASE_QUANTILE / 100.0))
        return (i + 1) * HISTOGRAM_BIN

    def retune(self, t: float) -> float:
        """The change of phase (s) to apply now: toward the re-estimated phase, at most
        RETUNE_STEP_SHARE of a period; 0 when disabled (a fixed --phase-us)."""
        if not self.enabled:
            return 0.0
        target = bounded_phase(self.quantile(), self.period)
        self.bins *= RETUNE_DECAY
        step = RETUNE_STEP_SHARE * self.period
        delta = min(max(target - self.phase, -step), step)
        if abs(delta) < HISTOGRAM_BIN:      # within the histogram's resolution: stay
            return 0.0
        self.phase += delta
        self.history.append((t, self.phase))
        return delta

    def describe(self) -> dict:
        ph = [p for _, p in self.history]
        return {"retune": (f"every {RETUNE_EVERY:g} s, at most {RETUNE_STEP_SHARE * self.period * 1e6:.0f} us a step, "
                           f"counts decayed x{RETUNE_DECAY:g}") if self.enabled else "off (fixed phase)",
                "loop_syncs": self.seen,
                "syncs_after_the_cycle_start_pct": round(100.0 * self.later / self.seen, 3) if self.seen else None,
                "moves": len(self.history), "final_us": round(self.phase * 1e6, 1),
                "range_us": [round(min(ph) * 1e6, 1), round(max(ph) * 1e6, 1)] if ph else None,
                "moves_at": [[round(t, 1), round(p * 1e6, 1)] for t, p in self.history[:50]]}
