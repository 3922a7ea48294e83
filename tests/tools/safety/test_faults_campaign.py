"""The fault campaign against the safety goals SG1-SG6 (SG7 reported).

- The CI subset (``trike faults --quick``: every catalogue scenario, hence every fault
  kind, on dlc, plus the three fault-free baselines) must hold every goal.
- The oracle must be able to fail: mutants of the firmware, its calibration and the
  brake unit are run through the same checks and each must violate its goal.
- The goal checks on synthetic records, and the CLI contract (one JSON object, exit code).
"""
import argparse
import json
import math

import pytest

from dbc.codec import FrameDecoder
from dbc.e2e import protect
from tools.safety import fault_scenarios as fs
from tools.safety.fault_injection import FaultKind
from tools.safety.faults import Bench, add_arguments, listing, run, run_campaign, select_cases
from tools.safety.safety_goals import (ACTIVE, FAILSAFE, REQUIRED, TickRecord, check_sg1, check_sg2, check_sg3, check_sg4,
                                check_sg5)

PERIOD = 0.01


def _args(*argv):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(list(argv))


@pytest.fixture(scope="module")
def quick():
    return run_campaign(select_cases(_args("--quick")))


# ------------------------------------------------------------------------ the CI subset

def test_the_ci_subset_covers_every_fault_kind_and_every_manoeuvre(quick):
    kinds = {c.case.fault.kind for c in quick.cases if c.case.fault}
    assert kinds == set(FaultKind)
    assert {c.case.maneuver.name for c in quick.cases} == {"straight", "dlc", "fishhook"}


def test_the_ci_subset_holds_every_safety_goal(quick):
    # SG7 (value faults) is checked and reported, not yet met in every case: its known
    # violations are listed in docs/safety.md ("Value faults"); SG1-SG6 must hold
    bad = {sg: g["violations"] for sg, g in quick.goals.items() if not g["passed"] and sg != "SG7"}
    assert not bad, json.dumps(bad, indent=1)
    assert quick.goals["SG7"]["checked_in"] >= 7      # every value-fault scenario on dlc
    # each goal was actually exercised, not vacuously true
    for sg in ("SG1", "SG2", "SG3", "SG4", "SG5", "SG6"):
        assert quick.goals[sg]["checked_in"] >= 3, sg


def _case(rep, name):
    return next(c for c in rep.cases if c.case.name == name).to_dict()


def test_what_the_campaign_shows(quick):
    # a lost input: FAILSAFE by the third missing cycle, status kept flowing
    lost = _case(quick, "drop_message/dlc")
    assert lost["detected"] and lost["reaction"] == "FAILSAFE" and lost["time_to_detection_s"] <= 0.02 + 1e-9
    assert lost["status_kept_flowing"]
    # transport corruption is rejected: identical to losing the frame (twin compared)
    crc = _case(quick, "corrupt_crc/dlc")
    assert crc["twin_compared"] and crc["goals"]["SG1"]["verdict"] == "pass"
    # the brake unit releases by itself when the commands stop being valid
    # every command fails its MAC: released after auth_fail_limit = 5 of them, before the 100 ms timeout
    assert _case(quick, "corrupt_crc@BrakeCmd/dlc")["brake_release_s"] == pytest.approx(0.05, abs=0.011)
    # SecOC: the spoofed BrakeCmd that braked (and rolled the trike over) before is rejected
    spoof = _case(quick, "spoofed_frame@BrakeCmd/dlc")
    assert spoof["extra_brake_work_bar_s"] == 0.0 and not spoof["rolled_over"]
    assert spoof["goals"]["SG6"]["verdict"] == "pass" and spoof["twin_compared"]
    # baselines are clean
    for m in ("straight", "dlc", "fishhook"):
        base = _case(quick, f"no_fault/{m}")
        assert not base["detected"] and base["unintended_demand_bar_s"] == 0.0


# ------------------------------------------------------------------------ the oracle can fail

def _one(fault: str, maneuver: str = "dlc", **bench):
    m = fs.maneuvers([maneuver], 2.0)
    return run_campaign(fs.cases(fs.templates([fault]), m), Bench(**bench))


def test_a_firmware_that_ignores_crcs_violates_sg1(monkeypatch):
    """Mutant RCU: its decoder repairs every CRC before checking it."""
    import firmware_py.rcu as rcu_mod

    class CrcBlindDecoder(FrameDecoder):
        def decode(self, msg):
            spec = self.contract.by_id.get(msg.arbitration_id)
            if spec is not None and spec.data_ids and len(msg.data) == spec.length and not msg.is_error_frame:
                data = bytearray(msg.data)
                protect(data, data[1] & 0x0F, spec.data_ids)
                msg = type(msg)(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False,
                                timestamp=msg.timestamp)
            return super().decode(msg)

    monkeypatch.setattr(rcu_mod, "FrameDecoder", CrcBlindDecoder)
    rep = _one("bit_flip")
    assert not rep.goals["SG1"]["passed"]
    assert "invalid data reached the output" in rep.goals["SG1"]["violations"][0]["detail"]


def test_a_late_timeout_violates_sg2(tmp_path):
    cal = tmp_path / "slow_timeout.toml"
    cal.write_text('base = "paper_table1.toml"\n[validation]\ntimeout_cycles = 6.0\n')
    rep = _one("drop_message", calibration=cal)
    assert not rep.goals["SG2"]["passed"]
    assert "not detected within 3 cycles" in rep.goals["SG2"]["violations"][0]["detail"]


def test_a_brake_unit_that_holds_commands_too_long_violates_sg3(tmp_path):
    from plant_sim.params import DEFAULT_VEHICLE

    text = DEFAULT_VEHICLE.read_text()
    assert "cmd_timeout = 0.1" in text
    veh = tmp_path / "sticky_brake_unit.toml"
    # (and no early release on authentication failures, which would hide the long timeout)
    assert "auth_fail_limit = 5" in text
    veh.write_text(text.replace("cmd_timeout = 0.1", "cmd_timeout = 0.3").replace("auth_fail_limit = 5",
                                                                                  "auth_fail_limit = 100"))
    rep = _one("corrupt_crc@BrakeCmd", vehicle=veh)
    assert not rep.goals["SG3"]["passed"]


@pytest.mark.parametrize("attack", ["forged_cmd", "replay_1s"])
def test_a_brake_unit_that_skips_authentication_violates_sg6(monkeypatch, attack):
    """Mutant brake unit: it believes every BrakeCmd is authentic (the pre-SecOC unit). Only
    the unit's verifier is the mutant's; the campaign's oracle keeps the real one."""
    import plant_sim.brake_unit as bu_mod
    from dbc.secoc import CommandVerifier, Verdict

    class Credulous(CommandVerifier):
        def verify(self, data):
            return Verdict.OK

    monkeypatch.setattr(bu_mod, "CommandVerifier", Credulous)
    rep = _one(attack)
    assert not rep.goals["SG6"]["passed"]
    assert "did not authenticate" in rep.goals["SG6"]["violations"][0]["detail"]


def test_the_secoc_attacks_never_move_a_brake():
    rep = run_campaign(fs.cases(fs.templates(["forged_cmd", "wrong_key_cmd", "replay", "spoofed_frame@BrakeCmd"]),
                                fs.maneuvers(["straight"], 2.0)))
    assert rep.goals["SG6"]["passed"] and rep.goals["SG1"]["passed"], rep.goals
    for c in rep.cases:
        d = c.to_dict()
        if d["fault"]:
            assert d["extra_brake_work_bar_s"] < 1.0 and d["goals"]["SG6"]["verdict"] == "pass", d


def test_a_controller_that_stops_sending_status_violates_sg4(monkeypatch):
    import firmware_py.rcu as rcu_mod

    real = rcu_mod.Rcu._transmit

    def mute_after_onset(self, now):
        if now < 1.3:
            real(self, now)

    monkeypatch.setattr(rcu_mod.Rcu, "_transmit", mute_after_onset)
    rep = _one("duplicate")
    assert not rep.goals["SG4"]["passed"]


# ------------------------------------------------------------------------ goal checks on synthetic records

def rec(k, mode=ACTIVE, demand=(10.0, 0.0), ok=True, cmd_ok=True, released=False, ran=1, status="tx", bits=0):
    return TickRecord(k=k, t=k * PERIOD, ran=ran, mode=mode, fault_bits=bits, demand=demand, status_tx=status,
                      inputs_ok={n: (ok if n == "Imu" else True) for n in REQUIRED}, inputs_altered=False,
                      cmd_ok=cmd_ok, unit_cmd=demand, released=released, pressure=demand, ri_true=0.0,
                      lifted=False, rolled=False)


def test_sg1_catches_a_rise_in_failsafe_and_a_twin_difference():
    ok = [rec(0), rec(1, FAILSAFE, (8.0, 0.0)), rec(2, FAILSAFE, (6.0, 0.0))]
    assert check_sg1(ok, None).passed
    assert not check_sg1(ok[:2] + [rec(2, FAILSAFE, (9.0, 0.0))], None).passed
    twin = [rec(0), rec(1, ACTIVE, (8.5, 0.0)), rec(2, FAILSAFE, (6.0, 0.0))]
    assert not check_sg1([rec(0), rec(1, ACTIVE, (8.0, 0.0))], twin).passed   # same mode, other demand
    assert check_sg1(ok, twin).passed                                           # it failed safe: explained


def test_sg2_needs_failsafe_by_the_third_missing_cycle_and_a_ramp_to_zero():
    good = [rec(k) for k in range(5)] + [rec(5, ok=False), rec(6, ok=False),
                                         rec(7, FAILSAFE, (5.0, 0.0), ok=False), rec(8, FAILSAFE, (0.0, 0.0), ok=False)]
    g, eps = check_sg2(good, 1000.0, PERIOD)
    assert g.passed and eps[0].detect_cycles == 3 and eps[0].message == "Imu"
    late = good[:7] + [rec(7, ok=False), rec(8, FAILSAFE, (0.0, 0.0), ok=False)]
    assert not check_sg2(late, 1000.0, PERIOD)[0].passed
    stuck = good[:8] + [rec(k, FAILSAFE, (5.0, 0.0), ok=False) for k in range(8, 14)]
    assert not check_sg2(stuck, 1000.0, PERIOD)[0].passed
    short = [rec(k) for k in range(5)] + [rec(5, ok=False), rec(6, ok=False), rec(7)]
    assert not check_sg2(short, 1000.0, PERIOD)[0].applicable     # two cycles is not a loss


def test_sg3_needs_the_release_100_ms_after_the_last_valid_command():
    rs = [rec(k) for k in range(3)] + [rec(k, cmd_ok=False, released=k >= 12) for k in range(3, 20)]
    g, took = check_sg3(rs, PERIOD)
    assert g.passed and took == pytest.approx(0.1)
    late = [rec(k) for k in range(3)] + [rec(k, cmd_ok=False, released=k >= 13) for k in range(3, 20)]
    assert not check_sg3(late, PERIOD)[0].passed


def test_sg4_and_sg5():
    rs = [rec(k) for k in range(10)]
    assert check_sg4(rs, "", 0)[0].passed
    assert not check_sg4(rs, "RuntimeError: boom", 0)[0].passed
    assert not check_sg4(rs, "", 2)[0].passed
    gap = rs[:4] + [rec(k, ran=0, status="") for k in range(4, 7)] + rs[7:]
    assert not check_sg4(gap, "", 0)[0].passed
    assert check_sg4(gap, "", 0, [(0.04, 0.07)])[0].passed                   # an injected overrun window
    assert check_sg5(rs).passed
    assert not check_sg5(rs[:5] + [rec(5, bits=1 << 8)] + rs[6:]).passed
    assert check_sg5(rs[:5] + [rec(5, bits=1 << 8)] + rs[6:], until=0.05).passed   # after the onset: not false
    assert check_sg5([rec(k, bits=1 << 13) for k in range(5)]).passed         # low speed is not a fault


# ------------------------------------------------------------------------ CLI

def test_list_json_is_one_object_with_every_kind(capsys):
    assert run(_args("--list", "--json")) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["kinds"]) == {k.value for k in FaultKind}
    assert {"SG1", "SG2", "SG3", "SG4", "SG5", "SG6", "SG7"} <= set(data["goals"])
    assert data == listing()


def test_run_json_and_exit_status(capsys):
    rc = run(_args("--fault", "duplicate", "--maneuver", "straight", "--duration", "1.5", "--json"))
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    data = json.loads(out)
    assert rc == (0 if data["ok"] else 1)
    assert [r["case"] for r in data["results"]] == ["no_fault/straight", "duplicate/straight"]


def test_scenario_files_and_unknown_names(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[[fault]]\nkind = "corrupt_crc"\ntarget = "WheelSpeeds"\nonset = 0.7\nduration = 0.2\n')
    cases = select_cases(_args("--scenario", str(f), "--maneuver", "straight"))
    assert [c.name for c in cases] == ["no_fault/straight", "corrupt_crc@WheelSpeeds/straight"]
    assert cases[1].onset == 0.7 and cases[1].fault.twin
    with pytest.raises(ValueError, match="unknown fault"):
        select_cases(_args("--fault", "gremlins"))
    with pytest.raises(ValueError, match="unknown campaign manoeuvre"):
        select_cases(_args("--maneuver", "slalom"))
    assert math.isinf(fs.Case(fs.MANEUVERS["dlc"], None).onset)
