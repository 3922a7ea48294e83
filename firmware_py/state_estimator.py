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
"""
from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter

from .bicycle_model import BicycleModel
from .calibration import Calibration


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
    """The RCU's filter. Call :meth:`step` once per control cycle."""

    def __init__(self, cal: Calibration) -> None:
        self.cal = cal
        self.model = BicycleModel(cal.vehicle)
        p, s, e = cal.vehicle, cal.sensors, cal.estimator
        self.kf = KalmanFilter(dim_x=2, dim_z=2, dim_u=2)
        self.kf.inv = self._inv2  # S is 2x2: closed-form inverse, ~10x cheaper than np.linalg.inv
        # F, B (= Gamma) and Q of each step are written in place into the filter's own
        # arrays (flat views below); predict() then uses them (numpy on 2x2 is overhead)
        kf = self.kf
        kf.F, kf.B, kf.Q = np.eye(2), np.zeros((2, 2)), np.zeros((2, 2))
        self._Ff, self._Bf, self._Qf = kf.F.reshape(-1), kf.B.reshape(-1), kf.Q.reshape(-1)
        self._SI = np.zeros((2, 2))        # the inverse of S, rewritten by each update
        self._SIf = self._SI.reshape(-1)
        self._P0 = np.diag([e.initial_beta_std ** 2, e.initial_yaw_rate_std ** 2])
        self._qF = e.lateral_force_noise_density ** 2     # N^2/Hz
        self._qM = e.yaw_moment_noise_density ** 2        # (N m)^2/Hz
        self._sd2 = s.steer_angle ** 2
        self._D = p.C_alpha_f / p.m
        self._R = np.diag([s.yaw_rate ** 2, s.accel_lat ** 2 + self._D ** 2 * self._sd2])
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
        self._u = np.zeros((2, 1))          # input held over the coming step
        self._uf = self._u.reshape(-1)
        self.nis = math.nan
        self.nis_mean = 2.0
        self.resets = 0
        self.divergences = 0
        self.reset_state(0.0, 0.0)

    # --- helpers ---------------------------------------------------------------------
    def _set_u(self, delta: float, brake_moment: float) -> None:
        u = self._uf          # in place: predict() reads it and keeps nothing
        u[0] = delta
        u[1] = brake_moment

    def reset_state(self, beta: float, yaw_rate: float) -> None:
        self.kf.x = np.array([[beta], [yaw_rate]])
        self.kf.P = self._P0.copy()

    @property
    def beta(self) -> float:
        return self.kf.x.item(0)

    @property
    def yaw_rate(self) -> float:
        return self.kf.x.item(1)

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
        if dm is None:
            raw, T = self.model._zoh(v, dt), dt
        else:
            raw, T = dm.raw, dm.T
        kf = self.kf
        # this step's Phi, Gamma and Q, in place in kf.F, kf.B, kf.Q (predict() reads them)
        F, B, Q = self._Ff, self._Bf, self._Qf
        F[0], F[1], F[2], F[3], B[0], B[1], B[2], B[3] = raw[:8]
        q11, q12, q22 = self._q_entries(raw, T, v)
        Q[0], Q[1], Q[2], Q[3] = q11, q12, q12, q22
        kf.predict(self._u)               # F, B, Q: kf's own, just written
        nis = math.nan
        if z is not None:
            zz = self._zf                  # preallocated, written in place (filterpy copies z)
            zz[0], zz[1] = z[0], z[1] - self._D * delta
            self._Hf[3] = self._cd_m / v   # H[1, 0] = H_beta does not depend on v
            kf.update(self._z, None, self._H)   # R: kf.R (= self._R)
            (y1,), (y2,) = kf.y.tolist()
            (i11, i12), (i21, i22) = kf.SI.tolist()
            nis = y1 * (i11 * y1 + i12 * y2) + y2 * (i21 * y1 + i22 * y2)
            a = min(1.0, dt / self._nis_tau)
            self.nis_mean += a * (nis - self.nis_mean)
        self.nis = nis
        u = self._uf
        u[0] = delta
        u[1] = brake_moment
        b, r = kf.x.ravel().tolist()
        (P11, P12), (_, P22) = kf.P.tolist()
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

    def current(self) -> Estimate:
        """The estimate as it stands, without a step."""
        return self._out()

    def _out(self) -> Estimate:
        b, r = self.kf.x.ravel().tolist()
        return Estimate(b, r, self.state, self.nis, self.nis_mean)

    def _inv2(self, S: np.ndarray) -> np.ndarray:
        """Inverse of S (2x2, the innovation covariance) into one array rewritten by each
        update (filterpy uses it at once, for K; kf.SI is that array)."""
        (a, b), (c, d) = S.tolist()
        det = a * d - b * c
        if det == 0.0 or not math.isfinite(det):
            return np.linalg.inv(S)  # raises LinAlgError for a singular S: the caller resets
        out = self._SIf
        out[0], out[1], out[2], out[3] = d / det, -b / det, -c / det, a / det
        return self._SI


_RUNNING = FilterState.RUNNING
