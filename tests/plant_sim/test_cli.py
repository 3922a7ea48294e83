"""`trike plant` through the CLI dispatcher."""
import json

from tools.cli import main


def test_help_has_examples(capsys):
    try:
        main(["plant", "--help"])
    except SystemExit as e:
        assert e.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out and "--clock lockstep" in out and "--vehicle" in out


def test_plant_runs_and_prints_json(capsys):
    rc = main(["plant", "--interface", "virtual", "--channel", "cli-test", "--clock", "real",
               "--duration", "0.1", "--maneuver", "step-steer", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["ticks"] == 10 and res["maneuver"] == "step-steer"


def test_lockstep_without_a_controller_fails_with_one_line(capsys):
    rc = main(["plant", "--interface", "virtual", "--channel", "cli-test-alone", "--clock", "lockstep",
               "--lockstep-timeout", "0.05", "--duration", "0.1", "--json"])
    cap = capsys.readouterr()
    assert rc == 1 and cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "no BrakeCmd answering Sync 0" in lines[0] and "--clock sync" in lines[0]


def test_lockstep_timeout_must_be_positive(capsys):
    for bad in ("0", "-1", "nan"):
        assert main(["plant", "--clock", "lockstep", "--lockstep-timeout", bad]) == 2
        assert "--lockstep-timeout" in capsys.readouterr().err


def test_bad_vehicle_is_a_clear_error(capsys, tmp_path):
    f = tmp_path / "v.toml"
    f.write_text("[vehicle]\nm = 1\n")
    rc = main(["plant", "--vehicle", str(f), "--duration", "0.1"])
    assert rc == 2
    assert "missing key(s) in [vehicle]: J" in capsys.readouterr().err
