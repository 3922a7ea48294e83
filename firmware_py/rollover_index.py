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
"""
from __future__ import annotations

from dataclasses import dataclass

from .bicycle_model import BicycleModel
from .calibration import VehicleParams


@dataclass(frozen=True)
class RolloverIndex:
    """Eqs. (26) and (29) for one calibrated vehicle."""

    static_term: float     # l (b_r - b_l) / (b l_f), dimensionless
    accel_gain: float      # 2 h l / (b g l_f), per m/s^2

    @classmethod
    def from_vehicle(cls, p: VehicleParams) -> "RolloverIndex":
        l, b = p.l_f + p.l_r, p.b_l + p.b_r
        return cls(l * (p.b_r - p.b_l) / (b * p.l_f), 2.0 * p.h * l / (b * p.g * p.l_f))

    def from_accel(self, a_y: float) -> float:
        """Eq. (26): RI from a lateral acceleration a_y (m/s^2, positive = left)."""
        return self.static_term - self.accel_gain * a_y

    def lift_accel(self, side: int = +1) -> float:
        """a_y at which |RI| reaches 1 (wheel lift) on side +1 (RI = -1, left wheel
        lifts, a_y > 0) or -1 (RI = +1)."""
        target = -1.0 if side > 0 else 1.0
        return (self.static_term - target) / self.accel_gain


def ri_measured(ri: RolloverIndex, a_y: float) -> float:
    """Eq. (26) with the measured lateral acceleration."""
    return ri.from_accel(a_y)


def ri_model(ri: RolloverIndex, model: BicycleModel, beta: float, yaw_rate: float, delta: float, v: float) -> float:
    """Eq. (29): eq. (26) with a_y from eq. (28) at the estimated state [beta, psi_dot]."""
    return ri.from_accel(model.lateral_accel(beta, yaw_rate, delta, v))


def fuse(ri_from_model: float, ri_from_measurement: float) -> float:
    """Control index: the larger-magnitude of the two (sign kept)."""
    return ri_from_model if abs(ri_from_model) >= abs(ri_from_measurement) else ri_from_measurement
