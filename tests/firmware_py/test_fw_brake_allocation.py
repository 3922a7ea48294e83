"""Allocation: signs from eq. (10), pressure limit, rate limit, one side only."""
import math

import pytest
from hypothesis import given, settings, strategies as st

from firmware_py.brake_allocation import BrakeAllocator, BrakeRequest
from firmware_py.calibration import load_calibration
from firmware_py.control_laws import LawInput, PaperLaw

CAL = load_calibration()
P, A = CAL.vehicle, CAL.actuator
DT = 0.01


def test_positive_yaw_rate_brakes_right_rear():
    # Eq. (10): J psi_ddot = l_f F_yf - l_r F_yr + b_l F_xrl - b_r F_xrr, braking forces as
    # positive magnitudes. A braking force on the RIGHT rear wheel gives -b_r F_xrr, a
    # negative (clockwise) yaw moment. The paper law M_z = k J psi_dot with k = -80 and
    # psi_dot > 0 (left turn, CCW) demands M_z < 0, hence the right rear wheel.
    law = PaperLaw(-80.0, P.J)
    req = law.step(LawInput(yaw_rate=0.05, ri=0.0, speed=13.9), DT)
    assert req.yaw_moment == pytest.approx(-80 * 1111 * 0.05)
    alloc = BrakeAllocator(P, A)
    left, right = alloc.pressures_for(req.yaw_moment)
    assert left == 0 and right == pytest.approx(80 * 1111 * 0.05 / (0.525 * 380))
    assert alloc.yaw_moment_of(left, right) == pytest.approx(req.yaw_moment)
    # and the mirror case
    l2, r2 = alloc.pressures_for(law.step(LawInput(-0.05, 0.0, 13.9), DT).yaw_moment)
    assert r2 == 0 and l2 > 0


def test_pressure_saturates_at_limit():
    alloc = BrakeAllocator(P, A)
    for _ in range(100):
        l, r = alloc.step(BrakeRequest(yaw_moment=-1e6), DT)
    assert (l, r) == (0.0, A.pressure_max_bar)
    assert alloc.step(BrakeRequest(yaw_moment=-1e6, pressure_cap_bar=40.0), 1.0) == (0.0, 40.0)


def test_rate_limit_up_and_down():
    alloc = BrakeAllocator(P, A)
    big = BrakeRequest(yaw_moment=-1e6)
    seq = [alloc.step(big, DT)[1] for _ in range(5)]
    assert seq == pytest.approx([A.rate_up_bar_per_s * DT * (i + 1) for i in range(5)])
    top = seq[-1]
    after = alloc.step(BrakeRequest(), DT)[1]
    assert after == pytest.approx(max(0.0, top - A.rate_down_bar_per_s * DT))


def test_side_switch_releases_first():
    alloc = BrakeAllocator(P, A)
    for _ in range(20):
        alloc.step(BrakeRequest(yaw_moment=-1e5), DT)
    assert alloc.right > 0 and alloc.left == 0
    seen = []
    for _ in range(40):
        l, r = alloc.step(BrakeRequest(yaw_moment=+1e5), DT)
        seen.append((l, r))
        assert not (l > 0 and r > 0), "yaw part on both sides"
    assert seen[-1][0] > 0 and seen[-1][1] == 0


def test_ramp_to_zero_never_rises():
    alloc = BrakeAllocator(P, A)
    for _ in range(50):
        alloc.step(BrakeRequest(yaw_moment=-1e6), DT)
    prev = alloc.right
    n = 0
    while alloc.right > 0:
        _, r = alloc.ramp_to_zero(DT)
        assert r <= prev and r == pytest.approx(max(0.0, prev - A.failsafe_ramp_bar_per_s * DT))
        prev = r
        n += 1
    assert n == math.ceil(A.pressure_max_bar / (A.failsafe_ramp_bar_per_s * DT))


def test_symmetric_part_on_both_sides():
    alloc = BrakeAllocator(P, A)
    for _ in range(50):
        l, r = alloc.step(BrakeRequest(yaw_moment=-500.0, symmetric_bar=5.0), DT)
    assert l == pytest.approx(5.0) and r == pytest.approx(5.0 + 500 / (0.525 * 380))


def test_tyre_limited_moment():
    alloc = BrakeAllocator(P, A)
    load = P.m * P.g * P.l_f / P.l
    # 100 bar is 38 kN: capped at mu F_z of the right wheel (RI = 0: half the rear load)
    m = alloc.tyre_limited_moment(0.0, 100.0, 0.0, load, 0.9)
    assert m == pytest.approx(-P.b_r * 0.9 * load / 2)
    assert alloc.tyre_limited_moment(1.0, 0.0, 0.0, load, 0.9) == pytest.approx(P.b_l * 380.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.one_of(st.floats(-1e7, 1e7), st.just(math.nan)),
                          st.one_of(st.floats(-50, 300), st.just(0.0), st.just(math.nan)),
                          st.floats(0, 0.05)), min_size=1, max_size=60))
def test_invariants_under_any_request(seq):
    alloc = BrakeAllocator(P, A)
    pl = pr = 0.0
    ever_sym = False
    for m, sym, dt in seq:
        ever_sym = ever_sym or sym > 0
        l, r = alloc.step(BrakeRequest(yaw_moment=m, symmetric_bar=sym), dt)
        assert 0.0 <= l <= A.pressure_max_bar and 0.0 <= r <= A.pressure_max_bar
        assert l - pl <= A.rate_up_bar_per_s * dt + 1e-9 and r - pr <= A.rate_up_bar_per_s * dt + 1e-9
        assert pl - l <= A.rate_down_bar_per_s * dt + 1e-9 and pr - r <= A.rate_down_bar_per_s * dt + 1e-9
        if not ever_sym:  # no symmetric part so far: the yaw part never brakes both sides
            assert not (l > 0 and r > 0)
        pl, pr = l, r
