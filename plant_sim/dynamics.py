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
- body roll on the rear tyres as a degree of freedom (roll axis at the ground, stiffness
  K = ``roll_stiffness``, damping C = ``roll_damping``, inertia I = I_xx + m h^2)::

      I phi_b'' = m h (a_y cos phi_b + g sin phi_b) - K phi_b - C phi_b'

  The tyres carry the roll moment M_x = K phi_b + C phi_b' as the lateral load transfer
  (:func:`.vertical_loads.ground_loads`); in steady state M_x = m h a_y + m g h phi_b, the
  rigid eq. (26) moment plus the outward shift of the CoG, so the same two parameters
  give the static roll (~1.5 deg at lift, ~5 % lower lift a_y) and the dynamic overshoot.
  ``roll_stiffness = inf`` is the rigid body, realised as a stiff, well damped 25 Hz mode
  (static roll at lift < 0.3 mrad: 0.05 % on the lift threshold);
- the longitudinal load transfer (pitch) follows a_x through a second-order compliance
  mode (pitch_freq, pitch_damping), a_lt'' = w^2 (a_x - a_lt) - 2 zeta w a_lt';
- when a rear load reaches zero the vehicle tips about the axis through the front and the
  other rear contact (:mod:`.vertical_loads`), driven by the lateral acceleration the roll
  spring carries, a_y,eq = M_x / (m h) - g sin phi_b, with the CoG shifted by body roll;
- tyre relaxation: each tyre's force-producing slip angle lags the kinematic one,
  alpha' = (alpha_kin - alpha) v / sigma (``relaxation_length`` sigma; 0 = no lag);
- brakes as wheel torques (:mod:`.brakes`), rear drive torque (:mod:`.driver`),
  rolling resistance, aerodynamic drag.

State (:data:`STATE_NAMES`)::

    0 vx   1 vy   2 r (psi_dot)   3 psi   4 X   5 Y
    6 w_f  7 w_rl 8 w_rr          (wheel spins, rad/s)
    9 phi  10 phi_dot             (signed roll about the active tipping axis; 0 when all wheels are down)
    11 ax_lt 12 roll              (longitudinal load-transfer acceleration; body roll phi_b, + = left up)
    13 ax_lt_dot 14 roll_rate
    15 alpha_f 16 alpha_rl 17 alpha_rr   (lagged slip angles, rad)

Inputs (:class:`Inputs`): delta, drive torque per rear wheel, brake pressure per rear
wheel, and the contact mode (0 all down, +1 left wheel up, -1 right wheel up), which is
a discrete state switched by the caller between steps (:func:`contact_events`).

``derivatives(state, inputs, params)`` (CommonRoad's ``f(x, u, p)``) is pure: it takes
any indexable float vector (numpy array, list, tuple) and returns a tuple of floats.
It and everything it calls (:mod:`.tire`, :mod:`.vertical_loads`, :func:`.brakes.brake_torque`,
:func:`.integrator.rk4_step`, :func:`contact_events`) are THE physics, written once, to be
read and changed here. The Plant steps through :mod:`.fast_step`, which compiles these same
functions with numba; that is why they use only scalar maths, tuples, NamedTuples and
small arrays (``tests/plant_sim/test_fast_step.py`` holds both paths equal bit for bit).
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

from .brakes import brake_torque
from .params import VehicleConfig
from .tire import TireConst, combined_forces, slips, tire_constants
from .vertical_loads import (RollGeometry, critical_angle, ground_loads, lifted_loads, roll_acceleration,
                             roll_geometry, rollover_index)

STATE_NAMES = ("vx", "vy", "r", "psi", "X", "Y", "w_f", "w_rl", "w_rr", "phi", "phi_dot", "ax_lt", "roll",
               "ax_lt_dot", "roll_rate", "alpha_f", "alpha_rl", "alpha_rr")
(VX, VY, R, PSI, X, Y, W_F, W_RL, W_RR, PHI, PHI_D, AX_LT, ROLL, AX_LT_D, ROLL_D, ALPHA_F, ALPHA_RL,
 ALPHA_RR) = range(len(STATE_NAMES))

# the stiff mode that stands for roll_stiffness = inf (rigid body): frequency, damping ratio
RIGID_ROLL_FREQ = 25.0
RIGID_ROLL_DAMPING = 0.7
N_STATES = len(STATE_NAMES)

CONTACT_ALL = 0
CONTACT_LEFT_UP = 1
CONTACT_RIGHT_UP = -1

# spin below which the rolling-resistance torque ramps to zero (rad/s)
_W_EPS = 0.5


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
    w_lt2: float         # (2 pi pitch_freq)^2
    c_lt: float          # 2 zeta (2 pi pitch_freq)
    roll_K: float        # N m/rad (finite: inf is mapped to the rigid mode)
    roll_C: float        # N m s/rad
    roll_I: float        # kg m^2, I_xx + m h^2 about the roll axis at the ground
    sigma: float         # m, relaxation length
    tire_f: TireConst
    tire_r: TireConst
    geo: RollGeometry

    @classmethod
    def from_config(cls, cfg: VehicleConfig) -> "ModelParams":
        v, t = cfg.vehicle, cfg.tire
        fzf0, fzl0, fzr0 = v.static_loads
        # each tyre is Table I at its static load: front C_alpha_f, each rear C_alpha_r / 2
        # (an offset CoG loads the rear tyres unequally; the reference is their mean load)
        tf = tire_constants(v.C_alpha_f, fzf0, t.mu, t.C_y, t.E_y, t.B_x, t.C_x, t.E_x, t.load_sensitivity)
        tr = tire_constants(0.5 * v.C_alpha_r, 0.5 * (fzl0 + fzr0), t.mu, t.C_y, t.E_y, t.B_x, t.C_x, t.E_x,
                            t.load_sensitivity)
        roll_I = v.I_xx + v.m * v.h * v.h
        K, C = v.roll_stiffness, v.roll_damping
        if math.isinf(K):
            w = 2 * math.pi * RIGID_ROLL_FREQ
            K, C = roll_I * w * w + v.m * v.g * v.h, 2 * RIGID_ROLL_DAMPING * roll_I * w
        w_p = 2 * math.pi * v.pitch_freq
        return cls(v.m, v.J, v.l_f, v.l_r, v.b_l, v.b_r, v.y_f, v.wheel_radius, v.I_wheel_front,
                   v.I_wheel_rear, 0.5 * v.air_density * v.drag_area, t.rolling_resistance, t.v_low,
                   cfg.brake.gain, w_p * w_p, 2 * v.pitch_damping * w_p, K, C, roll_I, t.relaxation_length,
                   tf, tr, roll_geometry(v))


def initial_state(speed: float, p: ModelParams) -> np.ndarray:
    """Straight running at ``speed``, wheels rolling, all three wheels down."""
    w = speed / p.R
    return np.array([speed, 0.0, 0.0, 0.0, 0.0, 0.0, w, w, w, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def _spin_acc(omega: float, t_net: float, t_brake: float, inertia: float) -> float:
    """Spin acceleration with the brake as Coulomb friction: it opposes rotation with
    t_brake while the wheel turns, and holds a stopped (locked) wheel up to t_brake.
    Forward rolling only (the caller clamps omega >= 0)."""
    if omega > 0.0 or t_net > t_brake:
        return (t_net - t_brake) / inertia
    return 0.0


def _rolling_torque(f_r: float, fz: float, R_w: float, omega: float) -> float:
    """Rolling-resistance torque f_r F_z R, ramped in over 0 <= omega < _W_EPS so that it
    vanishes at standstill (omega >= 0 always)."""
    ramp = 1.0 if omega >= _W_EPS else omega / _W_EPS
    return f_r * fz * R_w * ramp


def roll_moment(x: Sequence[float], p: "ModelParams") -> float:
    """M_x = K phi_b + C phi_b': the roll moment the rear tyres carry (N m)."""
    return p.roll_K * x[ROLL] + p.roll_C * x[ROLL_D]


def _loads(x: Sequence[float], contact: int, p: "ModelParams") -> tuple[float, float, float, float, float]:
    """(F_zf, F_zrl, F_zrr, phi', phi'') for contact mode ``contact``: all wheels down,
    eqs. (20), (24), (25) clipped at zero (the caller switches to the roll mode when a
    rear load would go negative); one rear wheel up, the roll about the tipping axis."""
    axl, mx = x[AX_LT], roll_moment(x, p)
    if contact == 0:
        fzf, fzl, fzr = ground_loads(axl, mx, p.geo)
        return max(fzf, 0.0), max(fzl, 0.0), max(fzr, 0.0), 0.0, 0.0
    side = 1 if contact > 0 else -1
    theta = x[PHI] * side          # >= 0 while the wheel is up
    theta_d = x[PHI_D] * side
    ay_eq = mx / (p.m * p.geo.h) - p.geo.g * math.sin(x[ROLL])
    shift = -p.geo.h * math.sin(x[ROLL])          # body roll moves the CoG (+ = left)
    thdd = roll_acceleration(side, theta, axl, ay_eq, shift, p.geo)
    fzf, fzl, fzr = lifted_loads(side, theta, theta_d, thdd, axl, ay_eq, shift, p.geo)
    return fzf, fzl, fzr, x[PHI_D], thdd * side


def _slip_lag(alpha_kin: float, alpha: float, vx: float, p: "ModelParams") -> tuple[float, float]:
    """(slip angle the force sees, its rate): alpha' = (alpha_kin - alpha) max(|v_x|, v_low) / sigma,
    the first-order relaxation of a tyre over the length sigma; sigma = 0: no lag."""
    if p.sigma <= 0.0:
        return alpha_kin, 0.0
    v = vx if vx > 0.0 else -vx
    if v < p.v_low:
        v = p.v_low
    return alpha, (alpha_kin - alpha) * v / p.sigma


def evaluate(x: Sequence[float], u: Inputs, p: ModelParams) -> tuple[tuple[float, ...], Aux]:
    """(dx/dt, Aux) at state ``x`` under inputs ``u`` (pure; see module docstring)."""
    vx, vy, r, psi = x[VX], x[VY], x[R], x[PSI]
    wf, wl, wr = x[W_F], x[W_RL], x[W_RR]
    delta, td_l, td_r, pb_l, pb_r, contact = u
    fzf, fzl, fzr, dphi, dphid = _loads(x, contact, p)

    # --- front tyre (steered): contact velocity in wheel axes -------------------------
    vxf = vx - r * p.y_f
    vyf = vy + r * p.l_f
    cd = math.cos(delta)
    sd = math.sin(delta)
    vxw = vxf * cd + vyf * sd
    kf, af_kin = slips(vxw, vyf * cd - vxf * sd, wf, p.R, p.v_low)
    af, daf = _slip_lag(af_kin, x[ALPHA_F], vxw, p)
    fxw, fyw = combined_forces(kf, af, fzf, p.tire_f)
    fxf = fxw * cd - fyw * sd
    fyf = fxw * sd + fyw * cd
    # --- rear tyres (not steered) -----------------------------------------------------
    vyr = vy - r * p.l_r
    kl, al_kin = slips(vx - r * p.b_l, vyr, wl, p.R, p.v_low)
    al, dal = _slip_lag(al_kin, x[ALPHA_RL], vx - r * p.b_l, p)
    fxl, fyl = combined_forces(kl, al, fzl, p.tire_r)
    kr, ar_kin = slips(vx + r * p.b_r, vyr, wr, p.R, p.v_low)
    ar, dar = _slip_lag(ar_kin, x[ALPHA_RR], vx + r * p.b_r, p)
    fxr, fyr = combined_forces(kr, ar, fzr, p.tire_r)

    # --- wheel spin: I_w w' = T_drive - T_rr - F_x R - T_brake (brake as Coulomb friction)
    R_w = p.R
    dwf = _spin_acc(wf, -_rolling_torque(p.f_r, fzf, R_w, wf) - fxw * R_w, 0.0, p.I_wf)
    dwl = _spin_acc(wl, td_l - _rolling_torque(p.f_r, fzl, R_w, wl) - fxl * R_w,
                    brake_torque(pb_l, p.brake_gain, R_w), p.I_wr)
    dwr = _spin_acc(wr, td_r - _rolling_torque(p.f_r, fzr, R_w, wr) - fxr * R_w,
                    brake_torque(pb_r, p.brake_gain, R_w), p.I_wr)

    # --- body: eqs. (5), (10), (13)-(15) with the actual forces ------------------------
    kd = p.k_drag * math.sqrt(vx * vx + vy * vy)
    fy_rear = fyl + fyr         # grouped so that a mirrored run is bit-for-bit a mirror
    ax = (fxf + (fxl + fxr) - kd * vx) / p.m
    ay = (fyf + fy_rear - kd * vy) / p.m
    mz = p.l_f * fyf - p.y_f * fxf - p.l_r * fy_rear + (p.b_r * fxr - p.b_l * fxl)   # eq. (10), all forces
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    axld, roll, roll_d = x[AX_LT_D], x[ROLL], x[ROLL_D]
    h = p.geo.h
    roll_dd = (p.m * h * (ay * math.cos(roll) + p.geo.g * math.sin(roll)) - p.roll_K * roll
               - p.roll_C * roll_d) / p.roll_I
    dx = (ax + r * vy, ay - r * vx, mz / p.J, r,
          vx * cpsi - vy * spsi, vx * spsi + vy * cpsi,
          dwf, dwl, dwr, dphi, dphid, axld, roll_d,
          p.w_lt2 * (ax - x[AX_LT]) - p.c_lt * axld, roll_dd,
          daf, dal, dar)
    return dx, Aux(fzf, fzl, fzr, ax, ay, fxf, fyf, fxl, fyl, fxr, fyr, kf, kl, kr, af, al, ar, mz)


def derivatives(x: Sequence[float], u: Inputs, p: ModelParams) -> tuple[float, ...]:
    """dx/dt = f(x, u, p) at state ``x`` under inputs ``u`` (pure; see module docstring)."""
    return evaluate(x, u, p)[0]


EVENT_NONE, EVENT_LIFT_LEFT, EVENT_LIFT_RIGHT, EVENT_TOUCHDOWN = 0, 1, 2, 3
EVENT_NAMES = (None, "lift_left", "lift_right", "touchdown")


def contact_events(x: np.ndarray, contact: int, p: ModelParams) -> tuple[np.ndarray, int, bool, int, float]:
    """Discrete contact logic after a step (pure: returns a new state).

    Returns (state, new contact mode, rolled_over, event, RI) with event one of
    EVENT_NONE / EVENT_LIFT_LEFT / EVENT_LIFT_RIGHT / EVENT_TOUCHDOWN (names in
    :data:`EVENT_NAMES`) and RI from the vertical loads (+-1 with a wheel up):
    - all down and a rear load from the load-transfer accelerations < 0 -> that wheel lifts;
    - wheel up and the roll angle back through 0 -> touchdown (plastic: roll rate -> 0);
    - wheel up and theta >= atan(d / h) (CoG over the tipping axis) -> rolled over.
    Wheel spins never go negative (forward motion only; a brake cannot reverse a wheel).
    """
    x = x.copy()
    for i in (W_F, W_RL, W_RR):
        if x[i] < 0.0:
            x[i] = 0.0
    geo = p.geo
    mx = roll_moment(x, p)
    if contact == 0:
        _, fzl, fzr = ground_loads(x[AX_LT], mx, geo)
        if fzl < 0.0 and fzl <= fzr:
            return x, CONTACT_LEFT_UP, False, EVENT_LIFT_LEFT, -1.0
        if fzr < 0.0:
            return x, CONTACT_RIGHT_UP, False, EVENT_LIFT_RIGHT, 1.0
        return x, 0, False, EVENT_NONE, (fzl - fzr) / (fzl + fzr)
    side = 1 if contact > 0 else -1
    theta = x[PHI] * side
    if theta <= 0.0:
        x[PHI] = 0.0
        x[PHI_D] = 0.0
        _, fzl, fzr = ground_loads(x[AX_LT], mx, geo)
        return x, 0, False, EVENT_TOUCHDOWN, rollover_index(max(fzl, 0.0), max(fzr, 0.0))
    rolled = theta >= critical_angle(side, -geo.h * math.sin(x[ROLL]), geo)
    return x, contact, rolled, EVENT_NONE, -float(side)


def kinetic_energy(x: Sequence[float], p: ModelParams) -> float:
    """Planar kinetic energy of body and wheels: m v^2/2 + J r^2/2 + sum I w^2/2 (J)."""
    return (0.5 * p.m * (x[VX] ** 2 + x[VY] ** 2) + 0.5 * p.J * x[R] ** 2
            + 0.5 * p.I_wf * x[W_F] ** 2 + 0.5 * p.I_wr * (x[W_RL] ** 2 + x[W_RR] ** 2))
