"""Mode state machine of the RCU (RcuStatus.RcuMode)::

    INIT ──all required inputs valid──▶ STANDBY ◀──▶ ACTIVE ◀──▶ DEGRADED
      │                                   │            │           │
      └──init_timeout──▶ FAILSAFE ◀───────┴──critical──┴───────────┘
                            │
                            └── recovery_time of valid cycles in a row ──▶ STANDBY/ACTIVE/DEGRADED

- INIT: waiting for the inputs (no control, no fault). ``init_timeout`` counts from the
  first cycle in which a frame of any input has arrived, not from power-up: peers that
  boot later than the RCU (a bench plant still importing, an ECU with a longer start-up)
  are not a fault, an input that stays missing or invalid once the others talk is.

- STANDBY: inputs valid, speed below the minimum (model singular): no control.
- ACTIVE: inputs valid, speed above the minimum (with hysteresis): the law runs.
- DEGRADED: inputs valid but a warning-level check failed (yaw rate disagrees with the
  steering model, the filter diverged, the brake unit reports rejected/timed-out
  commands, a deadline overrun, lost Sync ticks). The law still runs, with its pressure
  limit scaled by ``degraded_pressure_scale``; if the steering model or the filter is
  the suspect, the law uses the measured yaw rate and eq. (26) instead of the estimate.
  A value fault found by the analytic redundancy (redundancy.py: a biased, drifting or
  frozen gyro, a_y or steering angle) is DEGRADED too: the law uses the measurements
  with the faulty signal removed (nan), so it cannot brake on it.
- FAILSAFE: a required input is lost (timeout), fails E2E, reports FAULT, is stuck or
  implausible (gyro and a_y disagree and no witness tells which is wrong), or the
  actuator is faulty, or the loop itself failed. No pressure is computed: the demand
  ramps to zero at ``failsafe_ramp_bar_per_s``. It is left only after
  ``recovery_time`` of consecutive fully valid cycles.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple

from .calibration import Calibration

WARNING_HOLD = 1.0          # s a deadline overrun or lost Sync stays flagged


class Mode(enum.IntEnum):
    """DBC RcuMode value table."""

    INIT = 0
    STANDBY = 1
    ACTIVE = 2
    DEGRADED = 3
    FAILSAFE = 4


class Decision(NamedTuple):
    mode: Mode
    control: bool           # run the law and allocate pressure this cycle
    use_measured: bool      # the law uses measured yaw rate / eq. (26), not the estimate
    pressure_scale: float   # factor on the pressure limit


class SpeedGate:
    """Minimum-speed hysteresis: on above min_speed + hysteresis, off below min_speed."""

    def __init__(self, min_speed: float, hysteresis: float) -> None:
        self.lo, self.hi = min_speed, min_speed + hysteresis
        self.on = False

    def update(self, v: float) -> bool:
        if self.on and not v >= self.lo:
            self.on = False
        elif not self.on and v >= self.hi:
            self.on = True
        return self.on


class WarningHold:
    """A warning that stays raised for ``hold`` s after its last event (an event seen
    in one cycle, e.g. a missed deadline, is still reported for a while after it)."""

    __slots__ = ("hold", "until")

    def __init__(self, hold: float) -> None:
        self.hold = hold
        self.until = -math.inf

    def update(self, now: float, event: bool) -> bool:
        """Raised at ``now`` (s)? ``event``: the condition occurred in this cycle."""
        if event:
            self.until = now + self.hold
        return now < self.until


class CycleWarnings:
    """The loop's own warnings, held for ``WARNING_HOLD`` (DEGRADED meanwhile): a new
    deadline miss (RcuFaults bit 14), a jump of the SyncCounter or a Sync lost by the
    lock-step runner (bit 15)."""

    def __init__(self) -> None:
        self.deadline = WarningHold(WARNING_HOLD)
        self.sync_lost = WarningHold(WARNING_HOLD)
        self._misses_seen = 0
        self._sync_jumps_seen = 0

    def update(self, now: float, deadline_misses: int, sync_jumps: int, sync_lost: bool) -> tuple[bool, bool]:
        """(deadline overrun flagged, Sync lost flagged) at ``now``; the counts are running totals."""
        missed = deadline_misses > self._misses_seen
        self._misses_seen = deadline_misses
        jumped = sync_jumps > self._sync_jumps_seen or sync_lost
        self._sync_jumps_seen = sync_jumps
        return self.deadline.update(now, missed), self.sync_lost.update(now, jumped)


@dataclass
class Supervisor:
    cal: Calibration
    mode: Mode = Mode.INIT
    t_start: float | None = None
    valid_time: float = 0.0
    last_reason: str = ""
    transitions: list[tuple[float, str, str, str]] = field(default_factory=list)

    def _go(self, now: float, mode: Mode, reason: str) -> None:
        if mode is not self.mode:
            self.transitions.append((now, self.mode.name, mode.name, reason))
            del self.transitions[:-200]
            if mode is _FAILSAFE:
                self.valid_time = 0.0
            self.mode = mode
            self.last_reason = reason

    def force_failsafe(self, now: float, reason: str) -> None:
        """Internal error: FAILSAFE now, and the full recovery run before leaving it."""
        self._go(now, _FAILSAFE, reason)
        self.valid_time = 0.0

    def step(self, now: float, dt: float, *, critical: bool, all_seen: bool, degraded: bool,
             use_measured: bool, speed_ok: bool, reason: str = "", heard: bool = True) -> Decision:
        """This cycle's mode. ``heard``: a frame of any input has arrived so far (until then
        INIT waits, and the init_timeout has not started)."""
        sp = self.cal.supervisor
        if self.t_start is None:
            if not heard:
                return _WAITING
            self.t_start = now
        healthy = all_seen and not critical
        if self.mode is _INIT:
            if healthy:
                self._go(now, self._normal(degraded, speed_ok), "inputs valid")
            elif now - self.t_start >= sp.init_timeout - 1e-9:
                self._go(now, _FAILSAFE, reason or "inputs not valid within init_timeout")
        elif self.mode is _FAILSAFE:
            if healthy:
                self.valid_time += dt
                if self.valid_time >= sp.recovery_time - 1e-9:
                    self._go(now, self._normal(degraded, speed_ok), "recovered")
            else:
                self.valid_time = 0.0
        else:
            if not healthy:
                self._go(now, _FAILSAFE, reason or "required input lost")
            else:
                self._go(now, self._normal(degraded, speed_ok), reason)
        m = self.mode
        control = m in _CONTROL_MODES and speed_ok
        scale = sp.degraded_pressure_scale if m is _DEGRADED else 1.0
        return Decision(m, control, bool(use_measured and m is _DEGRADED), scale)

    @staticmethod
    def _normal(degraded: bool, speed_ok: bool) -> Mode:
        if degraded:
            return _DEGRADED
        return _ACTIVE if speed_ok else _STANDBY


# the members as module constants: an attribute lookup on an Enum class is slow
_INIT, _STANDBY, _ACTIVE, _DEGRADED, _FAILSAFE = Mode.INIT, Mode.STANDBY, Mode.ACTIVE, Mode.DEGRADED, Mode.FAILSAFE
_CONTROL_MODES = (Mode.ACTIVE, Mode.DEGRADED)
_WAITING = Decision(Mode.INIT, False, False, 1.0)    # INIT before any input frame
