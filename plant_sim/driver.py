"""The driver: throttle (rear-wheel drive) and, for ISO 3888-1, a path-following steerer.

Throttle: a surprised driver keeps the pedal where it was. The drive torque is the
constant that balances rolling resistance and aerodynamic drag at the initial speed,
split equally between the rear wheels (open differential: equal torque each side), so
the vehicle holds its speed on a straight road and does NOT react to the controller's
braking or to the speed lost in a turn.

Path follower: pure pursuit on the lane centreline with a preview distance
max(preview_min, v * preview_time), road-wheel angle
    delta = atan(2 l sin(alpha_e) / L_d),
alpha_e the angle between the heading and the line to the preview point, then rate-
and angle-limited like a human hand.
"""
from __future__ import annotations

import math
from typing import Callable

from .params import DriverParams, VehicleConfig


def hold_drive_torque(cfg: VehicleConfig, speed: float, throttle: str | None = None) -> float:
    """Drive torque per rear wheel (N m) holding ``speed`` on a straight, level road:
    R (f_r m g + 1/2 rho C_d A v^2) / 2. Zero if the throttle is 'off'."""
    if (throttle or cfg.driver.throttle) == "off":
        return 0.0
    v = cfg.vehicle
    resist = cfg.tire.rolling_resistance * v.m * v.g + 0.5 * v.air_density * v.drag_area * speed * speed
    return 0.5 * resist * v.wheel_radius


class PreviewDriver:
    """Pure-pursuit steering on a path y = path(x) (x roughly along the initial heading)."""

    def __init__(self, path: Callable[[float], float], wheelbase: float, params: DriverParams,
                 steer_limit: float, dt_hint: float = 0.001) -> None:
        self.path = path
        self.l = wheelbase
        self.params = params
        self.steer_limit = abs(steer_limit)
        self._delta = 0.0
        self._t_last: float | None = None

    def reset(self) -> None:
        self._delta = 0.0
        self._t_last = None

    def steer(self, t: float, x: float, y: float, psi: float, speed: float) -> float:
        p = self.params
        ld = max(p.preview_min, speed * p.preview_time)
        # preview point: the path at distance ~ld ahead along x
        xt = x + ld * math.cos(psi) if math.cos(psi) > 0.3 else x + ld
        yt = self.path(xt)
        alpha_e = math.atan2(yt - y, xt - x) - psi
        alpha_e = math.atan2(math.sin(alpha_e), math.cos(alpha_e))
        target = math.atan(2.0 * self.l * math.sin(alpha_e) / ld)
        lim = self.steer_limit
        target = max(-lim, min(lim, target))
        # human hand: limited steering rate
        if self._t_last is None:
            self._delta = 0.0
            dt = 0.0
        else:
            dt = t - self._t_last
        self._t_last = t
        max_step = p.steer_rate_max * dt
        d = target - self._delta
        if d > max_step:
            d = max_step
        elif d < -max_step:
            d = -max_step
        self._delta += d
        return self._delta


class SpeedHold:
    """Throttle mode 'speed': a PI controller on the rear drive torque that holds the
    initial speed v0 (a driver on a proving ground, or a cruise control)::

        T = T_hold(v0) + (R / 2) m (k_p e + k_i integral(e)),  e = v0 - v,  T >= 0

    (per rear wheel; no engine braking: the integral stops while T is clamped at 0).
    Used by ramp-steer so that the lift a_y it reports is the constant-speed,
    quasi-static threshold: deceleration itself lowers a delta trike's lift threshold."""

    def __init__(self, cfg: VehicleConfig, v0: float) -> None:
        self.v0 = v0
        self.base = hold_drive_torque(cfg, v0, "hold")
        self.k = 0.5 * cfg.vehicle.wheel_radius * cfg.vehicle.m
        self.kp, self.ki = cfg.driver.speed_kp, cfg.driver.speed_ki
        self.integral = 0.0

    def torque(self, speed: float, dt: float) -> float:
        e = self.v0 - speed
        t = self.base + self.k * (self.kp * e + self.ki * (self.integral + e * dt))
        if t > 0.0:
            self.integral += e * dt
            return t
        return 0.0
