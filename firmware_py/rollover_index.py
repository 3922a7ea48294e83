"""Rollover index of the delta tricycle, Section III.

RI = (F_zrl - F_zrr) / (F_zrl + F_zrr)                                   (19)

+1: the right rear wheel carries nothing (about to roll over to the left); -1: the
left rear wheel lifts (roll-over to the right). From the static balances (20)-(25),
with b = b_l + b_r and l = l_f + l_r::

    RI = l (b_r - b_l) / (b l_f)  -  2 h l a_y / (b g l_f)                 (26)

The first term is the static contribution of a CoG that is not laterally centred
(b_l != b_r); the paper derives it but controls only the centred case. Both indices
below keep it. A left turn (a_y > 0) gives RI < 0: the load moves to the right
(outer) rear wheel. Table I, g = 9.81: a_y = 3 m/s^2 -> RI = -0.5775.

- :func:`ri_measured`  eq. (26) with the measured a_y (IMU).
- :func:`ri_model`     eq. (29): eq. (26) with a_y from the model output (28) and the
  estimated state, i.e. a filtered a_y that follows the steering input.
- :func:`fuse`         the index the controller uses: the one of larger magnitude
  (conservative: a fault or lag in one source cannot hide a high risk seen by the other;
  both come from validated inputs only).

Longitudinal acceleration (an extension, calibration ``control.ri_with_accel_long``):
eq. (26) assumes a_x = 0 (constant speed, after eq. 20). Keeping eq. (20)'s term, with
the physical sign (braking, a_x < 0, loads the front: F_zf = m (g l_r - h a_x) / l),
the rear axle carries m (g l_f + h a_x) / l and::

    RI = l [(b_r - b_l) g - 2 h a_y] / (b (g l_f + h a_x))              (26 with a_x)

which is eq. (26) exactly for a_x = 0. Braking raises |RI| at the same a_y -- on a
delta tricycle the rear unloads -- and brakes are this controller's only actuator.
"""
from __future__ import annotations

from dataclasses import dataclass

from .bicycle_model import BicycleModel
from .calibration import CalibratedVehicle


@dataclass(frozen=True)
class RolloverIndex:
    """Eqs. (26) and (29) for one calibrated vehicle."""

    static_term: float     # l (b_r - b_l) / (b l_f), dimensionless
    accel_gain: float      # 2 h l / (b g l_f), per m/s^2
    h_over_gl_f: float = 0.0   # h / (g l_f), per m/s^2: a_x term of the rear load

    @classmethod
    def from_vehicle(cls, p: CalibratedVehicle) -> "RolloverIndex":
        l, b = p.l_f + p.l_r, p.b_l + p.b_r
        return cls(l * (p.b_r - p.b_l) / (b * p.l_f), 2.0 * p.h * l / (b * p.g * p.l_f), p.h / (p.g * p.l_f))

    def from_accel(self, a_y: float, a_x: float = 0.0) -> float:
        """Eq. (26): RI from a lateral acceleration a_y (m/s^2, positive = left); with a
        longitudinal acceleration a_x (m/s^2, positive = forward) the rear-axle load of
        eq. (20) is kept (module docstring). a_x = 0 gives eq. (26) as printed."""
        if a_x == 0.0:
            return self.static_term - self.accel_gain * a_y
        # scale of the rear load against the static one, floored so a nonsense a_x
        # cannot divide by zero (the floor is far beyond any braking: a_x = -0.9 g l_f/h)
        f = max(1.0 + a_x * self.h_over_gl_f, 0.1)
        return (self.static_term - self.accel_gain * a_y) / f

    def lift_accel(self, side: int = +1) -> float:
        """a_y at which |RI| reaches 1 (wheel lift) on side +1 (RI = -1, left wheel
        lifts, a_y > 0) or -1 (RI = +1)."""
        target = -1.0 if side > 0 else 1.0
        return (self.static_term - target) / self.accel_gain


def ri_measured(ri: RolloverIndex, a_y: float, a_x: float = 0.0) -> float:
    """Eq. (26) with the measured lateral (and optionally longitudinal) acceleration."""
    return ri.from_accel(a_y, a_x)


def ri_model(ri: RolloverIndex, model: BicycleModel, beta: float, yaw_rate: float, delta: float, v: float,
             a_x: float = 0.0) -> float:
    """Eq. (29): eq. (26) with a_y from eq. (28) at the estimated state [beta, psi_dot]."""
    return ri.from_accel(model.lateral_accel(beta, yaw_rate, delta, v), a_x)


def fuse(ri_from_model: float, ri_from_measurement: float) -> float:
    """Control index: the larger-magnitude of the two (sign kept)."""
    return ri_from_model if abs(ri_from_model) >= abs(ri_from_measurement) else ri_from_measurement
