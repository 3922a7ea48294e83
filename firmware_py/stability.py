"""Closed-loop stability of the paper's law, Section IV, eqs. (30)-(32).

The law ``B u = [0, k psi_dot]^T`` (a yaw moment M_z = k J psi_dot) gives (31)::

    A_r = A + [[0, 0], [0, k]]

with A from eq. (17)/(12) (NOTES.md: not (30)'s A[0,1]). A real 2x2 matrix is Hurwitz
iff (Routh-Hurwitz on s^2 - tr(A_r) s + det(A_r))::

    trace:        a11 + a22 + k < 0              ->  k < -(a11 + a22)
    determinant:  a11 (a22 + k) - a12 a21 > 0    ->  k < a12 a21 / a11 - a22   (a11 < 0)

so the exact stable range is ``k < k_max = min(both)``. For Table I at 13.9 m/s the
determinant bound 18.32 is the binding one (trace bound 44.47). The paper's eq. (32)
states ``k < a11 + a22 = -44.47``: the trace condition with a sign slip; it is
sufficient for k = -80 but not the stability boundary (NOTES.md).

Discrete time: the RCU computes M_z at the loop rate and holds it (ZOH), so the
sampled-data loop ``x[n+1] = (Phi + k Psi[:, 1] e2^T) x[n]`` is what runs; forward
Euler ``I + T A_r`` is shown for comparison (facts.md: unstable above 20.4 ms for
k = -80 at 13.9 m/s, i.e. T > 2/97.9 s).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .bicycle_model import BicycleModel
from .calibration import Calibration, CalibratedVehicle, CalibrationError


@dataclass(frozen=True)
class RouthHurwitz:
    """Stable range of k at one speed (all in 1/s)."""

    v: float
    k_max_trace: float        # -(a11 + a22)
    k_max_det: float          # a12 a21 / a11 - a22
    paper_bound: float        # eq. (32): a11 + a22

    @property
    def k_max(self) -> float:
        """Exact bound: stable iff k < k_max."""
        return min(self.k_max_trace, self.k_max_det)

    @property
    def binding(self) -> str:
        return "det" if self.k_max_det <= self.k_max_trace else "trace"


def closed_loop_matrix(vehicle: CalibratedVehicle, v: float, k: float) -> np.ndarray:
    """A_r of eq. (31) with A from (17): A + diag(0, k)."""
    A = BicycleModel(vehicle).continuous(v).A.copy()
    A[1, 1] += k
    return A


def routh_hurwitz(vehicle: CalibratedVehicle, v: float) -> RouthHurwitz:
    """Exact stable range of k at speed v (m/s) and the paper's eq. (32) bound."""
    a11, a12, a21, a22 = BicycleModel(vehicle).a_entries(v)
    return RouthHurwitz(v, -(a11 + a22), a12 * a21 / a11 - a22, a11 + a22)


def eigenvalues(vehicle: CalibratedVehicle, v: float, k: float) -> np.ndarray:
    """Eigenvalues of A_r (1/s), sorted by real part."""
    ev = np.linalg.eigvals(closed_loop_matrix(vehicle, v, k))
    return ev[np.argsort(ev.real)]


def sampled_data_matrix(vehicle: CalibratedVehicle, v: float, k: float, T: float, delay_steps: int = 0) -> np.ndarray:
    """Transition matrix of the loop as the RCU runs it: M_z = k J psi_dot[n] held
    over [t_n, t_n + T] (exact ZOH of the plant). ``delay_steps = 1`` applies the
    moment one period late (a full cycle of transport/actuation delay)."""
    dm = BicycleModel(vehicle).discretize(v, T)
    g = dm.Psi[:, 1] * k          # Gamma_M k J = Psi [0, 1/J]^T k J
    if delay_steps == 0:
        M = dm.Phi.copy()
        M[:, 1] += g
        return M
    if delay_steps != 1:
        raise ValueError("delay_steps must be 0 or 1")
    # state [beta, psi_dot, psi_dot held from the previous sample]
    M = np.zeros((3, 3))
    M[:2, :2] = dm.Phi
    M[:2, 2] = g
    M[2, 1] = 1.0
    return M


def spectral_radius(M: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def euler_max_step(vehicle: CalibratedVehicle, v: float, k: float) -> float:
    """Largest forward-Euler step with |1 + T lambda| < 1 for all eigenvalues of A_r
    (inf if A_r is not Hurwitz there is no such step: returns 0)."""
    ev = eigenvalues(vehicle, v, k)
    if np.any(ev.real >= 0):
        return 0.0
    return float(min(-2.0 * l.real / abs(l) ** 2 for l in ev))


def sampled_max_step(vehicle: CalibratedVehicle, v: float, k: float, delay_steps: int = 0,
                     t_hi: float = 1.0, tol: float = 1e-6) -> float:
    """Largest hold period T (s) for which the sampled-data loop is stable (bisection
    from 0; inf-like ``t_hi`` if stable up to it)."""
    def stable(T: float) -> bool:
        return spectral_radius(sampled_data_matrix(vehicle, v, k, T, delay_steps)) < 1.0

    lo, hi = 0.0, 1e-5
    if not stable(hi):
        return 0.0
    while hi < t_hi and stable(hi):
        lo, hi = hi, hi * 2.0
    if hi >= t_hi and stable(t_hi):
        return t_hi
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def analyse(vehicle: CalibratedVehicle, v: float, k: float, rate_hz: float) -> dict:
    """All figures at one speed, as plain JSON-able values."""
    rh = routh_hurwitz(vehicle, v)
    ev = eigenvalues(vehicle, v, k)
    T = 1.0 / rate_hz
    rho0 = spectral_radius(sampled_data_matrix(vehicle, v, k, T, 0))
    rho1 = spectral_radius(sampled_data_matrix(vehicle, v, k, T, 1))
    rho_euler = spectral_radius(np.eye(2) + T * closed_loop_matrix(vehicle, v, k))
    return {
        "speed": v,
        "k": k,
        "k_max": rh.k_max,
        "k_max_det": rh.k_max_det,
        "k_max_trace": rh.k_max_trace,
        "binding_condition": rh.binding,
        "paper_bound": rh.paper_bound,
        "stable": bool(k < rh.k_max),
        "satisfies_paper_bound": bool(k < rh.paper_bound),
        "eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
        "open_loop_eigenvalues": [[float(e.real), float(e.imag)] for e in eigenvalues(vehicle, v, 0.0)],
        "discrete": {
            "rate_hz": rate_hz,
            "T": T,
            "spectral_radius_zoh": rho0,
            "stable_zoh": bool(rho0 < 1.0),
            "spectral_radius_zoh_one_step_delay": rho1,
            "stable_zoh_one_step_delay": bool(rho1 < 1.0),
            "spectral_radius_forward_euler": rho_euler,
            "stable_forward_euler": bool(rho_euler < 1.0),
            "max_step_forward_euler": euler_max_step(vehicle, v, k),
            "max_step_zoh": sampled_max_step(vehicle, v, k, 0),
            "max_step_zoh_one_step_delay": sampled_max_step(vehicle, v, k, 1),
        },
    }


@dataclass
class StableRegion:
    speeds: np.ndarray
    k_max_det: np.ndarray
    k_max_trace: np.ndarray
    paper_bound: np.ndarray
    k: float | None = None
    extra: dict = field(default_factory=dict)


def stable_region(vehicle: CalibratedVehicle, speeds: Sequence[float]) -> StableRegion:
    rows = [routh_hurwitz(vehicle, float(v)) for v in speeds]
    return StableRegion(np.asarray(speeds, float), np.array([r.k_max_det for r in rows]),
                        np.array([r.k_max_trace for r in rows]), np.array([r.paper_bound for r in rows]))


def first_unstable_speed(vehicle: CalibratedVehicle, k: float, v_min: float, v_max: float,
                         n: int = 200) -> float | None:
    """The lowest speed of ``n`` in [v_min, v_max] (m/s) where ``M_z = k J psi_dot`` is
    unstable (k >= k_max, Routh-Hurwitz), or None if it is stable at all of them."""
    for v in np.linspace(v_min, v_max, n):
        if not k < routh_hurwitz(vehicle, float(v)).k_max:
            return float(v)
    return None


STABILITY_CHECK_TOP_SPEED = 60.0   # m/s (216 km/h): above any delta three-wheeler's top speed


def check_paper_gain(cal: Calibration) -> None:
    """The paper law's k must keep the yaw loop stable wherever the law acts, from
    ``control.min_speed`` to :data:`STABILITY_CHECK_TOP_SPEED`; else CalibrationError,
    unless ``control.paper.allow_unstable`` says the unstable law is wanted."""
    law = cal.control.paper
    if law.allow_unstable:
        return
    v = first_unstable_speed(cal.vehicle, law.k, cal.control.min_speed, STABILITY_CHECK_TOP_SPEED)
    if v is not None:
        raise CalibrationError(
            f"{cal.source}: control.paper.k = {law.k:g} 1/s makes the closed loop unstable from {v:.1f} m/s "
            f"(Routh-Hurwitz, see trike stability; the paper's -80 is stable). "
            f"Set control.paper.allow_unstable = true only to study the unstable law")
