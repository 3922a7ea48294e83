"""W1's limit in a manoeuvre (tools/safety/wheel_yaw_limit.py): the physics, measured on the plant's truth."""
import math

from tools.safety.wheel_yaw_limit import RI_BINS, measure


def test_the_inner_wheels_drive_slip_is_what_limits_w1_and_the_loaded_wheel_with_the_front_one_is_not_limited():
    m = measure("off", 13.9, "dlc", None, None)
    assert [math.isnan(x) for x in m.w1] == [False] * len(RI_BINS), "the off dlc passes every |RI| bin unbraked"
    # the kinematic identity holds while both rear wheels carry load
    assert m.w1[0] < 0.02
    # the unloaded inner wheel's drive slip grows as 1/s_i: at |RI| 0.7-0.9 it is a 0.1 rad/s bias
    assert m.w1[3] > 0.08 and m.w1[3] > 3 * m.w1[1]
    # the drive slip on the unequal loads, kappa_r/(2 s_i), predicts it (to a factor 2: the slip
    # stiffness falls with the lateral load, which the prediction leaves out)
    for meas, pred in zip(m.w1[1:4], m.predicted[1:4]):
        assert 0.5 * pred < meas < 2.0 * pred
    # the loaded rear wheel and the front wheel stay a witness up to the lift
    assert max(m.w1o) < 0.04
