"""Equations of motion of the plant: a nonlinear, three-wheel, rolling delta tricycle.

The paper's controller model is the linear 2-DOF bicycle (eqs. 12, 17: beta, psi_dot,
linear tyres, no load transfer, no roll). This plant is deliberately richer, in the
role CarSim played in the paper:

- planar rigid body: v_x, v_y (body axes at the CoG), yaw rate psi_dot, yaw psi,
  position X, Y (eqs. 5, 13-15 without the small-angle steps);
- three wheels with their own spin and Magic-Formula tyres with combined slip
  (:mod:`.tire`), at their own positions: front at (l_f, y_f) steered by delta,
  rear-left at (-l_r, b_l), rear-right at (-l_r, -b_r) (yaw moment of eq. 10 from the
  actual forces, including the lateral force of each rear tyre);
- vertical loads from the CoG accelerations (:mod:`.vertical_loads`),
  through a second-order compliance mode; when a rear load reaches zero, the body rolls about the tipping axis (roll DOF);
- brakes as wheel torques (:mod:`.brakes`), rear drive torque (:mod:`.driver`),
  rolling resistance, aerodynamic drag.

State (:data:`STATE_NAMES`)::

    0 vx   1 vy   2 r (psi_dot)   3 psi   4 X   5 Y
    6 w_f  7 w_rl 8 w_rr          (wheel spins, rad/s)
    9 phi  10 phi_dot             (signed roll about the active tipping axis; 0 when all wheels are down)
    11 ax_lt 12 ay_lt             (CoG accelerations as the load transfer sees them)
    13 ax_lt_dot 14 ay_lt_dot     (their rates)

The load transfer does not follow the CoG acceleration instantly: a second-order
compliance mode (tyre vertical and frame roll/pitch compliance, lt_freq, lt_damping),
    a_lt'' = w^2 (a - a_lt) - 2 zeta w a_lt',
so a fast steer makes the load transfer overshoot, as it does on a real vehicle (the
paper's CarSim vehicle had stiff springs, but compliant tyres). Quasi-static results
(steady cornering, slow ramps) do not depend on it.

Inputs (:class:`Inputs`): delta, drive torque per rear wheel, brake pressure per rear
wheel, and the contact mode (0 all down, +1 left wheel up, -1 right wheel up), which is
a discrete state switched by the caller between steps (:func:`contact_events`).

``derivatives(state, inputs, params)`` is pure (no side effects). It takes any float
sequence (list, tuple, 1-D numpy array) and returns a list of floats: at this size,
scalar ``math`` on Python floats is several times faster than numpy on 13-element
arrays (profiled; the plant must run >= 20x real time at 1 kHz). ``np.asarray`` the
result for vector maths.

This function (with :func:`.integrator.rk4_step` and :func:`contact_events`) is the
readable reference. The Plant steps through :mod:`.fast_step`, the same RK4 step and
contact events written out for speed with the same floating-point operations in the same
order (bit-for-bit equal; ``tests/plant_sim/test_fast_step.py``). A change to the physics
here, in :mod:`.tire` or in :mod:`.vertical_loads` must be mirrored there: those tests fail
until it is.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from .params import VehicleConfig
from .tire import TireConst, tire_constants, wheel_forces
from .vertical_loads import (RollGeometry, critical_angle, ground_loads, lifted_loads,
                             roll_acceleration, roll_geometry)

STATE_NAMES = ("vx", "vy", "r", "psi", "X", "Y", "w_f", "w_rl", "w_rr", "phi", "phi_dot", "ax_lt", "ay_lt",
               "ax_lt_dot", "ay_lt_dot")
(VX, VY, R, PSI, X, Y, W_F, W_RL, W_RR, PHI, PHI_D, AX_LT, AY_LT, AX_LT_D, AY_LT_D) = range(len(STATE_NAMES))
N_STATES = len(STATE_NAMES)

CONTACT_ALL = 0
CONTACT_LEFT_UP = 1
CONTACT_RIGHT_UP = -1

# spin below which the rolling-resistance torque ramps to zero (rad/s)
_W_EPS = 0.5
_sin = math.sin
_cos = math.cos
_sqrt = math.sqrt


class Inputs(NamedTuple):
    delta: float = 0.0          # front road-wheel angle, rad, + = left
    drive_rl: float = 0.0       # drive torque, N m
    drive_rr: float = 0.0
    p_rl: float = 0.0           # brake pressure, bar
    p_rr: float = 0.0
    contact: int = CONTACT_ALL  # 0, +1 (left up), -1 (right up)


class Aux(NamedTuple):
    """Quantities computed on the way to the derivatives (for truth and sensors)."""

    fz_f: float
    fz_rl: float
    fz_rr: float
    ax: float       # CoG acceleration, body x (sum F_x / m)
    ay: float       # CoG acceleration, body y (sum F_y / m)
    fx_f: float     # tyre forces in body axes
    fy_f: float
    fx_rl: float
    fy_rl: float
    fx_rr: float
    fy_rr: float
    kappa_f: float
    kappa_rl: float
    kappa_rr: float
    alpha_f: float
    alpha_rl: float
    alpha_rr: float
    mz: float       # yaw moment about the CoG


class ModelParams(NamedTuple):
    """Everything :func:`derivatives` needs, precomputed once from a :class:`VehicleConfig`."""

    m: float
    J: float
    l_f: float
    l_r: float
    b_l: float
    b_r: float
    y_f: float
    R: float
    I_wf: float
    I_wr: float
    k_drag: float        # 1/2 rho C_d A
    f_r: float
    v_low: float
    brake_gain: float
    w_lt2: float         # (2 pi lt_freq)^2
    c_lt: float          # 2 zeta (2 pi lt_freq)
    tire_f: TireConst
    tire_r: TireConst
    geo: RollGeometry
    # ground_loads() constants: m g l_r / l, m h / l, m g, h m, 1 / b, b_r / b, b_l / b
    gl_f0: float
    gl_kx: float
    gl_mg: float
    gl_ky: float
    gl_inv_b: float
    gl_br: float
    gl_bl: float

    @classmethod
    def from_config(cls, cfg: VehicleConfig) -> "ModelParams":
        v, t = cfg.vehicle, cfg.tire
        fzf0, fzl0, fzr0 = v.static_loads
        # each tyre is Table I at its static load: front C_alpha_f, each rear C_alpha_r / 2
        # (an offset CoG loads the rear tyres unequally; the reference is their mean load)
        tf = tire_constants(v.C_alpha_f, fzf0, t.mu, t.C_y, t.E_y, t.B_x, t.C_x, t.E_x, t.load_sensitivity)
        tr = tire_constants(0.5 * v.C_alpha_r, 0.5 * (fzl0 + fzr0), t.mu, t.C_y, t.E_y, t.B_x, t.C_x, t.E_x,
                            t.load_sensitivity)
        return cls(v.m, v.J, v.l_f, v.l_r, v.b_l, v.b_r, v.y_f, v.wheel_radius, v.I_wheel_front,
                   v.I_wheel_rear, 0.5 * v.air_density * v.drag_area, t.rolling_resistance, t.v_low,
                   cfg.brake.gain, (2 * math.pi * v.lt_freq) ** 2, 2 * v.lt_damping * 2 * math.pi * v.lt_freq,
                   tf, tr, roll_geometry(v),
                   v.m * v.g * v.l_r / v.l, v.m * v.h / v.l, v.m * v.g, v.h * v.m, 1.0 / v.b,
                   v.b_r / v.b, v.b_l / v.b)


def initial_state(speed: float, p: ModelParams) -> list[float]:
    """Straight running at ``speed``, wheels rolling, all three wheels down."""
    w = speed / p.R
    return [float(speed), 0.0, 0.0, 0.0, 0.0, 0.0, w, w, w, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


def _wheel_acc(omega: float, t_net: float, t_brake: float, inertia: float) -> float:
    """Spin acceleration with the brake as Coulomb friction: it opposes rotation with
    t_brake while the wheel turns, and holds a stopped (locked) wheel up to t_brake.
    Forward rolling only (the caller clamps omega >= 0)."""
    if omega > 0.0:
        return (t_net - t_brake) / inertia
    if t_net > t_brake:
        return (t_net - t_brake) / inertia
    return 0.0


def derivatives(x: Sequence[float], u: Inputs, p: ModelParams, _aux: bool = False) -> list[float]:
    """dx/dt at state ``x`` under inputs ``u`` (pure; see module docstring).

    ``_aux=True`` returns ``(dx, Aux)`` instead (that is :func:`evaluate`)."""
    vx, vy, r, psi, _X, _Y, wf, wl, wr, phi, phid, axl, ayl, axld, ayld = x
    delta, td_l, td_r, pb_l, pb_r, contact = u
    (m, J, l_f, l_r, b_l, b_r, y_f, R_w, I_wf, I_wr, k_drag, f_r, v_low, brake_gain, w_lt2, c_lt,
     tire_f, tire_r, geo, gl_f0, gl_kx, gl_mg, gl_ky, gl_inv_b, gl_br, gl_bl) = p  # one unpack (fast_step mirrors this)

    # --- vertical loads and roll ------------------------------------------------------
    if contact == 0:
        # = ground_loads(axl, ayl, geo), eqs. (20), (24), (25), with constants hoisted
        fzf = gl_f0 - gl_kx * axl
        tlat = (y_f * fzf + gl_ky * ayl) * gl_inv_b
        rear = gl_mg - fzf
        fzl = rear * gl_br - tlat
        fzr = rear * gl_bl + tlat
        if fzf < 0.0:
            fzf = 0.0
        if fzl < 0.0:
            fzl = 0.0     # clipped at zero; the caller switches to the roll mode
        if fzr < 0.0:
            fzr = 0.0
        dphi = 0.0
        dphid = 0.0
    else:
        side = 1 if contact > 0 else -1
        theta = phi * side          # >= 0 while the wheel is up
        theta_d = phid * side
        thdd = roll_acceleration(side, theta, axl, ayl, geo)
        fzf, fzl, fzr = lifted_loads(side, theta, theta_d, thdd, axl, ayl, geo)
        dphi = phid
        dphid = thdd * side

    # --- front tyre (steered): contact velocity in wheel axes -------------------------
    vxf = vx - r * y_f
    vyf = vy + r * l_f
    cd = _cos(delta)
    sd = _sin(delta)
    vxw = vxf * cd + vyf * sd
    vyw = vyf * cd - vxf * sd
    fxw, fyw, kf, af = wheel_forces(vxw, vyw, wf, fzf, tire_f, R_w, v_low)
    fxf = fxw * cd - fyw * sd
    fyf = fxw * sd + fyw * cd

    # --- rear tyres (not steered) -----------------------------------------------------
    vyr = vy - r * l_r
    fxl, fyl, kl, al = wheel_forces(vx - r * b_l, vyr, wl, fzl, tire_r, R_w, v_low)
    fxr, fyr, kr, ar = wheel_forces(vx + r * b_r, vyr, wr, fzr, tire_r, R_w, v_low)

    # --- wheel spin: drive, brake (Coulomb), rolling resistance, tyre reaction ---------
    # I_w w' = T_drive - T_rr - F_x R - T_brake. The brake is Coulomb friction: it opposes
    # a turning wheel with its full torque and holds a stopped (locked) one up to it
    # (= _wheel_acc, written out: hot path). Rolling resistance f_r F_z R, ramped in
    # over 0 <= w < _W_EPS so that it vanishes at standstill (w >= 0 always).
    frr = f_r * R_w
    gain_r = brake_gain * R_w
    tn = -frr * fzf * (1.0 if wf >= _W_EPS else wf / _W_EPS) - fxw * R_w
    dwf = tn / I_wf if (wf > 0.0 or tn > 0.0) else 0.0
    tb = gain_r * pb_l if pb_l > 0.0 else 0.0
    tn = td_l - frr * fzl * (1.0 if wl >= _W_EPS else wl / _W_EPS) - fxl * R_w
    dwl = (tn - tb) / I_wr if (wl > 0.0 or tn > tb) else 0.0
    tb = gain_r * pb_r if pb_r > 0.0 else 0.0
    tn = td_r - frr * fzr * (1.0 if wr >= _W_EPS else wr / _W_EPS) - fxr * R_w
    dwr = (tn - tb) / I_wr if (wr > 0.0 or tn > tb) else 0.0

    # --- body: eqs. (5), (10), (13)-(15) with the actual forces ------------------------
    kd = k_drag * _sqrt(vx * vx + vy * vy)
    fy_rear = fyl + fyr         # grouped so that a mirrored run is bit-for-bit a mirror
    fx_sum = fxf + (fxl + fxr) - kd * vx
    fy_sum = fyf + fy_rear - kd * vy
    mz = l_f * fyf - y_f * fxf - l_r * fy_rear + (b_r * fxr - b_l * fxl)   # eq. (10), all forces
    ax = fx_sum / m
    ay = fy_sum / m
    cpsi = _cos(psi)
    spsi = _sin(psi)
    dx = [ax + r * vy,
          ay - r * vx,
          mz / J,
          r,
          vx * cpsi - vy * spsi,
          vx * spsi + vy * cpsi,
          dwf, dwl, dwr,
          dphi, dphid,
          axld,
          ayld,
          w_lt2 * (ax - axl) - c_lt * axld,
          w_lt2 * (ay - ayl) - c_lt * ayld]
    if not _aux:
        return dx
    return dx, Aux(fzf, fzl, fzr, ax, ay, fxf, fyf, fxl, fyl, fxr, fyr, kf, kl, kr, af, al, ar, mz)


def evaluate(x: Sequence[float], u: Inputs, p: ModelParams) -> tuple[list[float], Aux]:
    """Derivatives and the auxiliary outputs (loads, forces, accelerations) at ``x``."""
    return derivatives(x, u, p, True)


def derivatives_array(x: Sequence[float], u: Inputs, p: ModelParams):
    """:func:`derivatives` as a numpy array."""
    import numpy as np

    return np.asarray(evaluate(x, u, p)[0], dtype=float)


def contact_events(x: list[float], contact: int, p: ModelParams) -> tuple[int, bool, str | None, float]:
    """Discrete contact logic after a step; mutates ``x`` (roll states) in place.

    Returns (new contact mode, rolled_over, event, RI) with event in {None, 'lift_left',
    'lift_right', 'touchdown'} and RI from the vertical loads (+-1 with a wheel up):
    - all down and a rear load from the load-transfer accelerations < 0 -> that wheel lifts;
    - wheel up and the roll angle back through 0 -> touchdown (plastic: roll rate -> 0);
    - wheel up and theta >= atan(d / h) (CoG over the tipping axis) -> rolled over.
    Wheel spins never go negative (forward motion only; a brake cannot reverse a wheel).
    """
    if x[W_F] < 0.0:
        x[W_F] = 0.0
    if x[W_RL] < 0.0:
        x[W_RL] = 0.0
    if x[W_RR] < 0.0:
        x[W_RR] = 0.0
    geo = p.geo
    if contact == 0:
        _, fzl, fzr = ground_loads(x[AX_LT], x[AY_LT], geo)
        if fzl < 0.0 and fzl <= fzr:
            return CONTACT_LEFT_UP, False, "lift_left", -1.0
        if fzr < 0.0:
            return CONTACT_RIGHT_UP, False, "lift_right", 1.0
        return 0, False, None, (fzl - fzr) / (fzl + fzr)
    side = 1 if contact > 0 else -1
    theta = x[PHI] * side
    if theta <= 0.0:
        x[PHI] = 0.0
        x[PHI_D] = 0.0
        _, fzl, fzr = ground_loads(x[AX_LT], x[AY_LT], geo)
        fzl, fzr = max(fzl, 0.0), max(fzr, 0.0)
        return 0, False, "touchdown", (fzl - fzr) / (fzl + fzr) if fzl + fzr > 0 else 0.0
    ri = -float(side)
    if theta >= critical_angle(side, geo):
        return contact, True, None, ri
    return contact, False, None, ri


def kinetic_energy(x: Sequence[float], p: ModelParams) -> float:
    """Planar kinetic energy of body and wheels: m v^2/2 + J r^2/2 + sum I w^2/2 (J)."""
    return (0.5 * p.m * (x[VX] ** 2 + x[VY] ** 2) + 0.5 * p.J * x[R] ** 2
            + 0.5 * p.I_wf * x[W_F] ** 2 + 0.5 * p.I_wr * (x[W_RL] ** 2 + x[W_RR] ** 2))
