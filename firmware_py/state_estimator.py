"""Linear-parameter-varying Kalman filter on x = [beta, psi_dot] (filterpy ``KalmanFilter``).

Model (bicycle_model.py, eqs. (12), (17)), re-discretised every step by exact ZOH at
the measured speed v::

    x[k+1] = Phi(v) x[k] + Gamma(v) [delta[k], M_z[k]]^T + w[k]
    z[k]   = [psi_dot_meas, a_y_meas - D delta[k]]^T = H(v) x[k] + n[k]
    H(v)   = [[0, 1], [-(C_af + C_ar)/m, (l_r C_ar - l_f C_af)/(m v)]]      (28)

Inputs: the measured front-wheel angle delta (rad) and the yaw moment the brakes
actually produce, ``M_z = brake_gain (b_l P_left - b_r P_right)`` from ``BrakeStatus``
(eq. 10, N m). Each input is held over the step that follows its sample (ZOH).

Noise, from the calibration:
- Q = Psi g_F q_F g_F^T Psi^T / T + Psi g_M q_M g_M^T Psi^T / T + Gamma_d s_d^2 Gamma_d^T
  (white lateral force with density q_F entering beta_dot as F/(m v), eq. 16; white
  yaw moment q_M entering psi_ddot as M/J, eq. 12; the steering-sensor noise s_d
  entering through the input). Densities make Q independent of the loop rate.
- R = diag(s_r^2, s_ay^2 + D^2 s_d^2) (the a_y feed-through carries the steering noise).

Below the minimum speed the 1/v terms are singular: the filter is held
(HOLD_LOW_SPEED: beta = 0, psi_dot = measured), and on the way back it is reset from
the measurements (RESET: psi_dot measured, beta solved from eq. 28). A non-finite or
implausible state, or an averaged normalised innovation squared (NIS) above
``nis_diverged``, is reported as DIVERGED and the filter is reset. The NIS of a
consistent filter is chi-square with 2 degrees of freedom (mean 2).

The predict and update are filterpy's. By default they run as the float code that
kalman_scalar.py traces from filterpy's own ``predict``/``update`` (checked against filterpy
once per process; about a tenth of the CPU); ``StateEstimator(cal, fast=False)`` runs
filterpy itself. The matrices (Phi, Gamma, Q, H, R) are built here, once, for both.
"""
from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter

from .bicycle_model import BicycleModel
from . import kalman_scalar
from .calibration import Calibration
from .kalman_scalar import SingularInnovation, inverse2


class FilterState(enum.IntEnum):
    """DBC RcuStatus.FilterState value table."""

    RUNNING = 0
    HOLD_LOW_SPEED = 1
    RESET = 2
    DIVERGED = 3


class Estimate(NamedTuple):
    beta: float          # rad
    yaw_rate: float      # rad/s
    state: FilterState
    nis: float           # this step's NIS (nan when no update ran)
    nis_mean: float      # moving average of the NIS


class StateEstimator:
    """The RCU's filter. Call :meth:`step` once per control cycle.

    The Kalman predict and update are filterpy's ``KalmanFilter`` (:attr:`kf`, the
    reference). With ``fast=True`` (the default) the same arithmetic runs as code traced
    from filterpy itself (kalman_scalar.py), checked against it once per process: about
    a tenth of the CPU time. Either way the filter's state is held here as flat
    row-major tuples, :attr:`x` = (beta, psi_dot) and :attr:`P` (4 entries).
    """

    def __init__(self, cal: Calibration, fast: bool = True) -> None:
        self.cal = cal
        self.model = BicycleModel(cal.vehicle)
        p, s, e = cal.vehicle, cal.sensors, cal.estimator
        self.kf = KalmanFilter(dim_x=2, dim_z=2, dim_u=2)
        self.kf.inv = self._inv2  # S is 2x2: closed-form inverse, ~10x cheaper than np.linalg.inv
        # the reference path writes each step's F, B (= Gamma), Q, u, z and H in place into
        # the filter's own arrays (flat views below); predict() and update() then use them
        kf = self.kf
        kf.F, kf.B, kf.Q = np.eye(2), np.zeros((2, 2)), np.zeros((2, 2))
        self._Ff, self._Bf, self._Qf = kf.F.reshape(-1), kf.B.reshape(-1), kf.Q.reshape(-1)
        self._SI = np.zeros((2, 2))        # the inverse of S, rewritten by each update
        self._SIf = self._SI.reshape(-1)
        self._P0 = (e.initial_beta_std ** 2, 0.0, 0.0, e.initial_yaw_rate_std ** 2)
        self._qF = e.lateral_force_noise_density ** 2     # N^2/Hz
        self._qM = e.yaw_moment_noise_density ** 2        # (N m)^2/Hz
        self._sd2 = s.steer_angle ** 2
        self._D = p.C_alpha_f / p.m
        self._R = np.diag([s.yaw_rate ** 2, s.accel_lat ** 2 + self._D ** 2 * self._sd2])
        self._Rt = tuple(self._R.ravel().tolist())
        self.kf.R = self._R                 # update() uses kf.R when given none
        self._m, self._J = p.m, p.J
        self._hb = -(p.C_alpha_f + p.C_alpha_r) / p.m                    # eq. (28), beta column
        self._cd_m = (p.l_r * p.C_alpha_r - p.l_f * p.C_alpha_f) / p.m   # times 1/v: psi_dot column
        self._H = np.array([[0.0, 1.0], [self._hb, 0.0]])
        self._Hf = self._H.reshape(-1)
        self._z = np.zeros((2, 1))
        self._zf = self._z.reshape(-1)
        self._nis_tau, self._nis_diverged, self._beta_limit = e.nis_average_time, e.nis_diverged, e.beta_limit
        self.state = FilterState.HOLD_LOW_SPEED
        self._need_init = True
        self._u = np.zeros((2, 1))          # the reference path's input array
        self._uf = self._u.reshape(-1)
        self._u_held = (0.0, 0.0)           # input (delta, M_z) held over the coming step
        self.nis = math.nan
        self.nis_mean = 2.0
        self.resets = 0
        self.divergences = 0
        self.x: tuple[float, float] = (0.0, 0.0)
        self.P: tuple[float, float, float, float] = self._P0
        self.reset_state(0.0, 0.0)
        self._fast = kalman_scalar.steps(self._check_cases) if fast else None

    # --- helpers ---------------------------------------------------------------------
    def _set_u(self, delta: float, brake_moment: float) -> None:
        self._u_held = (float(delta), float(brake_moment))

    def reset_state(self, beta: float, yaw_rate: float) -> None:
        self.x = (float(beta), float(yaw_rate))
        self.P = self._P0

    @property
    def beta(self) -> float:
        return self.x[0]

    @property
    def yaw_rate(self) -> float:
        return self.x[1]

    def process_noise(self, dm, v: float) -> np.ndarray:
        """Q of the module docstring for the discrete model ``dm`` at speed v."""
        q11, q12, q22 = self._q_entries(dm.raw, dm.T, v)
        return np.array([[q11, q12], [q12, q22]])

    def _q_entries(self, raw: tuple, T: float, v: float) -> tuple[float, float, float]:
        _, _, _, _, d1, _, d2, _, s11, s12, s21, s22 = raw   # d: steering input column
        kF = 1.0 / (self._m * v)
        kM = 1.0 / self._J
        f1, f2 = s11 * kF, s21 * kF                # Psi [1/(m v), 0]^T
        m1, m2 = s12 * kM, s22 * kM                # Psi [0, 1/J]^T
        qF, qM, sd = self._qF / T, self._qM / T, self._sd2
        return (qF * f1 * f1 + qM * m1 * m1 + sd * d1 * d1,
                qF * f1 * f2 + qM * m1 * m2 + sd * d1 * d2,
                qF * f2 * f2 + qM * m2 * m2 + sd * d2 * d2)

    def measurement_matrix(self, v: float) -> np.ndarray:
        hb, hr, _ = self.model.output_row(v)
        return np.array([[0.0, 1.0], [hb, hr]])

    def _beta_from_accel(self, a_y: float, yaw_rate: float, delta: float, v: float) -> float:
        hb, hr, d = self.model.output_row(v)
        return (a_y - d * delta - hr * yaw_rate) / hb

    # --- the step --------------------------------------------------------------------
    def invalidate(self) -> Estimate:
        """The inputs are not valid: stop, and re-initialise from the measurements when
        they are back (reported as RESET meanwhile)."""
        self._need_init = True
        self.state = FilterState.RESET
        self.nis = math.nan
        return self._out()

    def step(self, dt: float, v: float, delta: float, brake_moment: float,
             z: tuple[float, float] | None, active: bool | None = None, dm=None) -> Estimate:
        """One cycle: predict over ``dt`` (s) with the input held since the last step,
        then update with ``z = (psi_dot_meas, a_y_meas)`` if a new IMU sample came.

        ``v`` speed (m/s), ``delta`` front-wheel angle (rad), ``brake_moment`` M_z from
        the measured pressures (N m). ``active`` (speed above the minimum, decided by
        the caller's hysteresis; default ``v >= min_speed``) gates the filter. ``dm``
        may pass this step's :class:`~.bicycle_model.DiscreteModel` (or the array-free
        :class:`~.bicycle_model.DiscreteStep`) if the caller has already computed it at
        (v, dt); only its ``T`` and ``raw`` are read."""
        if active is None:
            active = v >= self.cal.control.min_speed
        if not active or not (v > 0 and math.isfinite(v)):
            self.state = FilterState.HOLD_LOW_SPEED
            self._need_init = True
            self.reset_state(0.0, z[0] if z is not None else 0.0)
            self._set_u(delta, brake_moment)
            self.nis = math.nan
            return self._out()
        if self._need_init:
            if z is None:           # nothing to initialise from yet: keep waiting
                self.state = FilterState.RESET
                return self._out()
            self.reset_state(self._beta_from_accel(z[1], z[0], delta, v), z[0])
            self._need_init = False
            self.resets += 1
            self.state = FilterState.RESET
            self._set_u(delta, brake_moment)
            self.nis, self.nis_mean = math.nan, 2.0
            return self._out()
        v, dt, delta, brake_moment = float(v), float(dt), float(delta), float(brake_moment)
        if dm is None:
            raw, T = self.model._zoh(v, dt), dt
        else:
            raw, T = dm.raw, dm.T
        q11, q12, q22 = self._q_entries(raw, T, v)
        # z: the a_y measurement less its delta feed-through; H of eq. (28) (H_beta does not depend on v)
        zz = None if z is None else (float(z[0]), float(z[1]) - self._D * delta)
        H = (0.0, 1.0, self._hb, self._cd_m / v)
        x, P, y, SI = self._advance(raw[:4], raw[4:8], (q11, q12, q12, q22), zz, H)
        nis = math.nan
        if y is not None:
            (y1, y2), (i11, i12, i21, i22) = y, SI
            nis = y1 * (i11 * y1 + i12 * y2) + y2 * (i21 * y1 + i22 * y2)
            a = min(1.0, dt / self._nis_tau)
            self.nis_mean += a * (nis - self.nis_mean)
        self.nis = nis
        self._u_held = (delta, brake_moment)
        self.x, self.P = x, P
        b, r = x
        P11, P12, _, P22 = P
        nis_mean = self.nis_mean
        if (not (math.isfinite(b) and math.isfinite(r) and math.isfinite(P11 + P12 + P22))
                or abs(b) > self._beta_limit
                or not math.isfinite(nis_mean) or nis_mean > self._nis_diverged):
            self.divergences += 1
            self.state = FilterState.DIVERGED
            self._need_init = True
            if z is not None and math.isfinite(z[0]):
                self.reset_state(0.0, z[0])
            else:
                self.reset_state(0.0, 0.0)
            return self._out()
        self.state = _RUNNING
        return Estimate(b, r, _RUNNING, nis, nis_mean)

    def _advance(self, F: tuple, B: tuple, Q: tuple, z: tuple | None, H: tuple) -> tuple:
        """filterpy's predict over this step (F = Phi, B = Gamma, Q, the held input), then
        its update with ``z`` when there is one: (x, P, y, SI) as flat tuples, y and SI
        None without an update. The generated code when fast; filterpy itself otherwise,
        and whenever S has no closed-form inverse (np.linalg.inv then decides, as it did)."""
        fast = self._fast
        if fast is not None:
            try:
                prior = fast.predict(*self.x, *self.P, *F, *B, *self._u_held, *Q)
                if z is None:
                    return prior[:2], prior[2:], None, None
                post = fast.update(*prior, *z, *H, *self._Rt)
                return post[:2], post[2:6], post[6:8], post[8:]
            except SingularInnovation:
                pass
        return self._advance_reference(F, B, Q, z, H)

    def _advance_reference(self, F: tuple, B: tuple, Q: tuple, z: tuple | None, H: tuple) -> tuple:
        """:meth:`_advance` on filterpy's ``KalmanFilter`` (the reference): this step's
        matrices written in place into kf's own arrays, which predict() and update() read."""
        kf = self.kf
        kf.x = np.array([[self.x[0]], [self.x[1]]])
        kf.P = np.array(self.P).reshape(2, 2)
        self._Ff[:], self._Bf[:], self._Qf[:], self._uf[:] = F, B, Q, self._u_held
        kf.predict(self._u)               # F, B, Q: kf's own, just written
        if z is None:
            return tuple(kf.x.ravel().tolist()), tuple(kf.P.ravel().tolist()), None, None
        self._zf[:], self._Hf[:] = z, H    # preallocated (filterpy copies z)
        kf.update(self._z, None, self._H)   # R: kf.R (= self._R)
        return (tuple(kf.x.ravel().tolist()), tuple(kf.P.ravel().tolist()), tuple(kf.y.ravel().tolist()),
                tuple(kf.SI.ravel().tolist()))

    def current(self) -> Estimate:
        """The estimate as it stands, without a step."""
        return self._out()

    def _out(self) -> Estimate:
        b, r = self.x
        return Estimate(b, r, self.state, self.nis, self.nis_mean)

    def _inv2(self, S: np.ndarray) -> np.ndarray:
        """Inverse of S (2x2, the innovation covariance) into one array rewritten by each
        update (filterpy uses it at once, for K; kf.SI is that array)."""
        try:
            entries = inverse2(*S.ravel().tolist())
        except SingularInnovation:
            return np.linalg.inv(S)  # raises LinAlgError for a singular S: the caller resets
        self._SIf[:] = entries
        return self._SI

    def _check_cases(self) -> list[tuple]:
        """Steps of this filter for :func:`kalman_scalar.self_check`: the model at speeds
        across the envelope and periods from 1 kHz to 50 Hz, from the initial covariance
        and from a correlated one; (x, P, F, B, u, Q, z, H, R) each."""
        pb, _, _, pr = self._P0
        c = 0.3 * math.sqrt(pb * pr)
        cases = []
        for v in (3.0, 8.0, 13.9, 25.0, 40.0):
            for T in (0.001, 0.01, 0.02):
                raw = self.model._zoh(v, T)
                q11, q12, q22 = self._q_entries(raw, T, v)
                H = (0.0, 1.0, self._hb, self._cd_m / v)
                for P in (self._P0, (pb, c, c, pr)):
                    cases.append(((0.01, 0.2), P, raw[:4], raw[4:8], (0.02, -800.0), (q11, q12, q12, q22),
                                  (0.21, 2.4 - self._D * 0.02), H, self._Rt))
        return cases


_RUNNING = FilterState.RUNNING
