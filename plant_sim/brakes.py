"""Rear brakes: hydraulic pressure dynamics and the brake torque on the wheel.

The paper's actuator is linear, F_x = 380 P per rear wheel (Section V, P in bar). Here
that force acts as a *torque* on the wheel, T_b = 380 P R: the tyre, not the actuator,
decides the force on the road, so strong braking locks the wheel (no ABS, as in the
paper's CarSim vehicle) and the locked tyre's force saturates at mu F_z.

Hydraulics, per side, stepped at the physics rate: demand -> dead time -> first-order
lag (tau) -> slew-rate limit -> [0, p_max]. Every figure is configurable ([brake]).
"""
from __future__ import annotations

import math
from collections import deque

from .params import BrakeParams


def brake_torque(pressure: float, gain: float, wheel_radius: float) -> float:
    """Maximum brake torque T_b = gain P R (N m), gain in N/bar (380 in the paper)."""
    return gain * (pressure if pressure > 0.0 else 0.0) * wheel_radius


def lag_rate_limit(p: float, target: float, dt: float, tau: float, rate_limit: float,
                   p_max: float) -> float:
    """One step of the exact first-order lag towards ``target``, slew-limited, clamped."""
    target = 0.0 if target < 0.0 else (p_max if target > p_max else target)
    step = (target - p) * (1.0 - math.exp(-dt / tau))
    lim = rate_limit * dt
    if step > lim:
        step = lim
    elif step < -lim:
        step = -lim
    p += step
    return 0.0 if p < 0.0 else (p_max if p > p_max else p)


class BrakeHydraulics:
    """Both rear circuits. ``demand(l, r)`` sets the requested pressures (bar);
    ``step()`` advances one physics step and returns the actual pressures.

    Fault hook: :meth:`stick` freezes one side at its present pressure (or a given one),
    whatever is demanded - a stuck modulator valve."""

    def __init__(self, params: BrakeParams, dt: float) -> None:
        if dt <= 0:
            raise ValueError(f"brake hydraulics step must be > 0, got {dt}")
        self.params = params
        self.dt = dt
        n = int(round(params.dead_time / dt))
        self._delay: deque[tuple[float, float]] = deque([(0.0, 0.0)] * n, maxlen=n + 1) if n else deque(maxlen=1)
        self._n_delay = n
        self.demand_left = 0.0
        self.demand_right = 0.0
        self.left = 0.0
        self.right = 0.0
        self.stuck: dict[str, float] = {}
        self._idle_steps = 0

    def demand(self, left: float, right: float) -> None:
        self.demand_left = float(left)
        self.demand_right = float(right)

    def stick(self, side: str | None, pressure: float | None = None) -> None:
        """Freeze ``side`` ('left'/'right') at ``pressure`` (default: as it is now);
        ``None`` clears all stuck sides."""
        if side is None:
            self.stuck.clear()
            return
        if side not in ("left", "right"):
            raise ValueError(f"stuck side must be 'left' or 'right', got {side!r}")
        self.stuck[side] = float(getattr(self, side) if pressure is None else pressure)

    def step(self) -> tuple[float, float]:
        dl, dr = self.demand_left, self.demand_right
        if dl == 0.0 and dr == 0.0 and self.left == 0.0 and self.right == 0.0 and not self.stuck:
            # released and idle (the common case): nothing to do once the delay line is empty
            if self._idle_steps > self._n_delay:
                return 0.0, 0.0
            self._idle_steps += 1
        else:
            self._idle_steps = 0
        p = self.params
        self._delay.append((dl, dr))
        tl, tr = self._delay[0] if self._n_delay else self._delay[-1]
        self.left = lag_rate_limit(self.left, tl, self.dt, p.tau, p.rate_limit, p.p_max)
        self.right = lag_rate_limit(self.right, tr, self.dt, p.tau, p.rate_limit, p.p_max)
        if self.stuck:
            if "left" in self.stuck:
                self.left = self.stuck["left"]
            if "right" in self.stuck:
                self.right = self.stuck["right"]
        return self.left, self.right
