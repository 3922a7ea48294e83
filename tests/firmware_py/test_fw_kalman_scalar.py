"""The filter's generated scalar step is filterpy's arithmetic: bit for bit against
filterpy on object arrays (the same operations in the same order, on every machine),
within the stated tolerance against filterpy on float64 (BLAS may fuse or reorder), and
the estimator built on it tracks the filterpy estimator step by step."""
from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py import kalman_scalar
from firmware_py.calibration import load_calibration
from firmware_py.kalman_scalar import TOLERANCE, SingularInnovation, _filterpy_step, inverse2, self_check
from firmware_py.state_estimator import FilterState, StateEstimator

CAL = load_calibration()


def _random_cases(n: int, seed: int) -> list[tuple]:
    """Random well-posed steps: P, Q, R symmetric positive definite, entries over decades."""
    rng = np.random.default_rng(seed)

    def spd(scale: float) -> tuple:
        a = rng.normal(size=(2, 2)) * scale
        return tuple((a @ a.T + np.eye(2) * scale * scale * 1e-3).ravel().tolist())

    def mat(scale: float) -> tuple:
        return tuple((rng.normal(size=4) * scale).tolist())

    out = []
    for _ in range(n):
        s = 10.0 ** rng.uniform(-4, 2)
        out.append((tuple(rng.normal(size=2).tolist()), spd(s), mat(1.0), mat(10.0 ** rng.uniform(-6, 0)),
                    tuple((rng.normal(size=2) * [0.1, 1e3]).tolist()), spd(s * 0.1),
                    tuple(rng.normal(size=2).tolist()), mat(10.0 ** rng.uniform(-1, 3)), spd(10.0 ** rng.uniform(-3, 0))))
    return out


@pytest.fixture(scope="module")
def steps():
    s = StateEstimator(CAL)._fast
    assert s is not None, kalman_scalar.failure
    return s


def test_generated_steps_are_filterpys_operations_in_filterpys_order(steps):
    """Bit for bit on object arrays (any machine); against float64 (BLAS: FMA, order) within
    1e-9 of each matrix's largest entry on random, often ill-conditioned steps."""
    cases = _random_cases(400, seed=1)
    worst = self_check(steps, cases, tolerance=1e-9)      # raises unless bit-identical on object arrays
    assert worst <= 1e-9
    for case in cases[:50]:                # and the same, spelled out, for one group of entries
        x, P, F, B, u, Q, z, H, R = case
        prior = steps.predict(*x, *P, *F, *B, *u, *Q)
        exact_prior, exact_post = _filterpy_step(object, *case)
        assert [repr(v) for v in prior] == [repr(v) for v in exact_prior]
        assert [repr(v) for v in steps.update(*prior, *z, *H, *R)] == [repr(v) for v in exact_post]


def test_the_trace_is_a_kalman_step_with_the_joseph_covariance_update(steps):
    """What filterpy does, re-derived independently: the generated update is the Joseph
    form P = (I - K H) P (I - K H)^T + K R K^T, not the short (I - K H) P."""
    x, P, F, B, u, Q, z, H, R = _random_cases(1, seed=2)[0]
    prior = steps.predict(*x, *P, *F, *B, *u, *Q)
    Fm, Bm, Pm = (np.reshape(a, (2, 2)) for a in (F, B, P))
    assert np.allclose(prior[:2], Fm @ x + Bm @ u, rtol=1e-12)
    assert np.allclose(np.reshape(prior[2:], (2, 2)), Fm @ Pm @ Fm.T + np.reshape(Q, (2, 2)), rtol=1e-12)
    post = steps.update(*prior, *z, *H, *R)
    Pp, Hm, Rm = np.reshape(prior[2:], (2, 2)), np.reshape(H, (2, 2)), np.reshape(R, (2, 2))
    K = Pp @ Hm.T @ np.linalg.inv(Hm @ Pp @ Hm.T + Rm)
    IKH = np.eye(2) - K @ Hm
    assert np.allclose(np.reshape(post[2:6], (2, 2)), IKH @ Pp @ IKH.T + K @ Rm @ K.T, rtol=1e-9, atol=1e-15)
    assert np.allclose(post[:2], np.asarray(prior[:2]) + K @ (np.asarray(z) - Hm @ prior[:2]), rtol=1e-9)


def test_the_check_rejects_a_step_that_is_not_filterpys(steps):
    broken = kalman_scalar.Steps(steps.predict, lambda *a: (steps.update(*a)[0] * (1 + 1e-15),) + steps.update(*a)[1:],
                                 steps.source)
    with pytest.raises(AssertionError, match="not filterpy's arithmetic"):
        self_check(broken, _random_cases(3, seed=3))


def test_a_singular_innovation_has_no_closed_form_inverse(steps):
    with pytest.raises(SingularInnovation):
        inverse2(1.0, 2.0, 2.0, 4.0)
    with pytest.raises(SingularInnovation):
        inverse2(math.nan, 0.0, 0.0, 1.0)
    with pytest.raises(SingularInnovation):   # H = 0, R = 0: S = 0
        steps.update(0.1, 0.2, 1.0, 0.0, 0.0, 1.0, 0.3, 0.4, 0, 0, 0, 0, 0, 0, 0, 0)


def _drive(est: StateEstimator, n: int, seed: int) -> list[tuple]:
    """Speed changes through the low-speed hold, dropped IMU samples, brake pulses, and a
    burst of inconsistent measurements (divergence and reset)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        v = 13.9 + 8.0 * math.sin(0.004 * k) if k < n - 300 else 2.0 + 0.05 * (k - (n - 300))
        delta = 0.03 * math.sin(0.05 * k)
        m_z = -1500.0 * max(0.0, math.sin(0.02 * k))
        z = None if k % 9 == 4 else (0.3 * delta * v + rng.normal(0, 0.01), 2.0 * delta * v + rng.normal(0, 0.1))
        if 900 <= k < 960:
            z = (2.5, -20.0)
        e = est.step(0.01 if k % 50 else 0.013, v, delta, m_z, z, active=v >= CAL.control.min_speed)
        out.append((e, est.P))
    return out


def test_the_fast_estimator_tracks_filterpy_step_by_step():
    fast, ref = StateEstimator(CAL), StateEstimator(CAL, fast=False)
    assert fast._fast is not None and ref._fast is None
    a, b = _drive(fast, 2400, seed=4), _drive(ref, 2400, seed=4)
    states = {e.state for e, _ in a}
    assert {FilterState.RUNNING, FilterState.RESET, FilterState.DIVERGED, FilterState.HOLD_LOW_SPEED} <= states
    for k, ((ea, Pa), (eb, Pb)) in enumerate(zip(a, b)):
        assert ea.state is eb.state, k
        got, want = (ea.beta, ea.yaw_rate, *Pa), (eb.beta, eb.yaw_rate, *Pb)
        scale = max(abs(w) for w in want) or 1.0
        assert all(abs(g - w) <= 1e-9 * scale for g, w in zip(got, want)), (k, got, want)
        assert (math.isnan(ea.nis) and math.isnan(eb.nis)) or math.isclose(ea.nis, eb.nis, rel_tol=1e-9), k
    assert fast.divergences == ref.divergences >= 1 and fast.resets == ref.resets


def test_on_the_calibrated_model_float64_filterpy_differs_at_most_in_the_last_bits(steps):
    """The start-up check's own cases, and the same over a denser grid of speeds and periods."""
    est = StateEstimator(CAL)
    assert self_check(steps, est._check_cases()) <= TOLERANCE
    cases = []
    for v in np.linspace(2.0, 45.0, 30):
        for T in (0.001, 0.002, 0.005, 0.01, 0.02):
            base = est._check_cases()[1]
            raw = est.model._zoh(float(v), T)
            q11, q12, q22 = est._q_entries(raw, T, float(v))
            cases.append(base[:2] + (raw[:4], raw[4:8], base[4], (q11, q12, q12, q22), base[6],
                                     (0.0, 1.0, est._hb, est._cd_m / float(v)), base[8]))
    assert self_check(steps, cases) <= TOLERANCE
