"""Allocation of a demanded yaw moment to the rear brakes: the one stage every law ends in.

Eq. (10): ``J psi_ddot = l_f F_yf - l_r F_yr + b_l F_xrl - b_r F_xrr`` with the braking
forces F_xrl, F_xrr as positive magnitudes. Braking the LEFT rear wheel gives a
positive (counter-clockwise, to the left) yaw moment ``+b_l F_xrl``; braking the RIGHT
one a negative moment ``-b_r F_xrr``. A moment M_z is therefore realised by ONE wheel::

    M_z > 0:  P_left  = M_z / (b_l * brake_gain)        (paper: F_x = 380 P)
    M_z < 0:  P_right = -M_z / (b_r * brake_gain)

A symmetric part (the threshold law's speed reduction) may be added to both sides.
Then: pressure limit, rate limit (rise and release), no negative pressure, and an
interlock so that the yaw-moment part never brakes both sides at once -- when the
requested side changes, the other side is released (to the symmetric level) first.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .calibration import ActuatorParams, CalibratedVehicle


class BrakeRequest(NamedTuple):
    """What a control law asks for. ``yaw_moment`` in N m (eq. 10 sign), the rest in bar."""

    yaw_moment: float = 0.0
    symmetric_bar: float = 0.0
    pressure_cap_bar: float = math.inf
    cap_left_bar: float = math.inf      # per-wheel caps (a law's wheel-slip limiter)
    cap_right_bar: float = math.inf


NO_BRAKING = BrakeRequest()


class BrakeAllocator:
    """Stateful allocation (it owns the rate limit); one instance per RCU."""

    def __init__(self, vehicle: CalibratedVehicle, actuator: ActuatorParams) -> None:
        self.b_l, self.b_r = vehicle.b_l, vehicle.b_r
        self.act = actuator
        self.left = 0.0     # bar, last output
        self.right = 0.0
        self.side = 0       # side carrying the yaw part now: +1 left, -1 right, 0 none

    def reset(self) -> None:
        self.left = self.right = 0.0
        self.side = 0

    def pressures_for(self, yaw_moment: float) -> tuple[float, float]:
        """Unlimited (left, right) pressures in bar that produce ``yaw_moment`` (N m)."""
        g = self.act.brake_gain
        if yaw_moment > 0:
            return yaw_moment / (self.b_l * g), 0.0
        if yaw_moment < 0:
            return 0.0, -yaw_moment / (self.b_r * g)
        return 0.0, 0.0

    def yaw_moment_of(self, left_bar: float, right_bar: float) -> float:
        """Yaw moment (N m) that pressures produce, eq. (10) with F_x = brake_gain P."""
        g = self.act.brake_gain
        return self.b_l * g * left_bar - self.b_r * g * right_bar

    def tyre_limited_moment(self, left_bar: float, right_bar: float, ri: float, rear_load: float,
                            mu: float) -> float:
        """Yaw moment (N m) the brakes can actually produce: each wheel's braking force
        ``brake_gain P`` capped at ``mu F_z`` of that wheel, with the rear load
        ``rear_load`` (N) split by the rollover index, eq. (19):
        F_zrl = rear_load (1 + RI)/2, F_zrr = rear_load (1 - RI)/2."""
        # min()/max() written out as the builtins evaluate them (the first argument on ties)
        g = self.act.brake_gain
        if math.isfinite(ri):
            ri = -1.0 if -1.0 > ri else ri          # max(ri, -1.0)
            ri = 1.0 if 1.0 < ri else ri            # min(.., 1.0)
        else:
            ri = 0.0
        f_l = g * (0.0 if 0.0 > left_bar else left_bar)
        lim = mu * rear_load * (1.0 + ri) * 0.5
        f_l = lim if lim < f_l else f_l
        f_r = g * (0.0 if 0.0 > right_bar else right_bar)
        lim = mu * rear_load * (1.0 - ri) * 0.5
        f_r = lim if lim < f_r else f_r
        return self.b_l * f_l - self.b_r * f_r

    def step(self, req: BrakeRequest, dt: float, scale: float = 1.0) -> tuple[float, float]:
        """Next (left, right) pressure demand in bar for request ``req`` after ``dt`` s.
        ``scale`` multiplies the pressure limit (DEGRADED)."""
        # min()/max() written out as the builtins evaluate them (the first argument on ties)
        isfinite = math.isfinite
        dt = dt if dt > 0 and isfinite(dt) else 0.0
        act = self.act
        cap, rcap = act.pressure_max_bar, req.pressure_cap_bar
        cap = rcap if rcap < cap else cap                      # min(pressure_max, cap of the law)
        s1 = scale if scale < 1.0 else 1.0                     # max(0.0, min(1.0, scale))
        cap = cap * (s1 if s1 > 0.0 else 0.0)
        if not isfinite(cap) or cap < 0:
            cap = 0.0
        m = req.yaw_moment
        if not isfinite(m):
            m = 0.0
        sym = req.symmetric_bar
        if not isfinite(sym):
            sym = 0.0
        sym = 0.0 if 0.0 > sym else sym                        # min(max(sym, 0.0), cap)
        sym = cap if cap < sym else sym
        tl, tr = self.pressures_for(m)
        want = 1 if tl > 0 else (-1 if tr > 0 else 0)
        tl, tr = tl + sym, tr + sym                            # min(t + sym, cap)
        tl = cap if cap < tl else tl
        tr = cap if cap < tr else tr
        if req.cap_left_bar < tl:
            c = req.cap_left_bar
            tl = 0.0 if 0.0 > c else c
        if req.cap_right_bar < tr:
            c = req.cap_right_bar
            tr = 0.0 if 0.0 > c else c
        # interlock: the side being released must be down to the symmetric level
        # before the other side takes the yaw part
        if want == 1 and self.right > sym:
            tl, tr = min(tl, max(sym, self.left if self.side == 1 else sym)), sym
        elif want == -1 and self.left > sym:
            tl, tr = sym, min(tr, max(sym, self.right if self.side == -1 else sym))
        up, down = act.rate_up_bar_per_s * dt, act.rate_down_bar_per_s * dt
        self.left = left = _limit(tl, self.left, up, down, cap)
        self.right = right = _limit(tr, self.right, up, down, cap)
        self.side = 1 if left > right else (-1 if right > left else 0)
        return left, right

    def ramp_to_zero(self, dt: float) -> tuple[float, float]:
        """Release both sides at the fail-safe ramp rate (never rises)."""
        dt = dt if dt > 0 and math.isfinite(dt) else 0.0
        d = self.act.failsafe_ramp_bar_per_s * dt
        self.left = max(0.0, self.left - d)
        self.right = max(0.0, self.right - d)
        self.side = 1 if self.left > self.right else (-1 if self.right > self.left else 0)
        return self.left, self.right


def _limit(target: float, prev: float, up: float, down: float, cap: float) -> float:
    """Rate limit towards ``target`` (itself clamped to [0, cap]); never negative. A
    pressure above a lowered cap comes down at the release rate, not in one step."""
    # = max(0.0, min(max(min(max(target, 0.0), cap), prev - down), prev + up)), the
    # builtins' way (the first argument on ties)
    target = 0.0 if 0.0 > target else target
    target = cap if cap < target else target
    lo = prev - down
    out = lo if lo > target else target
    hi = prev + up
    out = hi if hi < out else out
    return out if out > 0.0 else 0.0
