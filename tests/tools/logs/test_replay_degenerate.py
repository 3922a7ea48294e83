"""``trike replay`` is a regression gate: it must fail, with the reason, whenever the log
gives it nothing (or too little) to compare (issue 10, item 1), and its verdict must
agree with its own evidence."""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

from tools.cli import main
from tools.logs.replay import MIN_COMPARED_CYCLES, replay_log

REF = Path(__file__).resolve().parents[2] / "data" / "ref_dlc_paper.log"
RCU_IDS = ("0A0", "300", "301")      # BrakeCmd, RcuStatus, RcuEstimate
LINES = REF.read_text().splitlines()


def _is_rcu(line: str) -> bool:
    return line.split()[2].split("#")[0] in RCU_IDS


def _fd(line: str) -> str:      # the same frame as CAN FD (candump -L: ID##<flags><data>)
    ts, ch, frame = line.split()
    cid, data = frame.split("#")
    return f"{ts} {ch} {cid}##0{data}"


DEGENERATE = {
    "empty": ([], "no classic CAN frame"),
    "random bytes": (None, "could not be parsed"),
    "one line": (LINES[:1], "no RCU output frame"),
    "only CAN FD frames": ([_fd(ln) for ln in LINES[:600]], "CAN FD frames ignored"),
    "no RCU outputs": ([ln for ln in LINES if not _is_rcu(ln)], "no RCU output frame"),
    "no inputs": ([ln for ln in LINES if _is_rcu(ln)], "no input frame"),
    "too few cycles": (LINES[:11 * (MIN_COMPARED_CYCLES - 2)], f"fewer than the minimum {MIN_COMPARED_CYCLES}"),
    "unparsed lines": (LINES + [f"garbage {i}" for i in range(50)], "could not be parsed"),
}


def _write(tmp_path: Path, name: str, lines: list[str] | None) -> Path:
    p = tmp_path / (re.sub(r"\W+", "_", name) + ".log")
    if lines is None:
        p.write_bytes(os.urandom(100_000))
    else:
        p.write_text("".join(f"{ln}\n" for ln in lines))
    return p


@pytest.mark.parametrize("case", DEGENERATE, ids=list(DEGENERATE))
def test_degenerate_log_fails_with_its_reason(case, tmp_path, capsys):
    lines, reason = DEGENERATE[case]
    log = _write(tmp_path, case, lines)
    rep = replay_log(log)
    assert rep["passed"] is False and rep["identical_payloads"] is False
    assert any(reason in r for r in rep["reasons"]), rep["reasons"]
    # the CLI: exit 1, the reason on the verdict line, in JSON too
    assert main(["replay", str(log)]) == 1
    out = capsys.readouterr().out
    assert "PASS" not in out and re.search(r"^FAIL: ", out, re.M) and reason in out
    assert main(["replay", str(log), "--json"]) == 1
    js = json.loads(capsys.readouterr().out)
    assert js["passed"] is False and any(reason in r for r in js["reasons"])


def test_unparsed_threshold_is_a_knob(tmp_path):
    log = _write(tmp_path, "few garbage", LINES + ["garbage"])
    assert replay_log(log)["passed"] is True                     # 1 of 4453 lines: below 0.1 %
    rep = replay_log(log, max_unparsed=0.0)
    assert rep["passed"] is False and "1 of 4453 lines" in rep["reasons"][0]


def test_trailing_frames_fail_and_the_verdict_says_so(tmp_path, capsys):
    """Every compared signal equal, but the log has two RcuEstimate frames more than the
    replay produced: FAIL, and the reason names the count, not 'beyond tolerance'."""
    extra = [ln for ln in LINES if ln.split()[2].startswith("301#")][-2:]
    log = _write(tmp_path, "trailing", LINES + extra)
    rep = replay_log(log)
    assert rep["first_difference"] is None and all(v["n_diff"] == 0 for v in rep["signals"].values())
    assert rep["passed"] is False
    assert rep["reasons"] == [f"RcuEstimate: log {rep['frames']['RcuEstimate']['log']} frames, replay "
                              f"{rep['frames']['RcuEstimate']['replay']} (2 trailing in the log after the last "
                              "compared one)"]
    assert main(["replay", str(log)]) == 1
    assert "beyond tolerance" not in capsys.readouterr().out


def test_rate_comes_from_simulated_time_not_log_timestamps(tmp_path):
    """A lock-step log recorded on a slow (emulated) machine: wall-clock stamps 150 ms
    apart per Sync, SimTime 10 ms apart. The control rate is the simulated one."""
    out, k = [], -1
    for ln in LINES:
        ts, rest = ln.split(" ", 1)
        if ln.split()[2].startswith("080#"):
            k += 1
        out.append(f"({1.7e9 + 0.15 * max(k, 0) + 1e-6 * len(out):.6f}) {rest}")
    log = _write(tmp_path, "slow clock", out)
    rep = replay_log(log)
    assert rep["rate_hz"] == 100.0 and rep["rate_source"] == "Sync.SimTime"
    assert rep["passed"] is True, rep["reasons"]


def test_free_running_clock_log_on_lockstep_log_is_exact():
    """--clock log on a lock-step log: each cycle at its BrakeCmd's time on the RCU's
    period grid, with the inputs up to the Sync it echoes: bit for bit."""
    rep = replay_log(REF, clock="log")
    assert rep["passed"] is True and rep["identical_payloads"] is True, rep["reasons"]


def test_free_running_clock_log_aligns_inputs_by_sync_echo(tmp_path):
    """A `hil --clock real` log (threads on the virtual bus): the replay feeds each
    cycle exactly the Syncs the logged cycle had seen (SyncEcho identical everywhere);
    what it cannot promise (timing-born faults) is reported, not hidden."""
    log = tmp_path / "hil_real.log"
    assert main(["hil", "--interface", "virtual", "--clock", "real", "--duration", "1.5", "--law", "threshold",
                 "--log", str(log), "--json"]) == 0
    rep = replay_log(log, clock="log")
    assert rep["signals"]["BrakeCmd.SyncEcho"]["n_diff"] == 0
    assert rep["frames"]["BrakeCmd"]["compared"] > 100
    assert rep["passed"] == (not rep["reasons"])
