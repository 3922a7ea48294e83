"""Every subcommand through a table of bad inputs (issue 10, "Done when").

Each row: the argv, the exit status it must give (2 = usage error, 1 = runtime failure)
and a piece of text that names the culprit. For every row: exactly that status, exactly
one line on stderr containing the culprit, no traceback, nothing on stdout, and no file
left behind in the output area. Rows run in-process through ``tools.cli.main`` (fast);
only what needs a real pipe runs as a subprocess.

To add rows for a new subcommand: append to ROWS. Placeholders: {missing} (no such
path), {empty} (an empty file), {binary} (random bytes), {dir} (a directory), {sock} (a
UNIX socket: unreadable as a file even for root), {under} (a path below a regular file),
{file} (an existing regular file), {ref} (the reference lock-step log), {out} (a fresh
path in the output area), {k80} (a calibration with the unstable gain k = +80), {gz} (a
truncated .gz log), {blf} (a corrupt BLF), {csv60} (a steering profile beyond ±45 deg).
"""
from __future__ import annotations

import gzip
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tools.cli import SUBCOMMANDS, main

REF = Path(__file__).resolve().parents[1] / "data" / "ref_dlc_paper.log"

# (argv, exit status, culprit named on stderr)
ROWS: list[tuple[str, int, str]] = [
    # --- top level
    ("nope", 2, "nope"),
    # --- demo
    ("demo --out {file}", 2, "--out"),
    ("demo --out {under}/d", 2, "--out"),
    ("demo --speed nan --out {out}", 2, "speed"),
    ("demo --speed -3 --out {out}", 2, "speed"),
    ("demo --amplitude 90 --out {out}", 2, "amplitude"),
    ("demo --seed x", 2, "--seed"),
    # --- sim
    ("sim --speed nan", 2, "speed"),
    ("sim --speed 1e9", 2, "speed"),
    ("sim --amplitude 46", 2, "amplitude"),
    ("sim --duration 0", 2, "duration"),
    ("sim --duration -1", 2, "duration"),
    ("sim --duration nan", 2, "duration"),
    ("sim --rate 0", 2, "--rate"),
    ("sim --mu 5", 2, "road friction override: tire.mu = 5.0"),
    ("sim --mu nan", 2, "tire.mu = nan"),
    ("sim --maneuver nope", 2, "nope"),
    ("sim --maneuver csv:{missing}", 2, "missing"),
    ("sim --maneuver csv:{binary}", 2, "binary"),
    ("sim --maneuver csv:{empty}", 2, "empty"),
    ("sim --maneuver csv:{csv60}", 2, "45 deg"),
    ("sim --vehicle {missing}", 2, "missing"),
    ("sim --vehicle {binary}", 2, "binary"),
    ("sim --vehicle {empty}", 2, "empty"),
    ("sim --vehicle {dir}", 2, "adir"),
    ("sim --vehicle {sock}", 2, "sock"),
    ("sim --calibration {binary}", 2, "binary"),
    ("sim --calibration {dir}", 2, "adir"),
    ("sim --law nope", 2, "--law"),
    ("sim --duration 0.05 --log {dir}", 2, "--log"),
    ("sim --duration 0.05 --log {under}/x.log", 2, "--log"),
    ("sim --duration 0.05 --plot {dir}", 2, "--plot"),
    # --- plant
    ("plant --interface nope --duration 0.05", 2, "nope"),
    ("plant --vehicle {binary}", 2, "binary"),
    ("plant --mu 0", 2, "tire.mu = 0.0"),
    ("plant --maneuver nope", 2, "nope"),
    ("plant --clock lockstep --lockstep-timeout -1", 2, "--lockstep-timeout"),
    ("plant --rate x", 2, "--rate"),
    # --- controller
    ("controller --interface nope --duration 0.05", 2, "nope"),
    ("controller --calibration {dir}", 2, "adir"),
    ("controller --calibration {binary}", 2, "binary"),
    ("controller --rate 5000", 2, "--rate"),
    ("controller --duration nan", 2, "--duration"),
    ("controller --duration -1", 2, "--duration"),
    # --- hil
    ("hil --timeout -1", 2, "--timeout"),
    ("hil --timeout nan", 2, "--timeout"),
    ("hil --interface nope --duration 0.05", 2, "nope"),
    ("hil --duration 0.05 --log {dir}", 2, "--log"),
    ("hil --duration 0.05 --log {under}/x.log", 2, "--log"),
    ("hil --vehicle {missing}", 2, "missing"),
    # --- analyze
    ("analyze {missing}", 2, "missing"),
    ("analyze {dir}", 2, "adir"),
    ("analyze {ref} --bitrate 0", 2, "--bitrate"),
    ("analyze {ref} --bitrate -1", 2, "--bitrate"),
    ("analyze {ref} --bitrate nan", 2, "--bitrate"),
    ("analyze {ref} --format blf", 1, "ref_dlc_paper.log"),
    ("analyze {gz}", 1, "trunc.log.gz"),
    ("analyze {blf}", 1, "bad.blf"),
    ("analyze {ref} --out {file}", 2, "--out"),
    ("analyze {ref} --out {under}/figs", 2, "--out"),
    # --- replay
    ("replay {missing}", 2, "missing"),
    ("replay {dir}", 2, "adir"),
    ("replay {gz}", 1, "trunc.log.gz"),
    ("replay {blf}", 1, "bad.blf"),
    ("replay {ref} --tolerance Foo=1", 2, "Foo"),
    ("replay {ref} --tolerance nan", 2, "--tolerance"),
    ("replay {ref} --tolerance -1", 2, "--tolerance"),
    ("replay {ref} --tolerance RiControl=x", 2, "--tolerance"),
    ("replay {ref} --rate 0", 2, "--rate"),
    ("replay {ref} --rate nan", 2, "--rate"),
    ("replay {ref} --calibration {binary}", 2, "binary"),
    ("replay {ref} --min-cycles 0", 2, "--min-cycles"),
    # --- timing
    ("timing --maneuver nope --duration 0.2", 2, "nope"),
    ("timing --duration -1", 2, "--duration"),
    ("timing --duration nan", 2, "--duration"),
    ("timing --rate 0", 2, "--rate"),
    ("timing --duration 0.2 --plot {dir}", 2, "--plot"),
    # --- faults
    ("faults --vehicle {missing} --quick", 2, "missing"),
    ("faults --vehicle {binary} --quick", 2, "binary"),
    ("faults --calibration {dir} --quick", 2, "adir"),
    ("faults --quick --duration 0", 2, "--duration"),
    ("faults --quick --duration -1", 2, "--duration"),
    ("faults --quick --duration nan", 2, "--duration"),
    ("faults --fault nope", 2, "nope"),
    ("faults --rate 0", 2, "--rate"),
    # --- stability
    ("stability --speed nan", 2, "--speed"),
    ("stability --speed -1", 2, "--speed"),
    ("stability --k nan", 2, "--k"),
    ("stability --rate 0", 2, "--rate"),
    ("stability --calibration {binary}", 2, "binary"),
    ("stability --calibration {missing}", 2, "missing"),
    ("stability --plot {dir}", 2, "--plot"),
    ("sim --calibration {k80}", 2, "control.paper.k"),
    ("faults --calibration {k80} --quick", 2, "control.paper.k"),
    # --- sweep (spec checks happen before any Dask cluster starts)
    ("sweep {missing} --out {out}", 2, "missing"),
    ("sweep {binary} --out {out}", 2, "binary"),
    ("sweep --speeds nan --out {out}", 2, "speed"),
    ("sweep --maneuvers nope --out {out}", 2, "nope"),
    ("sweep --vehicles {binary} --amplitudes 3 --out {out}", 2, "binary"),
    ("sweep --out {file}", 2, "--out"),
    ("sweep --out {under}/s", 2, "--out"),
    # --- monitor
    ("monitor {missing} --snapshot", 2, "missing"),
    ("monitor {dir} --snapshot", 2, "adir"),
    ("monitor {gz} --snapshot", 1, "trunc.log.gz"),
    ("monitor {ref} --snapshot --speed -1", 2, "speed"),
    ("monitor {ref} --snapshot --speed nan", 2, "speed"),
    ("monitor --interface nope --snapshot --duration 0.1", 2, "nope"),
    ("monitor {ref} --snapshot --dbc {binary}", 2, "binary"),
    # --- vcan-vm (never boots a VM on these)
    ("vcan-vm", 2, "command"),
    ("vcan-vm --timeout -1 -- true", 2, "--timeout"),
    # --- SecOC keys: keygen never overwrites; --key on every command that runs the RCU or the brake unit
    ("keygen {file}", 2, "already exists"),
    ("keygen {dir}", 2, "already exists"),
    ("keygen {under}/k.key", 2, "does not exist"),
    ("sim --duration 0.05 --key {missing}", 2, "not found"),
    ("sim --duration 0.05 --key {binary}", 2, "128-bit"),
    ("sim --duration 0.05 --key {dir}", 2, "directory"),
    ("sim --duration 0.05 --key {sock}", 2, "sock"),
    ("demo --key {empty} --out {out}", 2, "128-bit"),
    ("controller --key {missing} --duration 0.05", 2, "not found"),
    ("plant --key {binary} --duration 0.05", 2, "128-bit"),
    ("plant --trip 70000 --duration 0.05", 2, "--trip"),
    ("hil --key {missing} --duration 0.05", 2, "not found"),
    ("timing --key {empty} --duration 0.2", 2, "128-bit"),
    ("faults --key {dir} --quick", 2, "directory"),
    ("replay {ref} --key {binary}", 2, "128-bit"),
    ("analyze {ref} --key {missing}", 2, "not found"),
]


@pytest.fixture(scope="module")
def area(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("bad-inputs")
    (d / "empty.txt").write_bytes(b"")
    (d / "binary.bin").write_bytes(bytes(range(256)) * 40 + os.urandom(4096))
    (d / "adir").mkdir()
    (d / "afile").write_text("x\n")
    (d / "steer60.csv").write_text("t,delta_deg\n0,0\n1,60\n2,0\n")
    (d / "trunc.log.gz").write_bytes(gzip.compress(REF.read_bytes())[:20000])
    (d / "bad.blf").write_bytes(bytes(range(256)) * 8)       # no LOGG signature
    (d / "k80.toml").write_text('base = "paper_table1.toml"\n[control.paper]\nk = 80.0\n')
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(d / "sock"))
    yield {"missing": str(d / "missing.toml"), "empty": str(d / "empty.txt"), "binary": str(d / "binary.bin"),
           "dir": str(d / "adir"), "sock": str(d / "sock"), "under": str(d / "afile"), "file": str(d / "afile"),
           "ref": str(REF), "out": str(d / "fresh-out"), "k80": str(d / "k80.toml"),
           "gz": str(d / "trunc.log.gz"), "csv60": str(d / "steer60.csv"), "blf": str(d / "bad.blf"), "root": str(d)}
    sock.close()


def _listing(root: str) -> set[str]:
    return {str(p.relative_to(root)) for p in Path(root).rglob("*")}


@pytest.mark.parametrize("row,code,culprit", ROWS, ids=[r[0] for r in ROWS])
def test_bad_input_is_one_clear_line(row, code, culprit, area, capsys, monkeypatch):
    monkeypatch.chdir(area["root"])            # anything written by mistake lands in the area
    before = _listing(area["root"])
    argv = [a.format(**area) for a in row.split()]
    try:
        rc = main(argv)
    except SystemExit as e:                    # argparse usage errors
        rc = e.code
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert rc == code, (rc, cap.err[-2000:])
    assert "Traceback" not in cap.err
    assert len(lines) == 1, cap.err[-2000:]
    assert culprit in lines[0], lines[0]
    assert cap.out == "", cap.out[-500:]
    assert _listing(area["root"]) == before, "partial output left behind"


# The same checks for a user without a SecOC key (the default on a fresh clone): the
# commands that then run with a random key say so only once they have succeeded, so a bad
# input is still one line.
NO_KEY_ROWS = [
    ("sim --vehicle {binary}", 2, "binary"),
    ("sim --duration 0.05 --log {dir}", 2, "--log"),
    ("sim --maneuver csv:{csv60}", 2, "45 deg"),
    ("demo --out {file}", 2, "--out"),
    ("hil --vehicle {missing}", 2, "missing"),
    ("timing --duration 0.2 --plot {dir}", 2, "--plot"),
    ("faults --vehicle {binary} --quick", 2, "binary"),
]


@pytest.mark.parametrize("row,code,culprit", NO_KEY_ROWS, ids=[r[0] for r in NO_KEY_ROWS])
def test_bad_input_without_a_key_is_still_one_line(row, code, culprit, area, capsys, monkeypatch):
    monkeypatch.delenv("TRIKE_SECOC_KEY", raising=False)
    test_bad_input_is_one_clear_line(row, code, culprit, area, capsys, monkeypatch)


def test_the_random_key_notice_comes_once_after_a_successful_run(area, capsys, monkeypatch):
    monkeypatch.delenv("TRIKE_SECOC_KEY", raising=False)
    monkeypatch.chdir(area["root"])
    assert main(["sim", "--duration", "0.05", "--json"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "random key for this run" in err[0], err
    assert main(["sim", "--duration", "0.05", "--json", "--key", str(REF.with_name("secoc_TEST_KEY_not_secret.key"))]) == 0
    assert capsys.readouterr().err == ""


def test_every_subcommand_has_rows():
    covered = {r[0].split()[0] for r in ROWS}
    assert set(SUBCOMMANDS) <= covered, set(SUBCOMMANDS) - covered


def test_closed_pipe_exits_quietly():
    """`trike ... | head -1`: no BrokenPipeError traceback, no message, exit 141 (128 +
    SIGPIPE). ~1100 table rows (> 150 kB) so the writer really meets the closed pipe."""
    speeds = " ".join(f"{3 + 0.02 * i:.2f}" for i in range(1100))
    cmd = f"{sys.executable} -m tools.cli stability --speed {speeds} | head -1"
    r = subprocess.run(["bash", "-c", f"set -o pipefail; {cmd}"], capture_output=True, text=True, timeout=600,
                       cwd=Path(__file__).resolve().parents[2])
    assert r.stdout.count("\n") == 1 and r.stderr == "" and r.returncode == 141, (r.returncode, r.stderr)


def test_atomic_output_leaves_nothing_on_failure_and_the_whole_file_on_success(tmp_path):
    from tools.cli_args import atomic_output
    target = tmp_path / "sub" / "run.log"
    with pytest.raises(RuntimeError):
        with atomic_output(target) as tmp:
            tmp.write_text("half a log")
            raise RuntimeError("the run died")
    assert not target.exists() and list(target.parent.iterdir()) == []
    with atomic_output(target) as tmp:
        assert tmp.name.endswith(".log") and tmp.parent == target.parent   # same suffix: same writer
        tmp.write_text("a whole log\n")
    assert target.read_text() == "a whole log\n" and [p.name for p in target.parent.iterdir()] == ["run.log"]
