"""Keys on the command line: trike keygen, --key on the commands, nothing secret in any output."""
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from tools.cli import main

ROOT = Path(__file__).resolve().parents[2]
TEST_KEY = ROOT / "tests" / "data" / "secoc_TEST_KEY_not_secret.key"


def trike(*argv, env=None, cwd=ROOT):
    e = dict(os.environ if env is None else env)
    return subprocess.run([sys.executable, "-m", "tools.cli", *argv], capture_output=True, text=True, env=e, cwd=cwd,
                          timeout=600)


def test_keygen_writes_a_0600_key_and_never_overwrites(tmp_path, capsys):
    p = tmp_path / "k.key"
    assert main(["keygen", str(p)]) == 0
    assert stat.S_IMODE(p.stat().st_mode) == 0o600 and len(p.read_text().strip()) == 32
    first = p.read_text()
    err = capsys.readouterr().err
    assert first.strip() not in err                          # the key is never printed
    assert main(["keygen", str(p)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert p.read_text() == first
    assert main(["keygen", str(tmp_path / "missing" / "k")]) == 2


@pytest.mark.parametrize("cmd", ["controller", "plant", "replay"])
def test_nodes_without_a_key_stop_at_start_up_with_one_line(cmd, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "TRIKE_SECOC_KEY"}
    argv = {"controller": ["controller", "--duration", "0.1"], "plant": ["plant", "--duration", "0.1"],
            "replay": ["replay", str(ROOT / "tests/data/ref_dlc_paper.log")]}[cmd]
    r = trike(*argv, env=env)
    assert r.returncode == 2 and "no SecOC key" in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = trike(*argv, "--key", str(tmp_path / "nope.key"), env=env)
    assert r.returncode == 2 and "not found" in r.stderr and "Traceback" not in r.stderr



@pytest.mark.parametrize("argv", [["timing", "--processes", "--duration", "1"],
                                  ["hil", "--interface", "udp_multicast", "--duration", "0.1"],
                                  ["controller", "--duration", "0.1"], ["plant", "--duration", "0.1"]])
def test_a_missing_key_is_one_line_naming_the_command_once(argv):
    env = {k: v for k, v in os.environ.items() if k != "TRIKE_SECOC_KEY"}
    r = trike(*argv, env=env)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "no SecOC key" in lines[0], r.stderr
    assert lines[0].startswith(f"trike {argv[0]}: error: ") and lines[0].count(f"trike {argv[0]}") == 1, lines[0]

def test_a_sim_with_a_key_is_reproducible_and_shows_no_key_material(tmp_path):
    key_hex = TEST_KEY.read_text().strip().lower()
    env = {k: v for k, v in os.environ.items() if k != "TRIKE_SECOC_KEY"}
    logs = []
    for i in range(2):
        log = tmp_path / f"run{i}.log"
        r = trike("sim", "--duration", "0.5", "--key", str(TEST_KEY), "--json", "--log", str(log), env=env)
        assert r.returncode == 0, r.stderr
        text = (r.stdout + r.stderr + log.read_text()).lower()
        assert key_hex not in text and key_hex not in text.replace(" ", "")
        logs.append(log.read_bytes())
    assert logs[0] == logs[1]                                # same key: same frames, bit for bit
    r = trike("sim", "--duration", "0.3", "--json", env=env)   # no key: a random one, said so
    assert r.returncode == 0 and "random key for this run" in r.stderr
    for cmd in ("sim", "controller", "plant", "faults", "replay", "hil", "timing", "demo", "analyze"):
        h = trike(cmd, "--help", env=env)
        assert "--key" in h.stdout and key_hex not in h.stdout.lower(), cmd


def test_analyze_verifies_the_reference_log_with_the_test_key_only(tmp_path):
    import json
    r = trike("analyze", str(ROOT / "tests/data/ref_dlc_paper.log"), "--key", str(TEST_KEY), "--json")
    a = json.loads(r.stdout)["auth_errors"]
    assert a["checked"] and a["verified"] == 401 and a["mac"] == a["freshness"] == 0
    other = tmp_path / "other.key"
    assert main(["keygen", str(other)]) == 0
    a = json.loads(trike("analyze", str(ROOT / "tests/data/ref_dlc_paper.log"), "--key", str(other),
                         "--json").stdout)["auth_errors"]
    assert a["verified"] == 0 and a["syncs"]["mac"] == 41          # a wrong key: nothing authenticates
    a = json.loads(trike("analyze", str(ROOT / "tests/data/ref_dlc_paper.log"), "--json").stdout)["auth_errors"]
    assert a["checked"] is False and "not verified" in a["reason"]


def test_analyze_names_the_lines_of_a_forged_and_a_replayed_command(tmp_path):
    import json
    lines = (ROOT / "tests/data/ref_dlc_paper.log").read_text().splitlines()
    cmd = [i for i, ln in enumerate(lines) if " 0A0#" in ln]
    forged = lines[cmd[50]].split("#")
    lines[cmd[50]] = forged[0] + "#" + ("FF" + forged[1][2:])       # pressure byte changed, MAC as sent
    lines.insert(cmd[60] + 1, lines[cmd[60]])                        # a replay right after the original
    log = tmp_path / "attacked.log"
    log.write_text("\n".join(lines) + "\n")
    a = json.loads(trike("analyze", str(log), "--key", str(TEST_KEY), "--json").stdout)["auth_errors"]
    assert (a["mac"], a["freshness"], a["verified"]) == (1, 1, 400)
    assert [e["line"] for e in a["first"]] == [cmd[50] + 1, cmd[60] + 2]
