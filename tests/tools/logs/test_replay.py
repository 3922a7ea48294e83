"""``trike replay``: the reference log from ``trike sim`` is reproduced exactly; a change of gain fails."""
from __future__ import annotations

import argparse
import dataclasses
import io
import json
from contextlib import redirect_stdout
from pathlib import Path

import pytest

pytest.importorskip("firmware_py.rcu")

from firmware_py.calibration import load_calibration  # noqa: E402
from tools.logs import replay  # noqa: E402
from tools.logs.analyze import analyze_log  # noqa: E402
from tools.logs.logio import write_candump  # noqa: E402
from tools.logs.replay import replay_log  # noqa: E402

REF = Path(__file__).resolve().parents[2] / "data" / "ref_dlc_paper.log"
REGEN = ("regenerate on purpose with: .venv/bin/trike sim --maneuver dlc --duration 4 --seed 0 "
         "--law paper --log tests/data/ref_dlc_paper.log (see tests/data/README.md)")


def _cli(argv):
    p = argparse.ArgumentParser()
    replay.add_arguments(p)
    assert "examples" in p.epilog
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = replay.run(p.parse_args(argv))
    return rc, json.loads(buf.getvalue())


def test_reference_log_is_reproduced_exactly():
    rc, rep = _cli([str(REF), "--json"])
    assert rep["law"] == "paper" and rep["rate_hz"] == 100.0
    assert all(d["log"] == d["replay"] > 100 for d in rep["frames"].values()), (rep["frames"], REGEN)
    assert rep["first_difference"] is None, (rep["first_difference"], REGEN)
    assert rep["passed"] and rep["identical_payloads"] and rc == 0, REGEN
    # the log exercises the decisions: the controller brakes in it
    a = analyze_log(REF)
    assert a["interventions"] and max(max(d["peak_demand_left_bar"], d["peak_demand_right_bar"])
                                      for d in a["interventions"]) > 10


def test_a_change_of_gain_is_detected():
    cal = load_calibration()
    k = cal.control.paper.k
    changed = cal.replace(control=dataclasses.replace(cal.control, paper=dataclasses.replace(cal.control.paper, k=k * 0.9)))
    rep = replay_log(REF, calibration=changed)
    assert not rep["passed"]
    fd = rep["first_difference"]
    assert fd is not None and fd["signal"].startswith("BrakeCmd.PressureDemand")
    assert rep["signals"][fd["signal"]]["max_abs_dev"] > 0.5
    # within a generous tolerance the same change passes, and the CLI exit status follows
    rep2 = replay_log(REF, calibration=changed, default_tolerance=1000.0)
    assert rep2["passed"] and not rep2["identical_payloads"]


def test_cli_exit_status_and_tolerance_syntax():
    assert replay._parse_tolerances(["0.5", "RiControl=0.002,BrakeCmd.SyncEcho=1"]) == (
        0.5, {"RiControl": 0.002, "BrakeCmd.SyncEcho": 1.0})
    rc, rep = _cli([str(REF), "--json", "--law", "off"])
    assert rc == 1 and not rep["passed"]


def test_direct_bus_replays_an_open_loop_recording(tmp_path):
    from tools.logs.logsynth import record_open_loop
    p = tmp_path / "ol.log"
    write_candump(p, record_open_loop(1.5, law="threshold"))
    rep = replay_log(p, bus="direct")
    assert rep["law"] == "threshold" and rep["passed"] and rep["identical_payloads"]
    assert rep["cycles"] == 150


def test_analyze_reestimates_ri_offline_with_the_firmware():
    rep = analyze_log(REF, reestimate=True)
    off = rep["ri_offline"]
    assert off["available"] and off["max_abs_diff_vs_log"] == 0.0
    assert off["peak_abs"] == rep["ri_peak_abs"]
