"""Clocks and the fixed-rate scheduler every loop runs on.

A :class:`Clock` has two methods, ``now()`` and ``sleep_until(t)``, in seconds.
:class:`WallClock` is ``time.monotonic`` with a sleep-then-spin wait (a plain
``time.sleep`` wakes ≈ 100 µs late at p50 on this machine; sleeping to ~0.2 ms
before the deadline and spinning the rest wakes ≈ 3 µs late at p99, facts.md).
:class:`SimClock` is advanced by the simulation: ``sleep_until`` jumps to the
deadline, so a simulated run is deterministic and as fast as the CPU allows.
"""
from __future__ import annotations

import abc
import math
import time
from dataclasses import dataclass, field

#: the control rates the RCU is specified for, Hz (its cycle 1..20 ms)
CONTROL_RATE_MIN_HZ, CONTROL_RATE_MAX_HZ = 50.0, 1000.0


def check_control_rate(rate_hz: float, what: str = "rate_hz") -> float:
    """``rate_hz`` as a float if it is a specified control rate, else ValueError naming ``what``."""
    r = float(rate_hz)
    if not (CONTROL_RATE_MIN_HZ <= r <= CONTROL_RATE_MAX_HZ):
        raise ValueError(f"{what} = {rate_hz:g}: must be in [{CONTROL_RATE_MIN_HZ:g}, {CONTROL_RATE_MAX_HZ:g}] Hz")
    return r


class Clock(abc.ABC):
    @abc.abstractmethod
    def now(self) -> float:
        """Current time in s."""

    @abc.abstractmethod
    def sleep_until(self, t: float) -> None:
        """Return at (or as soon as possible after) time ``t``."""


class WallClock(Clock):
    """Monotonic wall time; sleeps most of the wait, then spins the last ``spin`` s."""

    def __init__(self, spin: float = 2e-4) -> None:
        self.spin = spin

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        remaining = t - time.monotonic()
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        while time.monotonic() < t:
            pass


class SimClock(Clock):
    """Simulated time, starting at ``start``; only moves when told to."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> float:
        if dt < 0:
            raise ValueError(f"SimClock cannot go back in time (dt = {dt})")
        self._t += dt
        return self._t

    def sleep_until(self, t: float) -> None:
        if t > self._t:
            self._t = t


@dataclass
class FixedRateScheduler:
    """Fixed-rate ticks on absolute deadlines ``t0 + k·period`` (no drift).

    ``wait_next()`` sleeps until the next deadline and returns it. When the caller
    is late by a whole period or more, the missed deadlines are *skipped* and
    counted — never run as a catch-up burst — and the next tick is the first
    deadline still ahead. Wake-up lateness (actual - deadline) of every tick is kept
    in ``lateness`` (bounded to the last ``keep`` ticks). The first tick is never a
    miss: no cycle ran before it to overrun it (the time between construction and the
    first ``wait_next``, or a ``t0`` already past, is the loop's start, not an overrun).
    """

    clock: Clock
    period: float
    t0: float | None = None
    keep: int = 100_000
    ticks: int = 0
    deadline_misses: int = 0   # ticks whose start was already past when the loop asked for them
    skipped: int = 0           # deadlines dropped without running
    lateness: list[float] = field(default_factory=list)
    _k: int = 0

    def __post_init__(self) -> None:
        if not (self.period > 0 and math.isfinite(self.period)):
            raise ValueError(f"FixedRateScheduler: period must be > 0 s, got {self.period}")
        if self.t0 is None:
            self.t0 = self.clock.now()

    def deadline(self, k: int) -> float:
        assert self.t0 is not None
        return self.t0 + k * self.period

    def wait_next(self) -> float:
        """Sleep to the next deadline; return it (the tick's nominal time)."""
        target = self.deadline(self._k)
        now = self.clock.now()
        if now > target:
            behind = int((now - target) // self.period)
            if self.ticks:
                # the previous cycle ran past this tick's start: a missed deadline
                self.deadline_misses += 1
                # late by whole periods: skip them instead of bursting through them
                self.skipped += behind
            self._k += behind
            target = self.deadline(self._k)
        self.clock.sleep_until(target)
        woke = self.clock.now()
        self.lateness.append(woke - target)
        if len(self.lateness) > self.keep:
            del self.lateness[: len(self.lateness) - self.keep]
        self._k += 1
        self.ticks += 1
        return target
