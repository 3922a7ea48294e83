"""Vertical wheel loads of a rigid delta tricycle and the roll about its tipping axis.

Geometry (body axes at the CoG, x forward, y left, z up): front contact F at
(l_f, y_f), rear-left RL at (-l_r, b_l), rear-right RR at (-l_r, -b_r); the front
wheel is at mid-track, y_f = (b_l - b_r)/2, which is the b/2 arm of eqs. (22), (23).

**Three wheels down.** Force and moment balance with the CoG acceleration (a_x, a_y)
acting at height h give the three loads in closed form: eq. (20) for the front (with
the physical sign: accelerating moves load rearwards, F_zf = m (g l_r - h a_x) / l;
the paper's "+ h m a_x / l" would need a_x counted positive when braking), then
eqs. (24), (25) for the rear, generalised to a_x != 0. With a_x = 0 and b_l = b_r this
is exactly eq. (26): RI = l (b_r - b_l)/(b l_f) - 2 h l a_y / (b g l_f).

**One rear wheel up.** When the load of a rear wheel would go negative the body
pivots about the *tipping axis* through the front contact and the other rear contact.
The roll angle theta >= 0 about that axis is a degree of freedom::

    I_axis theta'' = m (a_n z - g s)            (inertial overturning vs gravity)
    s = d cos(theta) - h sin(theta)              horizontal CoG distance from the axis
    z = d sin(theta) + h cos(theta)              CoG height
    a_n = a . n                                  acceleration across the axis

with d the ground distance of the CoG from the axis and I_axis = I_xx u_x^2 + I_yy u_y^2
+ m (d^2 + h^2) (parallel axes). The two contacts left carry N = m (g + z'') shared
along the axis; the lifted wheel carries nothing. The vehicle has **rolled over** when
s <= 0: the CoG has passed over the tipping axis (theta >= atan(d / h)).

Signs: the signed body roll angle phi is + theta when the LEFT wheel is up (body rolls
to the right, about +x: ISO 8855) and - theta when the right wheel is up. ``side`` is +1
(left wheel lifted) or -1 (right wheel lifted); side -1 is computed as the mirror image
(a_y -> -a_y, y_f -> -y_f), so left/right results are exact mirrors.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .params import VehicleParams


class RollGeometry(NamedTuple):
    m: float
    g: float
    h: float
    l: float
    b: float
    l_f: float
    l_r: float
    b_l: float
    b_r: float
    y_f: float
    L: float                 # length of either tipping axis, sqrt(l^2 + b^2/4)
    d_left_up: float         # CoG ground distance from the axis F->RR (left wheel lifts)
    d_right_up: float        # ... from the axis F->RL (right wheel lifts)
    I_left_up: float         # roll inertia about F->RR
    I_right_up: float        # roll inertia about F->RL
    wheel_arm: float         # distance of the lifted rear contact from the axis, l b / L


def roll_geometry(v: VehicleParams) -> RollGeometry:
    l, b = v.l, v.b
    L = math.sqrt(l * l + 0.25 * b * b)
    y_f = v.y_f
    d_lu = (v.l_f * 0.5 * b - y_f * l) / L
    d_ru = (v.l_f * 0.5 * b + y_f * l) / L
    ux2, uy2 = (l / L) ** 2, (0.5 * b / L) ** 2
    I_body = v.I_xx * ux2 + v.I_yy * uy2
    return RollGeometry(v.m, v.g, v.h, l, b, v.l_f, v.l_r, v.b_l, v.b_r, y_f, L, d_lu, d_ru,
                        I_body + v.m * (d_lu * d_lu + v.h * v.h), I_body + v.m * (d_ru * d_ru + v.h * v.h),
                        l * b / L)


def ground_loads(ax: float, roll_moment: float, geo: RollGeometry) -> tuple[float, float, float]:
    """(F_zf, F_zrl, F_zrr) with all three wheels down, NOT clipped (a negative rear
    load means that wheel is lifting). Eqs. (20), (24), (25) generalised to a_x != 0, with
    the roll moment about the ground line M_x in place of h m a_y: for a rigid body
    M_x = h m a_y (eq. 26 exactly); for a body rolled by phi on its tyres,
    M_x = K phi + C phi' = m h (a_y cos phi + g sin phi) - I phi'' (see dynamics)."""
    m, b = geo.m, geo.b
    fzf = m * (geo.g * geo.l_r - geo.h * ax) / geo.l
    rear = m * geo.g - fzf
    # lateral transfer, written so that mirroring (M_x -> -M_x, y_f -> -y_f) swaps the
    # rear loads exactly
    t = (geo.y_f * fzf + roll_moment) / b
    return fzf, rear * geo.b_r / b - t, rear * geo.b_l / b + t


def critical_angle(side: int, shift: float, geo: RollGeometry) -> float:
    """theta at which the CoG is over the tipping axis (rollover), atan(d / h)."""
    d = _side(side, 0.0, shift, geo)[0]
    return math.atan2(d, geo.h)


def _side(side: int, ay: float, shift: float, geo: RollGeometry) -> tuple[float, float, float, float]:
    """(d, I, a_y, y_f) in the frame where the lifted wheel is the left one; ``shift`` is
    the CoG's lateral displacement (+ = left) by body roll, which moves it towards or
    away from the tipping axis by shift l / L."""
    if side > 0:
        return geo.d_left_up + shift * geo.l / geo.L, geo.I_left_up, ay, geo.y_f
    return geo.d_right_up - shift * geo.l / geo.L, geo.I_right_up, -ay, -geo.y_f


def roll_acceleration(side: int, theta: float, ax: float, ay: float, shift: float, geo: RollGeometry) -> float:
    """theta'' about the tipping axis with the ``side`` wheel up (theta >= 0):
    I_axis theta'' = m (a_n z - g s)."""
    d, I, ay_, _ = _side(side, ay, shift, geo)
    L = geo.L
    c, s_ = math.cos(theta), math.sin(theta)
    s = d * c - geo.h * s_
    z = d * s_ + geo.h * c
    a_n = (ay_ * geo.l - 0.5 * ax * geo.b) / L
    return geo.m * (a_n * z - geo.g * s) / I


def lifted_loads(side: int, theta: float, theta_d: float, theta_dd: float, ax: float, ay: float, shift: float,
                 geo: RollGeometry) -> tuple[float, float, float]:
    """(F_zf, F_zrl, F_zrr) with the ``side`` rear wheel up (its load is 0).

    N = m (g + z'') shared between F and the remaining rear contact R by where the
    resultant of gravity and inertia meets the ground, projected on the axis F->R."""
    d, _, ay_, y_f = _side(side, ay, shift, geo)
    c, s_ = math.cos(theta), math.sin(theta)
    s = d * c - geo.h * s_
    z = d * s_ + geo.h * c
    gz = geo.g + theta_dd * s - theta_d * theta_d * z   # g + z''
    if gz <= 1e-6:
        return 0.0, 0.0, 0.0      # body thrown upwards: nothing presses on the road
    L2 = geo.L * geo.L
    lam = (geo.l_f * geo.l + 0.5 * y_f * geo.b + z * (ax * geo.l + 0.5 * ay_ * geo.b) / gz) / L2
    lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
    n = geo.m * gz
    fz_other = n * lam
    fzf = n - fz_other
    if side > 0:
        return fzf, 0.0, fz_other
    return fzf, fz_other, 0.0


def rollover_index(fzrl: float, fzrr: float) -> float:
    """RI = (F_zrl - F_zrr) / (F_zrl + F_zrr), eq. (19); 0 if both rear wheels are unloaded."""
    tot = fzrl + fzrr
    if tot <= 0.0:
        return 0.0
    return (fzrl - fzrr) / tot


def body_tilt(phi: float, geo: RollGeometry) -> tuple[float, float]:
    """(roll about x, pitch about y) of the body for a signed roll phi about the active
    tipping axis: the rotation vector is theta (l/L, b/(2L), 0) for the left wheel up
    and mirrored for the right, so both tilt the nose down."""
    return phi * geo.l / geo.L, abs(phi) * 0.5 * geo.b / geo.L
