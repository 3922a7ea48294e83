"""The rollover index a few tenths of a second ahead, as the RCU can predict it.

Eq. (26) is the index of a rigid body in a steady turn. The vehicle's body rolls on its
rear tyres (roll stiffness K, damping C, inertia I = I_xx + m h^2 about the ground line),
so the lateral load transfer follows the **roll moment** the tyres carry, not a_y::

    I phi'' + C phi' + (K - m g h) phi = m h a_y,      M_x = K phi + C phi'     (roll mode)

Table I: f = 2.3 Hz, zeta = 0.1; a quick change of a_y overshoots the static transfer by up
to exp(-pi zeta / sqrt(1 - zeta^2)) = 73 % of the change, and a reversal (fishhook, second
lobe of a lane change) swings it twice. The rear-axle load follows the deceleration through
the pitch compliance, a_lt'' = w^2 (a_x - a_lt) - 2 zeta_p w a_lt' (37 % overshoot at
zeta_p = 0.3). The index of the loads is eq. (26) with the equivalent a_y of the roll moment
and the load-transfer a_x (``ground_loads`` of the plant, with M_x in place of m h a_y)::

    RI = RI_26(a_y = M_x / (m h), a_x = a_lt)

:class:`LoadTransfer` runs both modes every cycle on the measured a_y and a_x (an open-loop
observer: both modes are damped, so an initial error decays in ~1/(zeta w) = 0.7 s).
:class:`RiPredictor` then integrates, from the state now, the bicycle model (eqs. 28, 30;
beta from the measured a_y and yaw rate), both modes and the brake hydraulics over a
horizon, for a brake *plan* (one rear wheel at one pressure for a duration). A plan acts
three ways, all in the model:

- its yaw moment M_z = b_l F_l - b_r F_r (eq. 10) through the bicycle model;
- its deceleration F/m through the pitch mode: it unloads the rear axle (eq. 20);
- the lateral force the braked tyre loses (friction ellipse,
  F_y sqrt(1 - (F_x / (mu F_z))^2), F_y the wheel's load share of the rear lateral force
  m a_y l_f / l): it lowers a_y and yaws the vehicle *into* the turn by l_r dF_y.

The steering is extrapolated with its measured rate fading over ``steer_rate_time``:
delta(t) = delta + delta_dot T_s (1 - exp(-t / T_s)) (a driver's quick steer lasts about that
long; the rate held for the whole horizon would predict a fishhook's 45 deg/s ramp going on
for 20 deg). The predicted a_y is bounded by the calibrated friction, |a_y| <= mu g.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .calibration import Calibration

# bicycle_model and rollover_index import numpy: imported when a predictor is built, so
# that the law registry (control_laws) stays cheap to import for the CLIs


class Plan(NamedTuple):
    """Brake one rear wheel (``side`` +1 left, -1 right, 0 none) at ``pressure_bar``
    for ``duration`` s from now, then release."""

    side: int = 0
    pressure_bar: float = 0.0
    duration: float = 0.0


NO_PLAN = Plan()


class Prediction(NamedTuple):
    peak_ri: float      # signed index at the largest |RI| over the horizon (now included)
    t_peak: float       # s from now


def _second_order(w2: float, c: float, k: float, T: float) -> tuple[float, ...]:
    """Exact ZOH over T of x'' = -w2 x - c x' + k u: (p11, p12, p21, p22, g1, g2)."""
    from .bicycle_model import expm2_and_integral

    (p11, p12, p21, p22), (_, s12, _, s22) = expm2_and_integral(0.0, 1.0, -w2, -c, T)
    return p11, p12, p21, p22, s12 * k, s22 * k


def _advance(x: tuple[float, float], d: tuple[float, ...], u: float) -> tuple[float, float]:
    return d[0] * x[0] + d[1] * x[1] + d[4] * u, d[2] * x[0] + d[3] * x[1] + d[5] * u


class LoadTransfer:
    """Roll moment and longitudinal load transfer of the calibrated vehicle, driven by the
    measured accelerations (module docstring)."""

    def __init__(self, cal: Calibration) -> None:
        v = cal.vehicle
        inertia = v.I_xx + v.m * v.h * v.h
        self.K, self.C, self.mh = v.roll_stiffness, v.roll_damping, v.m * v.h
        self.roll_coeffs = ((v.roll_stiffness - v.m * v.g * v.h) / inertia, v.roll_damping / inertia,
                            v.m * v.h / inertia)
        w = 2.0 * math.pi * v.pitch_freq
        self.pitch_coeffs = (w * w, 2.0 * v.pitch_damping * w, w * w)
        self.use_ax = cal.control.ri_with_accel_long
        self._disc: dict[float, tuple[tuple[float, ...], tuple[float, ...]]] = {}
        self.reset()

    def reset(self) -> None:
        self.roll: tuple[float, float] = (0.0, 0.0)     # phi (rad), phi' (rad/s)
        self.pitch: tuple[float, float] = (0.0, 0.0)    # a_lt (m/s^2), a_lt'
        self._last: tuple[float, float] | None = None    # the previous (a_y, a_x) sample

    def discrete(self, T: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(roll, pitch) ZOH coefficients over T (cached: the RCU's period is fixed)."""
        d = self._disc.get(T)
        if d is None:
            d = self._disc[T] = (_second_order(*self.roll_coeffs, T), _second_order(*self.pitch_coeffs, T))
        return d

    def observe(self, a_y: float, a_x: float, dt: float) -> None:
        """Advance both modes over the last ``dt`` to the measured a_y, a_x (m/s^2) now,
        with the mean of the previous and the new sample held over the interval (a held
        old sample would lag the plant by half a period)."""
        if self._last is None:
            self._last = (a_y, a_x)
        if dt <= 0.0:
            return
        dr, dp = self.discrete(dt)
        ay_m, ax_m = 0.5 * (a_y + self._last[0]), 0.5 * (a_x + self._last[1])
        self._last = (a_y, a_x)
        self.roll = _advance(self.roll, dr, ay_m)
        self.pitch = _advance(self.pitch, dp, ax_m if self.use_ax else 0.0)

    def equivalent_ay(self, roll: tuple[float, float]) -> float:
        """M_x / (m h) (m/s^2): the a_y a rigid body would need for the same transfer."""
        return (self.K * roll[0] + self.C * roll[1]) / self.mh


class RiPredictor:
    """Forward prediction of the index for a brake plan (module docstring)."""

    def __init__(self, cal: Calibration) -> None:
        from .bicycle_model import BicycleModel
        from .rollover_index import RolloverIndex

        v, p = cal.vehicle, cal.control.predictive
        self.model = BicycleModel(v)
        self.index = RolloverIndex.from_vehicle(v)
        self.load = LoadTransfer(cal)
        self.m, self.J, self.l_r, self.b_l, self.b_r = v.m, v.J, v.l_r, v.b_l, v.b_r
        self.rear_load = v.m * v.g * v.l_f / (v.l_f + v.l_r)   # N, eq. (21)
        self.rear_share = v.l_f / (v.l_f + v.l_r)               # rear axle's share of the lateral force
        self.gain = cal.actuator.brake_gain
        self.mu = p.tyre_friction
        self.ay_max = p.tyre_friction * v.g
        self.steer_time, self.brake_lag = p.steer_rate_time, p.brake_lag
        self.T = p.prediction_step
        self.n = max(1, int(round(p.horizon / p.prediction_step)))
        self.use_ax = cal.control.ri_with_accel_long
        self._zoh_v, self._zoh_raw = math.nan, ()

    def steady_gain(self, v: float) -> float:
        """Steady-state a_y per rad of steering at speed v (m/s^2 per rad), from
        A x + C delta = 0 and eq. (28): the bicycle model's understeer gain."""
        a11, a12, a21, a22 = self.model.a_entries(v)
        h1, h2, d = self.model.output_row(v)
        veh = self.model.vehicle
        c1, c2 = veh.C_alpha_f / (veh.m * v), veh.l_f * veh.C_alpha_f / veh.J    # C(v), eq. (30)
        det = a11 * a22 - a12 * a21
        beta = (-a22 * c1 + a12 * c2) / det
        r = (a21 * c1 - a11 * c2) / det
        return h1 * beta + h2 * r + d

    def index_of(self, roll: tuple[float, float], pitch: tuple[float, float]) -> float:
        return self.index.from_accel(self.load.equivalent_ay(roll), pitch[0] if self.use_ax else 0.0)

    def index_now(self) -> float:
        """The index of the roll moment and load transfer now (the observer's state)."""
        return self.index_of(self.load.roll, self.load.pitch)

    def wheel_loads(self, ri: float, a_lt: float) -> tuple[float, float]:
        """(F_zl, F_zr) rear wheel loads (N) from the index, eq. (19), and the rear axle
        load at the load-transfer deceleration, eq. (20)."""
        r = min(max(ri, -1.0), 1.0)
        axle = self.rear_load * max(1.0 + a_lt * self.index.h_over_gl_f, 0.1) if self.use_ax else self.rear_load
        return 0.5 * axle * (1.0 + r), 0.5 * axle * (1.0 - r)

    def brake_forces(self, p_l: float, p_r: float, fz_l: float, fz_r: float) -> tuple[float, float]:
        """Braking forces (N) at the rear wheels: gain P, at most mu F_z."""
        return (min(self.gain * max(p_l, 0.0), self.mu * fz_l), min(self.gain * max(p_r, 0.0), self.mu * fz_r))

    def _lateral_loss(self, f: float, fz: float, fy: float) -> float:
        """|F_y| a rear tyre loses to a braking force f at load fz (friction ellipse)."""
        if f <= 0.0 or fz <= 0.0:
            return 0.0
        u = min(f / (self.mu * fz), 1.0)
        return fy * (1.0 - math.sqrt(1.0 - u * u))

    def predict(self, v: float, delta: float, delta_rate: float, yaw_rate: float, a_y: float, a_x: float,
                pressures: tuple[float, float], plan: Plan = NO_PLAN) -> Prediction:
        """Largest |RI| from now to the horizon if ``plan`` is commanded now (the actual
        pressures then follow the demand through a first-order lag ``brake_lag``)."""
        T, m = self.T, self.m
        if v != self._zoh_v:                 # one discretisation per cycle, shared by the plans
            self._zoh_v, self._zoh_raw = v, self.model.zoh(v, T).raw
        p11, p12, p21, p22, g11, g12, g21, g22, s11, s12, s21, s22 = self._zoh_raw
        h1, h2, d = self.model.output_row(v)
        beta, r = (a_y - h2 * yaw_rate - d * delta) / h1, yaw_rate
        roll, pitch = self.load.roll, self.load.pitch
        dr, dp = self.load.discrete(T)
        ri = self.index_of(roll, pitch)
        fz_l, fz_r = self.wheel_loads(ri, pitch[0])
        f_l, f_r = self.brake_forces(pressures[0], pressures[1], fz_l, fz_r)
        ax0 = a_x + (f_l + f_r) / m          # the deceleration that is not our brakes'
        p_l, p_r = pressures
        keep = math.exp(-T / self.brake_lag)
        ts, ay = self.steer_time, a_y
        peak, t_peak = ri, 0.0
        for k in range(self.n):
            t = k * T
            on = plan.pressure_bar if t < plan.duration else 0.0
            p_l = (on if plan.side > 0 else 0.0) + (p_l - (on if plan.side > 0 else 0.0)) * keep
            p_r = (on if plan.side < 0 else 0.0) + (p_r - (on if plan.side < 0 else 0.0)) * keep
            f_l, f_r = self.brake_forces(p_l, p_r, fz_l, fz_r)
            fy_rear = abs(ay) * m * self.rear_share
            loss = (self._lateral_loss(f_l, fz_l, 0.5 * fy_rear * (1.0 + ri))
                    + self._lateral_loss(f_r, fz_r, 0.5 * fy_rear * (1.0 - ri)))
            dfy = -loss if ay > 0 else loss         # the rear lateral force shrinks
            mz = self.b_l * f_l - self.b_r * f_r     # eq. (10)
            dl = delta + delta_rate * ts * (1.0 - math.exp(-(t + T) / ts))
            gb, gr = dfy / (m * v), -self.l_r * dfy / self.J
            beta, r = (p11 * beta + p12 * r + g11 * dl + g12 * mz + s11 * gb + s12 * gr,
                       p21 * beta + p22 * r + g21 * dl + g22 * mz + s21 * gb + s22 * gr)
            ay = h1 * beta + h2 * r + d * dl + dfy / m
            ay = min(max(ay, -self.ay_max), self.ay_max)
            roll = _advance(roll, dr, ay)
            pitch = _advance(pitch, dp, ax0 - (f_l + f_r) / m)
            ri = self.index_of(roll, pitch)
            fz_l, fz_r = self.wheel_loads(ri, pitch[0])
            if abs(ri) > abs(peak):
                peak, t_peak = ri, t + T
        return Prediction(peak, t_peak)
