"""Linear single-track (bicycle) model of the delta tricycle, eqs. (12), (17), (28).

State x = [beta, psi_dot] (rad, rad/s), inputs u = [delta, M_z] (rad, N m)::

    x_dot = A(v) x + C(v) delta + B M_z                                   (30)
    a_y   = H(v) x + D delta                                              (28)

with, from eq. (17) (beta_dot) and eq. (12) (psi_ddot)::

    A = [[-(C_af + C_ar)/(m v),        (l_r C_ar - l_f C_af)/(m v^2) - 1],
         [ (l_r C_ar - l_f C_af)/J,   -(l_f^2 C_af + l_r^2 C_ar)/(J v)   ]]
    C = [C_af/(m v), l_f C_af/J]          B = [0, 1/J]
    H = [-(C_af + C_ar)/m, (l_r C_ar - l_f C_af)/(m v)]      D = C_af/m

NOTES.md: eq. (30) prints A[0,1] as ``(C_ar l_r + C_af l_f)/(m v^2) - 1`` -- a sign
slip; (17), which follows from (16), has ``l_r C_ar - l_f C_af`` and is used here.
Eq. (30) also writes B with the forces themselves; the input here is the yaw moment
of eq. (10), ``M_z = b_l F_xrl - b_r F_xrr`` (braking forces as positive magnitudes),
entering psi_ddot as ``M_z / J``.

The model is linear-parameter-varying in the speed v: :func:`discretize` redoes the
exact zero-order-hold discretisation at the measured speed every step. It uses the
closed form of exp(A T) and of its integral for a 2x2 matrix (Cayley-Hamilton), about
10x faster than ``scipy.linalg.expm`` of the augmented matrix (kept as
:func:`discretize_expm` as the reference in tests and benchmarks).
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .calibration import CalibratedVehicle


@dataclass(frozen=True)
class ContinuousModel:
    """A, C, B, H, D of the model at one speed (see module docstring)."""

    A: np.ndarray      # (2, 2)
    C: np.ndarray      # (2,)  steering input, 1/s and 1/s^2 per rad
    B: np.ndarray      # (2,)  yaw-moment input, per N m
    H: np.ndarray      # (2,)  a_y output row, eq. (28)
    D: float           # a_y feed-through of delta, m/s^2 per rad


class DiscreteModel(NamedTuple):
    """Exact ZOH discretisation over a step T: x[k+1] = Phi x[k] + Gamma u[k].

    ``Gamma`` has columns [delta, M_z]; ``Psi`` = integral_0^T exp(A t) dt, so that any
    other piecewise-constant input with continuous input vector g enters as Psi g.
    """

    Phi: np.ndarray    # (2, 2)
    Gamma: np.ndarray  # (2, 2)
    Psi: np.ndarray    # (2, 2)
    T: float
    v: float
    raw: tuple = ()    # the 12 entries as floats (Phi, Gamma, Psi row-major) for scalar code


class DiscreteStep(NamedTuple):
    """The same ZOH as :class:`DiscreteModel` without the arrays: ``raw`` holds the 12
    entries (Phi, Gamma, Psi row-major). What the RCU's cycle needs (the filter and the
    plausibility check read ``T`` and ``raw`` only)."""

    T: float
    v: float
    raw: tuple


class BicycleModel:
    """The model of eqs. (12), (17), (28) for one calibrated vehicle."""

    def __init__(self, vehicle: CalibratedVehicle) -> None:
        p = vehicle
        self.vehicle = p
        # speed-independent groups, so each step costs a handful of flops
        self._cs = p.C_alpha_f + p.C_alpha_r                       # N/rad
        self._cd = p.l_r * p.C_alpha_r - p.l_f * p.C_alpha_f       # N m/rad
        self._cq = p.l_f ** 2 * p.C_alpha_f + p.l_r ** 2 * p.C_alpha_r  # N m^2/rad
        self._m, self._J = p.m, p.J
        self._caf = p.C_alpha_f
        self._c2 = p.l_f * p.C_alpha_f / p.J       # steering input of psi_ddot, C[1]
        self._bj = 1.0 / p.J                       # yaw-moment input, B[1]

    # --- continuous time -------------------------------------------------------------
    def a_entries(self, v: float) -> tuple[float, float, float, float]:
        """(a11, a12, a21, a22) of A(v), eqs. (17) and (12); v in m/s, v > 0."""
        m, J = self._m, self._J
        return (-self._cs / (m * v), self._cd / (m * v * v) - 1.0, self._cd / J, -self._cq / (J * v))

    def continuous(self, v: float) -> ContinuousModel:
        """A, C, B, H, D at speed v (m/s)."""
        a11, a12, a21, a22 = self.a_entries(v)
        p = self.vehicle
        return ContinuousModel(
            A=np.array([[a11, a12], [a21, a22]]),
            C=np.array([p.C_alpha_f / (p.m * v), p.l_f * p.C_alpha_f / p.J]),
            B=np.array([0.0, 1.0 / p.J]),
            H=np.array([-self._cs / p.m, self._cd / (p.m * v)]),
            D=p.C_alpha_f / p.m,
        )

    def lateral_accel(self, beta: float, yaw_rate: float, delta: float, v: float) -> float:
        """a_y of eq. (28) in m/s^2 (positive = left)."""
        m = self._m
        return (self.vehicle.C_alpha_f * delta - self._cs * beta + self._cd * yaw_rate / v) / m

    def output_row(self, v: float) -> tuple[float, float, float]:
        """(H_beta, H_yaw, D) of eq. (28) at speed v."""
        m = self._m
        return (-self._cs / m, self._cd / (m * v), self.vehicle.C_alpha_f / m)

    def steady_state_yaw_rate(self, delta: float, v: float) -> float:
        """psi_dot in a steady turn at front angle delta (from A x + C delta = 0)."""
        a11, a12, a21, a22 = self.a_entries(v)
        c1 = self.vehicle.C_alpha_f / (self._m * v)
        c2 = self.vehicle.l_f * self.vehicle.C_alpha_f / self._J
        det = a11 * a22 - a12 * a21
        return (-a11 * c2 + a21 * c1) * delta / det

    # --- discrete time ---------------------------------------------------------------
    def discretize(self, v: float, T: float) -> DiscreteModel:
        """Exact ZOH of (A(v), [C(v), B]) over T seconds, closed form (see module doc)."""
        raw = self._zoh(v, T)
        p11, p12, p21, p22, g11, g12, g21, g22, s11, s12, s21, s22 = raw
        return DiscreteModel(np.array([[p11, p12], [p21, p22]]), np.array([[g11, g12], [g21, g22]]),
                             np.array([[s11, s12], [s21, s22]]), T, v, raw)

    def zoh(self, v: float, T: float) -> DiscreteStep:
        """:meth:`discretize` without the arrays (the same numbers)."""
        return DiscreteStep(T, v, self._zoh(v, T))

    def _zoh(self, v: float, T: float) -> tuple:
        m, J = self._m, self._J
        # a_entries(v), eqs. (17) and (12)
        (p11, p12, p21, p22), (s11, s12, s21, s22) = expm2_and_integral(
            -self._cs / (m * v), self._cd / (m * v * v) - 1.0, self._cd / J, -self._cq / (J * v), T)
        c1 = self._caf / (m * v)
        c2, bj = self._c2, self._bj
        return (p11, p12, p21, p22, s11 * c1 + s12 * c2, s12 * bj, s21 * c1 + s22 * c2, s22 * bj,
                s11, s12, s21, s22)

    def discretize_expm(self, v: float, T: float) -> DiscreteModel:
        """Reference ZOH via ``scipy.linalg.expm`` of the augmented 5x5 matrix
        [[A, C, B, I], [0, 0, 0, 0]] (slow: ~10x the closed form)."""
        from scipy.linalg import expm

        cm = self.continuous(v)
        M = np.zeros((5, 5))
        M[:2, :2] = cm.A
        M[:2, 2] = cm.C
        M[:2, 3] = cm.B
        M[:2, 4] = [1.0, 0.0]
        E = expm(M * T)
        # the identity-input column gives Psi[:, 0]; repeat for the second unit vector
        M2 = np.zeros((3, 3))
        M2[:2, :2] = cm.A
        M2[:2, 2] = [0.0, 1.0]
        E2 = expm(M2 * T)
        Psi = np.column_stack([E[:2, 4], E2[:2, 2]])
        raw = tuple(E[:2, :2].ravel()) + tuple(E[:2, 2:4].ravel()) + tuple(Psi.ravel())
        return DiscreteModel(E[:2, :2], E[:2, 2:4], Psi, T, v, tuple(float(x) for x in raw))


def _phi(lam: complex, T: float) -> complex:
    """(exp(lam T) - 1) / lam, accurate for small |lam T|."""
    z = lam * T
    if abs(z) < 1e-5:
        return T * (1.0 + z / 2.0 + z * z / 6.0)
    return (cmath.exp(z) - 1.0) / lam


def _dphi(s: float, T: float) -> float:
    """d/ds of (exp(s T) - 1)/s, the mu -> 0 limit of the I1 integral."""
    z = s * T
    if abs(z) < 1e-4:
        return T * T * (0.5 + z / 3.0 + z * z / 8.0)
    es = math.exp(z)
    return (T * es * s - (es - 1.0)) / (s * s)


def expm2_and_integral(a11: float, a12: float, a21: float, a22: float, T: float
                       ) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]]:
    """exp(A T) and integral_0^T exp(A t) dt of a real 2x2 matrix, in closed form.

    With s = tr(A)/2, mu^2 = s^2 - det(A), lambda_1,2 = s +- mu (Cayley-Hamilton)::

        exp(A t) = e^{s t} [cosh(mu t) I + sinh(mu t)/mu (A - s I)]
        integral = I0 I + I1 (A - s I),  I0 = (phi(l1) + phi(l2))/2,
                                         I1 = (phi(l1) - phi(l2))/(2 mu)
        phi(l) = (e^{l T} - 1)/l

    (complex mu for complex eigenvalues; the mu -> 0 limit for a repeated one).
    Returns ((p11, p12, p21, p22), (s11, s12, s21, s22)) row-major.
    """
    s = 0.5 * (a11 + a22)
    det = a11 * a22 - a12 * a21
    d = s * s - det
    es = math.exp(s * T)
    if abs(d) * T * T < 1e-16:          # repeated eigenvalue: mu -> 0 limits
        c, sg = es, es * T
        I0 = _phi(s, T).real
        I1 = _dphi(s, T)
    elif d > 0:
        mu = math.sqrt(d)
        c = es * math.cosh(mu * T)
        sg = es * math.sinh(mu * T) / mu
        f1, f2 = _phi(s + mu, T).real, _phi(s - mu, T).real
        I0 = 0.5 * (f1 + f2)
        I1 = (f1 - f2) / (2.0 * mu)
    else:
        w = math.sqrt(-d)
        c = es * math.cos(w * T)
        sg = es * math.sin(w * T) / w
        f = _phi(complex(s, w), T)
        I0 = f.real
        I1 = f.imag / w
    # A - s I = [[a11 - s, a12], [a21, a22 - s]]
    m11, m22 = a11 - s, a22 - s
    Phi = (c + sg * m11, sg * a12, sg * a21, c + sg * m22)
    Psi = (I0 + I1 * m11, I1 * a12, I1 * a21, I0 + I1 * m22)
    return Phi, Psi
