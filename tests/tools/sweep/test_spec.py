"""Sweep specs: TOML and flags give the same spec; every bad key is named, exit 2, nothing written."""
import pytest

from firmware_py.control_laws import LAW_CODES
from tools.cli import main
from tools.sweep.case import Case, case_key
from tools.sweep.spec import SpecError, build_spec, load_spec, parse_range


def test_ranges_include_the_stop_and_survive_float_steps():
    assert parse_range("2:5:0.5", "amplitudes") == (2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)
    assert parse_range("0.1:0.3:0.1", "x") == (0.1, 0.2, 0.3)
    assert parse_range("8,13.9,20", "speeds") == (8.0, 13.9, 20.0)


def test_toml_and_flags_give_the_same_spec(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('maneuvers = ["dlc", "fishhook"]\nspeeds = [8, 13.9]\namplitudes = {start = 2, stop = 3, step = 0.5}\n'
                 'laws = ["off", "paper"]\nseeds = [0, 1]\nmu = [0.9, 0.5]\nduration = 2.0\n')
    a = load_spec(f)
    b = build_spec({"maneuvers": "dlc,fishhook", "speeds": "8,13.9", "amplitudes": "2:3:0.5",
                    "laws": "off,paper", "seeds": "0,1", "mu": "0.9,0.5", "duration": "2"})
    assert a == b
    assert a.amplitudes == (2.0, 2.5, 3.0) and a.mu == (0.9, 0.5) and a.seeds == (0, 1)


def test_default_laws_come_from_the_firmware_registry():
    from tools.sweep.spec import effective_laws
    assert effective_laws(build_spec({"amplitudes": "3"})) == tuple(LAW_CODES)


@pytest.mark.parametrize("values, key", [
    ({"speeds": "8,70", "amplitudes": "3"}, "speeds"),
    ({"amplitudes": "1:2:0"}, "amplitudes"),
    ({"laws": "off,bogus", "amplitudes": "3"}, "laws"),
    ({"maneuvers": "dlc,loop", "amplitudes": "3"}, "maneuvers"),
    ({"mu": "0.05", "amplitudes": "3"}, "mu"),
    ({"seeds": "0,1.5", "amplitudes": "3"}, "seeds"),
    ({"bracket": "5,2", "boundary": "true"}, "bracket"),
    ({"vehicles": "no_such_vehicle", "amplitudes": "3"}, "vehicles"),
    ({"calibrations": "no_such_cal", "amplitudes": "3"}, "calibrations"),
    ({"speeds": "8"}, "amplitudes"),             # a grid with nothing to run
    ({"wheels": "3"}, "wheels"),
])
def test_bad_values_name_their_key(values, key):
    with pytest.raises(SpecError, match=key):
        build_spec(values)


def test_bad_toml_key_names_file_and_key(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("speeds = [8]\namplitude = [3]\n")
    with pytest.raises(SpecError, match=r"bad\.toml: unknown key 'amplitude'"):
        load_spec(f)


def test_cli_bad_spec_one_line_exit_2_nothing_written(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["sweep", "--speeds", "8", "--amplitudes", "3", "--laws", "off,nope", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "laws" in err[0] and "nope" in err[0]
    assert not out.exists()


def test_case_key_follows_content_and_version(tmp_path):
    c = Case("dlc", 13.9, 3.5, "paper")
    assert case_key(c, "v1") == case_key(Case("dlc", 13.9, 3.5, "paper"), "v1")
    assert case_key(c, "v1") != case_key(c, "v2")
    assert case_key(c, "v1") != case_key(Case("dlc", 13.9, 3.5, "paper", mu=0.5), "v1")
    # the same vehicle content at another path is the same case; an edited copy is not
    from plant_sim.params import DEFAULT_VEHICLE
    same = tmp_path / "copy.toml"
    same.write_text(DEFAULT_VEHICLE.read_text())
    edited = tmp_path / "edited.toml"
    edited.write_text(DEFAULT_VEHICLE.read_text().replace("h = 0.54", "h = 0.60"))
    assert case_key(Case("dlc", 13.9, 3.5, "paper", vehicle=str(same)), "v1") == case_key(c, "v1")
    assert case_key(Case("dlc", 13.9, 3.5, "paper", vehicle=str(edited)), "v1") != case_key(c, "v1")


def test_version_digest_follows_the_code_that_computes_a_row_and_nothing_else(tmp_path):
    from tools.sweep.case import source_digest
    (tmp_path / "plant_sim").mkdir()
    (tmp_path / "plant_sim" / "tire.py").write_text("MU = 0.9\n")
    (tmp_path / "README.md").write_text("words\n")
    d0 = source_digest(tmp_path, ("plant_sim",))
    (tmp_path / "README.md").write_text("other words\n")
    assert source_digest(tmp_path, ("plant_sim",)) == d0
    (tmp_path / "plant_sim" / "tire.py").write_text("MU = 1.0\n")
    assert source_digest(tmp_path, ("plant_sim",)) != d0
