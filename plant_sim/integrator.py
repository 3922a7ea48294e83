"""Fixed-step integration (classic RK4) on plain float lists.

Inputs are held constant over a step (zero-order hold): the steering angle, drive
torque, brake pressures and contact mode change between physics steps only. At the
plant's 1 ms step the stiffest mode (tyre longitudinal slip at the v_low floor,
lambda ~ C_kappa R^2 / (I_w v_low) ~ 2000 1/s) stays inside RK4's stability region
(|lambda dt| < 2.78).
"""
from __future__ import annotations

from typing import Callable, Sequence, TypeVar

U = TypeVar("U")
P = TypeVar("P")


def rk4_step(f: Callable[[Sequence[float], U, P], list[float]], x: Sequence[float], u: U, p: P,
             h: float) -> list[float]:
    """One RK4 step of dx/dt = f(x, u, p) with u held over [t, t + h]."""
    h2 = 0.5 * h
    k1 = f(x, u, p)
    k2 = f([a + h2 * b for a, b in zip(x, k1)], u, p)
    k3 = f([a + h2 * b for a, b in zip(x, k2)], u, p)
    k4 = f([a + h * b for a, b in zip(x, k3)], u, p)
    h6 = h / 6.0
    return [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]


def euler_step(f: Callable[[Sequence[float], U, P], list[float]], x: Sequence[float], u: U, p: P,
               h: float) -> list[float]:
    """Forward Euler (for convergence tests only)."""
    k = f(x, u, p)
    return [a + h * b for a, b in zip(x, k)]
