"""Vehicle files: Table I exactly, one g, and clear errors for bad files."""
import math

import pytest

from plant_sim.params import VEHICLES_DIR, VehicleFileError, load_vehicle


def test_table1_exactly(table1):
    v = table1.vehicle
    assert (v.m, v.J, v.l_f, v.l_r, v.b_l, v.b_r, v.h, v.C_alpha_f, v.C_alpha_r) == (
        747.0, 1111.0, 1.103, 0.922, 0.525, 0.525, 0.54, 120000.0, 155000.0)
    assert v.g == 9.81  # the project's one g (Table I prints 9.8)
    assert v.l == pytest.approx(2.025) and v.b == pytest.approx(1.05)


def test_numbers_that_follow_from_table1(table1):
    v = table1.vehicle
    fzf, fzl, fzr = v.static_loads
    assert fzf == pytest.approx(3337, abs=1) and fzl == fzr == pytest.approx(1996, abs=1)
    assert v.a_y_lift_centred == pytest.approx(5.195, abs=1e-3)
    assert v.understeer_gradient == pytest.approx(2.09e-4, rel=1e-2)
    assert v.yaw_rate_gain(13.9) == pytest.approx(6.73, abs=0.01)


def test_all_bundled_vehicles_load():
    names = sorted(p.stem for p in VEHICLES_DIR.glob("*.toml"))
    assert {"paper_table1", "loaded_offset_cog"} <= set(names)
    for n in names:
        load_vehicle(n)


def test_loaded_vehicle_offset(loaded):
    v = loaded.vehicle
    assert v.b_l < v.b_r and v.b == pytest.approx(1.05)
    assert v.ri_static == pytest.approx(v.l * (v.b_r - v.b_l) / (v.b * v.l_f))
    assert v.ri_static > 0.2


def _write(tmp_path, text):
    p = tmp_path / "v.toml"
    p.write_text(text)
    return p


BASE = (VEHICLES_DIR / "paper_table1.toml").read_text()


@pytest.mark.parametrize("old,new,key,needle", [
    ("m = 747.0 ", "m = -5.0 ", "vehicle.m", "[50, 5000] kg"),
    ("h = 0.54 ", "h = 'tall' ", "vehicle.h", "must be a number"),
    ("g = 9.81 ", "g = 9.5 ", "vehicle.g", "[9.78, 9.84]"),
    ("mu = 0.9 ", "mu = nan ", "tire.mu", "outside the allowed range"),
    ("throttle = \"hold\"", "throttle = \"floor\"", "driver.throttle", "'hold' | 'speed' | 'off'"),
    ("quantize = true", "quantize = 1", "sensors.quantize", "true or false"),
    ("dead_time = 0.02 ", "dead_time = 2.0 ", "brake.dead_time", "[0, 0.2] s"),
])
def test_bad_value_names_file_key_and_range(tmp_path, old, new, key, needle):
    assert old in BASE
    p = _write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(VehicleFileError) as ei:
        load_vehicle(p)
    msg = str(ei.value)
    assert str(p) in msg and key in msg and needle in msg
    assert isinstance(ei.value, ValueError)


def test_missing_required_key(tmp_path):
    p = _write(tmp_path, BASE.replace("C_alpha_r = 155000.0", "", 1))
    with pytest.raises(VehicleFileError, match=r"missing key\(s\) in \[vehicle\]: C_alpha_r"):
        load_vehicle(p)


def test_unknown_key_and_table(tmp_path):
    p = _write(tmp_path, BASE.replace("[tire]", "[tire]\nmue = 0.8", 1))
    with pytest.raises(VehicleFileError, match=r"unknown key\(s\) in \[tire\]: mue"):
        load_vehicle(p)
    p = _write(tmp_path, BASE + "\n[suspension]\nk = 1\n")
    with pytest.raises(VehicleFileError, match=r"unknown table \[suspension\]"):
        load_vehicle(p)


def test_cog_outside_support_triangle(tmp_path):
    # b_l tiny, b_r large: |RI_static| = l (b_r - b_l) / (b l_f) > 1 - tips over at rest
    p = _write(tmp_path, BASE.replace("b_l = 0.525", "b_l = 0.06", 1).replace("b_r = 0.525", "b_r = 0.99", 1))
    with pytest.raises(VehicleFileError, match="support triangle"):
        load_vehicle(p)


def test_not_toml_and_missing_file(tmp_path):
    p = _write(tmp_path, "[vehicle\nm = 1")
    with pytest.raises(VehicleFileError, match="not valid TOML"):
        load_vehicle(p)
    with pytest.raises(FileNotFoundError, match="bundled vehicles"):
        load_vehicle(tmp_path / "nope.toml")


def test_with_changes_revalidates(table1):
    c = table1.with_changes(tire={"mu": 0.5})
    assert c.tire.mu == 0.5 and table1.tire.mu == 0.9
    assert math.isfinite(c.vehicle.m)
