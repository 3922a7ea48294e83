"""Control laws: paper (always on), threshold (hysteresis, PI, outer wheel), off."""
import pytest

from firmware_py.calibration import load_calibration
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
