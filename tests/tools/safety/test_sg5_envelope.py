"""SG5 envelope grid (tools/safety/sg5_envelope.py): the grid, and a fault-free run of it."""
import pytest

from tools.safety import sg5_envelope as env


def test_amplitudes_keep_the_lateral_acceleration_of_13_9_m_s():
    for v in env.SPEEDS:
        a = env.scaled_amplitude("fishhook", 3.0, v)
        assert a * v ** 2 == pytest.approx(3.0 * 13.9 ** 2, rel=0.01)
    assert env.scaled_amplitude("dlc", 4.5, 20.0) == 4.5          # the dlc follows its path
    assert len(env.grid(["off", "paper"])) == 2 * len(env.SPEEDS) * len(env.MANOEUVRES) * len(env.VEHICLES)


@pytest.mark.parametrize("vehicle", ["table1", "mu0.5"])
def test_a_fault_free_braked_manoeuvre_has_no_false_detection(vehicle):
    case = next(c for c in env.grid(["threshold"])
                if c.speed == 13.9 and c.maneuver == "dlc" and c.amplitude_deg is None and c.vehicle == vehicle)
    first, outcome = env.first_detection(case)
    assert first == {}, (outcome, first)


def test_an_unknown_law_is_a_usage_error(capsys):
    assert env.main(["nolaw"]) == 2
    err = capsys.readouterr().err
    assert "unknown law 'nolaw'" in err and "Traceback" not in err


# the fault-free runs that were false detections (sg7's 5/216 and 3 sine-dwell runs), now
# without: a locked outer rear wheel leaves the axle on the unloaded inner one (beyond its
# linear range on mu_min: no witness), and that holds for the settle time
@pytest.mark.parametrize("law,speed,maneuver,amp,vehicle", [
    ("paper", 13.9, "dlc", 4.5, "table1"),
    ("paper", 8.0, "fishhook", 9.06, "mu0.5"),
    ("paper", 13.9, "fishhook", 5.0, "mu0.5"),
    ("threshold", 20.0, "fishhook", 2.42, "mu0.5"),
    ("paper", 8.0, "sine-dwell", None, "table1"),
    ("threshold", 8.0, "sine-dwell", None, "table1"),
])
def test_former_false_detections_with_a_sliding_rear_axle(law, speed, maneuver, amp, vehicle):
    name, veh, cal, mu = next(x for x in env.VEHICLES if x[0] == vehicle)
    first, outcome = env.first_detection(env.EnvelopeCase(law, speed, maneuver, amp, name, veh, cal, mu))
    assert first == {}, (outcome, first)
