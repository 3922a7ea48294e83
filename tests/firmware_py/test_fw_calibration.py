"""Calibration loading: Table I values, g = 9.81, and clear errors for bad files."""
import dataclasses
from pathlib import Path

import pytest

from firmware_py.calibration import (DEFAULT_CALIBRATION, CalibrationError, describe, load_calibration)


def test_table_one_values():
    cal = load_calibration()
    v = cal.vehicle
    assert (v.m, v.J, v.l_f, v.l_r, v.b_l, v.b_r, v.h) == (747, 1111, 1.103, 0.922, 0.525, 0.525, 0.54)
    assert (v.C_alpha_f, v.C_alpha_r) == (120000, 155000)
    assert v.g == 9.81  # project-wide constant; Table I's 9.8 is noted in the TOML
    assert v.l == pytest.approx(2.025) and v.b == pytest.approx(1.05)
    assert cal.control.paper.k == -80
    assert (cal.control.threshold.ri_on, cal.control.threshold.ri_off) == (0.6, 0.4)
    assert cal.actuator.brake_gain == 380
    assert cal.control.min_speed == 3.0
    assert cal.validation.timeout_cycles == 3
    assert cal.sensors.yaw_rate == 0.005 and cal.sensors.accel_lat == 0.05


def test_bare_name_resolves_in_package():
    assert load_calibration("paper_table1").vehicle.m == 747


def _write(tmp_path: Path, text: str, name: str = "cal.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_out_of_range_names_file_key_and_range(tmp_path):
    p = _write(tmp_path, 'base = "paper_table1.toml"\n[vehicle]\nm = -5.0\n')
    with pytest.raises(CalibrationError) as ei:
        load_calibration(p)
    msg = str(ei.value)
    assert str(p) in msg and "vehicle.m" in msg and "-5" in msg and "(50, 5000]" in msg


def test_wrong_type_is_an_error(tmp_path):
    p = _write(tmp_path, 'base = "paper_table1.toml"\n[control.paper]\nk = "-80"\n')
    with pytest.raises(CalibrationError, match="control.paper.k"):
        load_calibration(p)


def test_unknown_key_is_an_error_not_ignored(tmp_path):
    p = _write(tmp_path, 'base = "paper_table1.toml"\n[vehicle]\nmass = 700.0\n')
    with pytest.raises(CalibrationError, match="unknown key.*mass"):
        load_calibration(p)


def test_missing_key_is_an_error_not_defaulted(tmp_path):
    text = DEFAULT_CALIBRATION.read_text().replace("h = 0.54", "")
    with pytest.raises(CalibrationError, match=r"missing key\(s\) in \[vehicle\]: h"):
        load_calibration(_write(tmp_path, text))


def test_base_inherits_and_overrides(tmp_path):
    p = _write(tmp_path, 'base = "paper_table1.toml"\n[vehicle]\nb_l = 0.5\nb_r = 0.55\n')
    cal = load_calibration(p)
    assert (cal.vehicle.b_l, cal.vehicle.b_r, cal.vehicle.m) == (0.5, 0.55, 747)


def test_hysteresis_order_checked(tmp_path):
    p = _write(tmp_path, 'base = "paper_table1.toml"\n[control.threshold]\nri_off = 0.7\n')
    with pytest.raises(CalibrationError, match="ri_off"):
        load_calibration(p)


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(CalibrationError, match="not valid TOML"):
        load_calibration(_write(tmp_path, "[vehicle\n"))
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "nope.toml")


def test_calibration_error_is_a_value_error():
    # tools/cli.py turns ValueError into a one-line message without a traceback
    assert issubclass(CalibrationError, ValueError)


def test_replace_is_checked():
    cal = load_calibration()
    with pytest.raises(CalibrationError, match="vehicle.h"):
        cal.replace(vehicle=dataclasses.replace(cal.vehicle, h=-1.0))


def test_every_key_is_documented():
    keys = {k for k, *_ in describe()}
    assert "vehicle.C_alpha_f" in keys and "control.threshold.ri_on" in keys and "validation.stuck_time" in keys


def test_unstable_paper_gain_is_rejected_unless_explicitly_allowed(tmp_path):
    """k = +80: trike stability calls the loop unstable (k_max 83 at 3 m/s, 18 at 13.9):
    the paper law must refuse it with the speed, unless allow_unstable says it is on
    purpose; the analysis tool may still load it (to show why)."""
    from firmware_py.control_laws import make_law
    p = _write(tmp_path, 'base = "paper_table1.toml"\n[control.paper]\nk = 80.0\n')
    cal = load_calibration(p)
    with pytest.raises(CalibrationError, match=r"control.paper.k = 80 .* unstable from 3.3 m/s.*allow_unstable"):
        make_law("paper", cal)
    make_law("threshold", cal)                      # k is not used by the threshold law
    ok = _write(tmp_path, 'base = "paper_table1.toml"\n[control.paper]\nk = 80.0\nallow_unstable = true\n', "u.toml")
    assert make_law("paper", load_calibration(ok)).k == 80.0
    # a positive gain below k_max everywhere up to 60 m/s (5.7 1/s) is stable, hence accepted
    small = _write(tmp_path, 'base = "paper_table1.toml"\n[control.paper]\nk = 5.0\n', "s.toml")
    assert make_law("paper", load_calibration(small)).k == 5.0


def test_offset_cog_calibration_matches_its_plant_vehicle():
    """The RCU's view of the offset-CoG vehicle is the plant's truth, key for key."""
    import tomllib
    plant = tomllib.loads((Path(__file__).resolve().parents[2] / "plant_sim" / "vehicles"
                           / "loaded_offset_cog.toml").read_text())["vehicle"]
    cal = load_calibration("loaded_offset_cog").vehicle
    for f in dataclasses.fields(cal):
        assert getattr(cal, f.name) == plant[f.name], f.name


@pytest.mark.parametrize("name", ["paper_table1", "loaded_offset_cog"])
def test_sensor_noise_figures_are_the_plant_sensors(name):
    """[sensors] is the noise the RCU receives: each figure is the plant's sensor noise RMS
    (the bands of redundancy.py and the filter's R are derived from them)."""
    import tomllib
    plant = tomllib.loads((Path(__file__).resolve().parents[2] / "plant_sim" / "vehicles"
                           / f"{name}.toml").read_text())["sensors"]
    s = load_calibration(name).sensors
    assert (s.yaw_rate, s.accel_lat, s.steer_angle, s.wheel_speed) == (
        plant["gyro_noise"], plant["accel_noise"], plant["steer_noise"], plant["wheel_speed_noise"])


def test_roll_period_is_the_body_roll_mode_of_the_calibration():
    """2 pi sqrt((I_xx + m h^2) / (K - m g h)): 0.43 s for Table I (f = 2.33 Hz, docs/control.md §2)."""
    from firmware_py.calibration import load_calibration
    v = load_calibration().vehicle
    assert v.roll_period == pytest.approx(1 / 2.33, rel=0.01)
