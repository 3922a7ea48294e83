"""Fixed-step integration (classic RK4).

Inputs are held constant over a step (zero-order hold): the steering angle, drive
torque, brake pressures and contact mode change between physics steps only. At the
plant's 1 ms step the stiffest mode (tyre longitudinal slip at the v_low floor,
lambda ~ C_kappa R^2 / (I_w v_low) ~ 2000 1/s) stays inside RK4's stability region
(|lambda dt| < 2.78).

Written on indexable float vectors with explicit loops so that the same source runs in
CPython (the reference) and compiled by numba (:mod:`.fast_step`).
"""
from __future__ import annotations

from typing import Callable, Sequence, TypeVar

import numpy as np

U = TypeVar("U")
P = TypeVar("P")


def _offset(x: Sequence[float], a: float, k: Sequence[float]) -> np.ndarray:
    """x + a k as a new float array."""
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = x[i] + a * k[i]
    return out


def rk4_step(f: Callable[[Sequence[float], U, P], Sequence[float]], x: Sequence[float], u: U, p: P,
             h: float) -> np.ndarray:
    """One RK4 step of dx/dt = f(x, u, p) with u held over [t, t + h]:
    x + h/6 (k1 + 2 k2 + 2 k3 + k4), k1 = f(x), k2 = f(x + h/2 k1), k3 = f(x + h/2 k2),
    k4 = f(x + h k3)."""
    h_half = 0.5 * h
    slope_start = f(x, u, p)
    slope_mid1 = f(_offset(x, h_half, slope_start), u, p)
    slope_mid2 = f(_offset(x, h_half, slope_mid1), u, p)
    slope_end = f(_offset(x, h, slope_mid2), u, p)
    h_sixth = h / 6.0
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = x[i] + h_sixth * (slope_start[i] + 2.0 * (slope_mid1[i] + slope_mid2[i]) + slope_end[i])
    return out
