"""Control laws: paper (always on), threshold (hysteresis, PI, outer wheel), off."""
import pytest

from firmware_py.calibration import load_calibration
from firmware_py.brake_allocation import BrakeAllocator
from firmware_py.control_laws import LawInput, make_law

CAL = load_calibration()
DT = 0.01


def test_paper_law_moment():
    law = make_law("paper", CAL)
    assert law.code == 1
    assert law.step(LawInput(0.4, 0.0, 13.9), DT).yaw_moment == pytest.approx(-80 * 1111 * 0.4)  # ~35.5 kN m
    assert law.step(LawInput(0.0, -0.9, 13.9), DT).yaw_moment == 0.0


def test_off_law_never_brakes():
    law = make_law("off", CAL)
    r = law.step(LawInput(1.0, -0.99, 13.9), DT)
    assert r.yaw_moment == 0 and r.symmetric_bar == 0 and law.code == 0


def test_threshold_hysteresis_and_outer_wheel():
    law = make_law("threshold", CAL)
    assert law.code == 2
    assert law.step(LawInput(0.3, -0.55, 13.9), DT).yaw_moment == 0      # below ri_on: off
    r = law.step(LawInput(0.3, -0.65, 13.9), DT)                          # engages
    assert r.yaw_moment < 0            # RI < 0: load on the right -> brake the right (outer) wheel
    assert law.step(LawInput(0.3, -0.5, 13.9), DT).yaw_moment < 0        # hysteresis: still on at 0.5
    assert law.step(LawInput(0.3, -0.39, 13.9), DT).yaw_moment == 0      # off below ri_off
    assert law.step(LawInput(0.3, -0.5, 13.9), DT).yaw_moment == 0       # and stays off
    r = law.step(LawInput(-0.3, 0.7, 13.9), DT)
    assert r.yaw_moment > 0            # RI > 0: right turn, brake the left (outer) wheel


def test_threshold_pi_integrates_and_caps():
    law = make_law("threshold", CAL)
    t = CAL.control.threshold
    p = []
    for _ in range(300):
        r = law.step(LawInput(0.3, -0.8, 13.9), DT)
        p.append(-r.yaw_moment / (CAL.vehicle.b_r * CAL.actuator.brake_gain))
    assert p[0] == pytest.approx(t.kp_bar * 0.4 + t.ki_bar_per_s * 0.4 * DT)
    assert all(b >= a - 1e-12 for a, b in zip(p, p[1:]))   # integrates up
    assert max(p) == pytest.approx(t.pressure_max_bar)     # capped, no windup beyond


def test_threshold_speed_reduction_after_delay():
    law = make_law("threshold", CAL)
    t = CAL.control.threshold
    n_delay = round(t.speed_reduction_delay / DT)
    syms = [law.step(LawInput(0.3, -0.7, 13.9), DT).symmetric_bar for _ in range(n_delay + 2)]
    assert syms[0] == 0 and syms[-1] == t.speed_reduction_pressure_bar


def test_unknown_law():
    with pytest.raises(ValueError, match="unknown control law"):
        make_law("bang", CAL)


def test_threshold_trigger_looks_ahead_on_a_fast_rise():
    cal = load_calibration()
    fast, slow = make_law("threshold", cal), make_law("threshold", cal)
    # |RI| at 0.45, below ri_on = 0.6: a fast rise (4 /s) engages, a steady value does not
    engaged_fast = engaged_slow = False
    for k in range(10):
        r_fast = fast.step(LawInput(0.3, -(0.05 + 0.04 * k), 13.9), DT)
        r_slow = slow.step(LawInput(0.3, -0.45, 13.9), DT)
        engaged_fast |= r_fast.yaw_moment < 0
        engaged_slow |= r_slow.yaw_moment < 0
    assert engaged_fast and not engaged_slow


def test_threshold_slip_limiter_cuts_a_locking_wheel():
    cal = load_calibration()
    law = make_law("threshold", cal)
    t = cal.control.threshold
    for _ in range(20):
        r = law.step(LawInput(0.3, -0.9, 13.9, slip_left=0.0, slip_right=0.0), DT)
    assert r.cap_right_bar == t.pressure_max_bar
    for _ in range(5):  # the braked (right) wheel locks
        r = law.step(LawInput(0.3, -0.9, 13.9, slip_left=0.0, slip_right=0.9), DT)
    assert r.cap_right_bar == pytest.approx(t.pressure_max_bar - 5 * t.slip_release_bar_per_s * DT)
    assert r.cap_left_bar == t.pressure_max_bar
    alloc = BrakeAllocator(cal.vehicle, cal.actuator)
    for _ in range(50):
        left, right = alloc.step(r, DT)
    assert left == 0.0 and right == pytest.approx(r.cap_right_bar)


def test_rear_wheel_slips_against_the_front_wheel():
    from firmware_py.control_laws import rear_wheel_slips
    assert rear_wheel_slips(10.0, 10.0, 10.0) == (0.0, 0.0)
    assert rear_wheel_slips(10.0, 8.0, 0.0) == pytest.approx((0.2, 1.0))
    assert rear_wheel_slips(10.0, 12.0, 10.0) == (0.0, 0.0)          # a faster wheel is not slip
    assert rear_wheel_slips(0.5, 0.0, 0.25) == pytest.approx((1.0, 0.75))   # v_ref at least 1 m/s
