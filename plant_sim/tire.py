"""Tyres: Pacejka Magic Formula with combined slip, per wheel.

Pure slip (Pacejka's simple form)::

    F = D sin(C atan(B x - E (B x - atan(B x)))),   D = mu F_z

Lateral: x = alpha (rad), with B_y chosen so that B_y C_y D equals the cornering
stiffness at that load, C_alpha(F_z) = C_alpha0 * z * (1 + q (1 - z)), z = F_z / F_z0.
At the static load (z = 1) this is Table I: C_alpha_f for the front tyre, C_alpha_r / 2
for each rear tyre - the paper's linear eqs. (7), (8) are the slope at the origin.
Longitudinal: x = kappa, B_x fixed (slip stiffness ~ B_x C_x mu F_z, linear in load).

Combined slip ("normalised slip" method): each slip is scaled by its own peak slip,
s_x = kappa / kappa_peak, s_y = alpha / alpha_peak, and both forces are driven by the
resultant rho = |(s_x, s_y)|:  F_x = D f_x(rho) s_x / rho,  F_y = D f_y(rho) s_y / rho.
Braking therefore eats lateral grip, and a locked wheel (kappa = -1, rho >> 1) slides
with a force along the slip direction: its lateral force collapses to ~ mu F_z sin(alpha).

Sign conventions (SI, body axes x forward, y left): alpha > 0 gives F_y > 0, as the
paper's alpha_f = delta - beta - l_f psi_dot / v (eq. 3); kappa > 0 is traction.
"""
from __future__ import annotations

import math
from typing import NamedTuple



def magic_formula(x: float, B: float, C: float, D: float, E: float) -> float:
    """Magic Formula F = D sin(C atan(B x - E (B x - atan(B x)))) for input ``x``
    (the one tyre formula: both directions of :func:`combined_forces` use it)."""
    bx = B * x
    return D * math.sin(C * math.atan(bx - E * (bx - math.atan(bx))))


def peak_input(C: float, E: float) -> float:
    """X* = B x at which the Magic Formula peaks: C atan(X - E (X - atan X)) = pi/2.

    Needs 1 < C < 2 and E < 1 (then X - E (X - atan X) increases monotonically)."""
    if not (1.0 < C < 2.0) or not E < 1.0:
        raise ValueError(f"Magic Formula needs 1 < C < 2 and E < 1 for a peak, got C={C}, E={E}")
    target = math.tan(math.pi / (2.0 * C))
    lo, hi = 0.0, 1.0
    while hi - E * (hi - math.atan(hi)) < target:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid - E * (mid - math.atan(mid)) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def slips(vx: float, vy: float, omega: float, R: float, v_low: float) -> tuple[float, float]:
    """(kappa, alpha) from the contact-point velocity in wheel axes and the wheel spin.

    kappa = (omega R - v_x) / max(|v_x|, v_low), alpha = atan(-v_y / max(|v_x|, v_low)).
    The floor v_low keeps both finite at rest and at lock (no 0/0, no NaN); below it
    the tyre acts as a stiff damper, which is all a 1 ms fixed-step integrator can take.
    """
    den = vx if vx > 0.0 else -vx
    if den < v_low:
        den = v_low
    return (omega * R - vx) / den, math.atan(-vy / den)


class TireConst(NamedTuple):
    """Per-wheel constants, precomputed once (see :func:`tire_constants`)."""

    mu: float
    B_x: float
    C_x: float
    E_x: float
    C_y: float
    E_y: float
    X_px: float       # B_x kappa at the longitudinal peak
    X_py: float       # B_y alpha at the lateral peak
    C_alpha0: float   # cornering stiffness at Fz0
    Fz0: float        # reference (static) load
    q: float          # load sensitivity of C_alpha
    k_by: float       # C_alpha0 / (C_y mu Fz0): B_y = k_by (1 + q (1 - z))


def tire_constants(C_alpha0: float, Fz0: float, mu: float, C_y: float, E_y: float,
                   B_x: float, C_x: float, E_x: float, q: float) -> TireConst:
    if Fz0 <= 0:
        raise ValueError(f"reference load must be > 0, got {Fz0}")
    return TireConst(mu, B_x, C_x, E_x, C_y, E_y, peak_input(C_x, E_x), peak_input(C_y, E_y),
                     C_alpha0, Fz0, q, C_alpha0 / (C_y * mu * Fz0))


def lateral_B(Fz: float, tc: TireConst) -> float:
    """B_y at load F_z so that B_y C_y mu F_z = C_alpha(F_z)."""
    b = tc.k_by * (1.0 + tc.q * (1.0 - Fz / tc.Fz0))
    return b if b > 1e-9 else 1e-9


def combined_forces(kappa: float, alpha: float, Fz: float, tc: TireConst) -> tuple[float, float]:
    """(F_x, F_y) in wheel axes for slips kappa, alpha at vertical load F_z >= 0.

    Normalised slips s_x = B_x kappa / X*_x, s_y = B_y alpha / X*_y and their resultant
    rho drive both Magic Formulas, F_i = (D / rho) MF_i(rho X*_i) s_i (module docstring).
    A wheel off the ground (F_z <= 0) transmits nothing."""
    if Fz <= 0.0:
        return 0.0, 0.0
    sx = tc.B_x * kappa / tc.X_px
    sy = lateral_B(Fz, tc) * alpha / tc.X_py
    rho = math.sqrt(sx * sx + sy * sy)
    D = tc.mu * Fz
    if rho < 1e-9:
        # limit of MF(rho X*)/rho is C X* (slope at the origin): F = C_kappa kappa, C_alpha alpha
        return D * tc.C_x * tc.X_px * sx, D * tc.C_y * tc.X_py * sy
    k = D / rho
    return (magic_formula(rho, tc.X_px, tc.C_x, k, tc.E_x) * sx,
            magic_formula(rho, tc.X_py, tc.C_y, k, tc.E_y) * sy)


def wheel_forces(vx: float, vy: float, omega: float, Fz: float, tc: TireConst, R: float,
                 v_low: float) -> tuple[float, float, float, float]:
    """(F_x, F_y, kappa, alpha) in wheel axes from the contact-point velocity (v_x, v_y)
    in wheel axes, the spin omega and the load F_z: :func:`slips`, then
    :func:`combined_forces`."""
    kappa, alpha = slips(vx, vy, omega, R, v_low)
    fx, fy = combined_forces(kappa, alpha, Fz, tc)
    return fx, fy, kappa, alpha


def pure_lateral(alpha: float, Fz: float, tc: TireConst) -> float:
    """Pure-slip lateral force (kappa = 0), for tests and plots."""
    return combined_forces(0.0, alpha, Fz, tc)[1]


def pure_longitudinal(kappa: float, Fz: float, tc: TireConst) -> float:
    """Pure-slip longitudinal force (alpha = 0), for tests and plots."""
    return combined_forces(kappa, 0.0, Fz, tc)[0]
