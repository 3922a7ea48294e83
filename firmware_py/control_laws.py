"""Control laws: from the (validated) estimate to a :class:`BrakeRequest`.

- ``paper`` (Section IV): ``B u = [0, k psi_dot]^T``, i.e. a demanded yaw moment
  ``M_z = k J psi_dot_hat`` (N m), k = -80 1/s, always active above the minimum speed.
  A left turn (psi_dot > 0) gives M_z < 0, which brake_allocation realises on the
  RIGHT rear wheel (eq. 10: braking on the right gives -b_r F_xrr).
- ``threshold`` (ours): brake only while the rollover risk is high. Engages when
  |RI| > ri_on, releases when |RI| < ri_off (hysteresis). While engaged, a PI law on
  the excess ``e = |RI| - ri_off`` gives the pressure of the OUTER rear wheel -- the
  heavily loaded one: RI < 0 (load on the right, left turn) -> right wheel. Braking
  it yaws the vehicle out of the turn and slows it, lowering a_y. Optionally, if
  |RI| stays above ri_on for ``speed_reduction_delay``, both rear wheels get a
  symmetric pressure until release.
- ``off``: never brakes (open loop, for comparison).

Every law returns a request; the one allocation stage applies limits and rate limits.
Laws run only on validated data: the supervisor decides whether they run at all.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Protocol

from .brake_allocation import NO_BRAKING, BrakeRequest
from .calibration import Calibration

# DBC RcuStatus.ControlLaw value table
LAW_CODES = {"off": 0, "paper": 1, "threshold": 2}


class LawInput(NamedTuple):
    """What a law may use (all validated): yaw rate (rad/s), rollover index (-),
    speed (m/s), rear wheel slips (v_front - v_wheel)/v_front (-)."""

    yaw_rate: float
    ri: float
    speed: float
    slip_left: float = 0.0
    slip_right: float = 0.0


def rear_wheel_slips(front: float, rear_left: float, rear_right: float) -> tuple[float, float]:
    """Longitudinal slip of each rear wheel, ``(v_ref - v_wheel) / v_ref`` clamped to
    [0, 1], against the unbraked front wheel's speed ``v_ref`` (m/s, at least 1 m/s so
    that a near stop does not divide by ~0). 0: rolling freely; 1: locked."""
    # min(max(x, 0.0), 1.0) written out the builtins' way (the first argument on ties)
    v_ref = 1.0 if 1.0 > front else front
    slip_l = (v_ref - rear_left) / v_ref
    slip_l = 0.0 if 0.0 > slip_l else slip_l
    slip_l = 1.0 if 1.0 < slip_l else slip_l
    slip_r = (v_ref - rear_right) / v_ref
    slip_r = 0.0 if 0.0 > slip_r else slip_r
    slip_r = 1.0 if 1.0 < slip_r else slip_r
    return slip_l, slip_r


class ControlLaw(Protocol):
    name: str
    code: int

    def step(self, inp: LawInput, dt: float) -> BrakeRequest: ...

    def reset(self) -> None: ...


class OffLaw:
    name, code = "off", LAW_CODES["off"]

    def step(self, inp: LawInput, dt: float) -> BrakeRequest:
        return NO_BRAKING

    def reset(self) -> None:
        pass


class PaperLaw:
    """M_z = k J psi_dot (N m); k in 1/s, J in kg m^2."""

    name, code = "paper", LAW_CODES["paper"]

    def __init__(self, k: float, J: float) -> None:
        self.k, self.J = k, J

    def yaw_moment(self, yaw_rate: float) -> float:
        return self.k * self.J * yaw_rate

    def step(self, inp: LawInput, dt: float) -> BrakeRequest:
        return BrakeRequest(yaw_moment=self.yaw_moment(inp.yaw_rate))

    def reset(self) -> None:
        pass


class ThresholdLaw:
    """Predictive trigger with hysteresis, PI on the excess, outer rear wheel, slip-limited.

    The trigger looks ahead: ``m = |RI| + T_p max(d|RI|/dt, 0)`` (the rising part of a
    low-passed derivative), because on a delta tricycle braking itself unloads the
    rear axle (eq. 20) and moves the lift threshold down: a law that waits for |RI| to
    reach 0.6 brakes into the lift. Engages at ``m > ri_on``, releases at ``m < ri_off``.
    A wheel-slip limiter per wheel cuts the pressure of a wheel whose slip exceeds
    ``slip_max`` and gives it back slowly: a locked rear wheel transmits μ F_z but loses
    its lateral force, the rear slides out and the yaw moment is lost (the paper's
    "tire slips" at high gain).
    """

    name, code = "threshold", LAW_CODES["threshold"]

    def __init__(self, cal: Calibration) -> None:
        t = cal.control.threshold
        self.p = t
        self.b_l, self.b_r = cal.vehicle.b_l, cal.vehicle.b_r
        self.gain = cal.actuator.brake_gain
        self.reset()

    def reset(self) -> None:
        self.engaged = False
        self.integral = 0.0     # bar
        self.high_time = 0.0    # s with the trigger above ri_on since engagement
        self.reducing = False
        self.prev_abs_ri: float | None = None
        self.abs_ri_rate = 0.0  # 1/s, low-passed
        self.cap = [self.p.pressure_max_bar, self.p.pressure_max_bar]   # slip limiter, bar

    def trigger(self, ri: float, dt: float) -> float:
        """``|RI| + T_p max(d|RI|/dt, 0)`` with a first-order low-pass on the rate."""
        r = abs(ri)
        if self.prev_abs_ri is not None and dt > 0:
            a = dt / (self.p.rate_filter_time + dt)
            self.abs_ri_rate += a * ((r - self.prev_abs_ri) / dt - self.abs_ri_rate)
        self.prev_abs_ri = r
        return r + self.p.prediction_time * max(self.abs_ri_rate, 0.0)

    def _slip_limit(self, slips: tuple[float, float], dt: float) -> None:
        p = self.p
        for i, slip in enumerate(slips):
            if slip > p.slip_max:
                self.cap[i] = max(0.0, self.cap[i] - p.slip_release_bar_per_s * dt)
            else:
                self.cap[i] = min(p.pressure_max_bar, self.cap[i] + p.slip_recover_bar_per_s * dt)

    def step(self, inp: LawInput, dt: float) -> BrakeRequest:
        p = self.p
        if not math.isfinite(inp.ri):
            self.reset()
            return NO_BRAKING
        m = self.trigger(inp.ri, dt)
        self._slip_limit((inp.slip_left, inp.slip_right), dt)
        if not self.engaged and m > p.ri_on:
            self.engaged = True
        elif self.engaged and m < p.ri_off:
            self.engaged = False
            self.integral = 0.0
            self.high_time = 0.0
            self.reducing = False
        if not self.engaged:
            return NO_BRAKING
        e = m - p.ri_off
        unsat = p.kp_bar * e + self.integral
        # conditional integration (anti-windup): do not integrate further into saturation
        if not (unsat >= p.pressure_max_bar and e > 0):
            self.integral = min(max(self.integral + p.ki_bar_per_s * e * dt, 0.0), p.pressure_max_bar)
        pressure = min(max(p.kp_bar * e + self.integral, 0.0), p.pressure_max_bar)
        self.high_time = self.high_time + dt if m > p.ri_on else 0.0
        if p.speed_reduction and self.high_time >= p.speed_reduction_delay:
            self.reducing = True
        # outer wheel: RI < 0 -> load on the right -> brake right -> M_z = -b_r F (eq. 10)
        m_z = -self.b_r * self.gain * pressure if inp.ri < 0 else self.b_l * self.gain * pressure
        sym = p.speed_reduction_pressure_bar if self.reducing else 0.0
        return BrakeRequest(yaw_moment=m_z, symmetric_bar=sym, pressure_cap_bar=p.pressure_max_bar,
                            cap_left_bar=self.cap[0], cap_right_bar=self.cap[1])


def make_law(name: str, cal: Calibration) -> ControlLaw:
    """``paper`` | ``threshold`` | ``off``."""
    if name == "paper":
        return PaperLaw(cal.control.paper.k, cal.vehicle.J)
    if name == "threshold":
        return ThresholdLaw(cal)
    if name == "off":
        return OffLaw()
    raise ValueError(f"unknown control law {name!r}; choose paper, threshold or off")
