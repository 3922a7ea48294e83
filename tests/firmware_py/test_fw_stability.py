"""Stability of the paper's law: Routh-Hurwitz vs eq. (32), eigenvalues, discrete time."""
import json

import numpy as np
import pytest

from firmware_py import stability as st
from firmware_py.calibration import load_calibration

P = load_calibration().vehicle


def test_table_one_at_13_9():
    rh = st.routh_hurwitz(P, 13.9)
    assert rh.k_max_det == pytest.approx(18.32, abs=0.005)
    assert rh.k_max_trace == pytest.approx(44.47, abs=0.005)
    assert rh.k_max == rh.k_max_det and rh.binding == "det"
    assert rh.paper_bound == pytest.approx(-44.47, abs=0.005)   # eq. (32) as printed


@pytest.mark.parametrize("v,kmax", [(5.0, 50.06), (20.0, 13.00)])
def test_other_speeds(v, kmax):
    assert st.routh_hurwitz(P, v).k_max == pytest.approx(kmax, abs=0.005)


def test_paper_gain_eigenvalues():
    ev = st.eigenvalues(P, 13.9, -80.0)
    np.testing.assert_allclose(sorted(ev.real), [-97.86, -26.61], atol=0.01)
    assert np.all(ev.imag == 0)


def test_bound_is_exact():
    rh = st.routh_hurwitz(P, 13.9)
    assert np.all(st.eigenvalues(P, 13.9, rh.k_max - 1e-3).real < 0)
    assert np.any(st.eigenvalues(P, 13.9, rh.k_max + 1e-3).real > 0)
    # between the paper's bound and k_max the loop is still stable: (32) is not the boundary
    assert np.all(st.eigenvalues(P, 13.9, 0.0).real < 0)


def test_discrete_checks():
    a = st.analyse(P, 13.9, -80.0, 100.0)
    d = a["discrete"]
    assert d["stable_zoh"] and d["stable_forward_euler"]
    # facts.md: forward Euler of the k = -80 loop is unstable above a 20.4 ms step
    assert d["max_step_forward_euler"] == pytest.approx(0.0204, abs=5e-5)
    assert d["max_step_zoh"] > 0.02
    assert not st.analyse(P, 13.9, -80.0, 1 / 0.021)["discrete"]["stable_forward_euler"]
    json.dumps(a)  # JSON-able


def test_first_unstable_speed_is_where_k_crosses_k_max():
    # Table I: k_max falls with speed (83.3 at 3 m/s, 18.3 at 13.9, 5.7 at 60)
    assert st.first_unstable_speed(P, -80.0, 3.0, 60.0) is None
    v = st.first_unstable_speed(P, 18.0, 3.0, 60.0, n=571)
    assert v is not None and 13.9 < v < 14.5
    assert st.routh_hurwitz(P, v).k_max <= 18.0 < st.routh_hurwitz(P, v - 0.1).k_max
    assert st.first_unstable_speed(P, 100.0, 3.0, 60.0) == 3.0
