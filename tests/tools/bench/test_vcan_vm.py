"""The vcan harness: ``tools.bench.vcan_vm`` and the ``vcan`` machinery in tests/conftest.py.

The ``vcan`` tests run wherever vcan0 works: directly on a kernel with
vcan, else inside the trike vcan VM (one boot for all of them).  The
others test the pure helpers on the host.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tools.bench import vcan_vm


def _need_tools(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        msg = f"missing {', '.join(missing)} (Debian package can-utils)"
        if os.environ.get("REQUIRE_VCAN", "") not in ("", "0"):
            pytest.fail(msg)
        pytest.skip(msg)


def _wait_for(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.05)


# --------------------------------------------------------------------------
# vcan tests (directly, or inside the VM)
# --------------------------------------------------------------------------

@pytest.mark.vcan
def test_vcan0_is_up():
    ip = shutil.which("ip") or "/sbin/ip"
    r = subprocess.run([ip, "-details", "link", "show", "vcan0"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    flags = r.stdout.split("<", 1)[1].split(">", 1)[0].split(",")
    assert "UP" in flags, r.stdout
    assert "link/can" in r.stdout and "vcan" in r.stdout, r.stdout
    assert vcan_vm.vcan_available(create=False)


@pytest.mark.vcan
def test_python_can_two_buses_exchange_frames():
    import can

    with can.Bus(interface="socketcan", channel="vcan0") as tx, \
            can.Bus(interface="socketcan", channel="vcan0") as rx:
        sent = [can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False),
                can.Message(arbitration_id=0x18FF50E5, data=bytes(range(8)), is_extended_id=True)]
        for m in sent:
            tx.send(m, timeout=5)
        for m in sent:
            got = rx.recv(timeout=30)
            assert got is not None, "no frame received on vcan0"
            assert got.arbitration_id == m.arbitration_id
            assert got.is_extended_id == m.is_extended_id
            assert bytes(got.data) == bytes(m.data)
            assert got.channel == "vcan0"
        assert tx.recv(timeout=0.2) is None  # no own echo by default


@pytest.mark.vcan
def test_candump_log_read_back_with_python_can(tmp_path: Path):
    import can

    _need_tools("candump", "cansend")
    log = tmp_path / "dump.log"
    with open(log, "wb") as f:
        dump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=f, stderr=subprocess.PIPE)
    try:
        # candump gives no "ready" signal: send probe frames until one is logged.
        with can.Bus(interface="socketcan", channel="vcan0") as bus:
            def probe_logged() -> bool:
                assert dump.poll() is None, dump.stderr.read().decode()
                bus.send(can.Message(arbitration_id=0x7FF, data=b"\xAA", is_extended_id=False))
                time.sleep(0.1)
                return b"7FF#AA" in log.read_bytes()
            _wait_for(probe_logged, 60, "candump to start logging")
        subprocess.run(["cansend", "vcan0", "123#DEADBEEF"], check=True, timeout=60)
        _wait_for(lambda: b"123#DEADBEEF" in log.read_bytes(), 60, "candump to log 123#DEADBEEF")
    finally:
        dump.send_signal(signal.SIGINT)
        try:
            dump.wait(30)
        except subprocess.TimeoutExpired:
            dump.kill()
            dump.wait()
    msgs = [m for m in can.io.CanutilsLogReader(str(log)) if m.arbitration_id == 0x123]
    assert len(msgs) == 1, log.read_text()
    m = msgs[0]
    assert bytes(m.data) == bytes.fromhex("DEADBEEF")
    assert not m.is_extended_id and m.dlc == 4
    assert m.channel == "vcan0"
    assert m.timestamp > 1e9  # candump -L logs absolute time


# --------------------------------------------------------------------------
# Host-side unit tests of the pure helpers
# --------------------------------------------------------------------------

def test_init_script_loads_modules_in_order_and_switches_root():
    order = ["virtio_ring", "virtio", "9pnet", "9p", "can", "vcan"]
    s = vcan_vm.build_init_script(order)
    assert s.startswith("#!/bin/sh\n")
    assert "for m in virtio_ring virtio 9pnet 9p can vcan; do" in s
    assert "insmod /modules/$m.ko" in s
    assert "mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000" in s
    assert "hostroot /mnt" in s and "trikejob" in s
    for d in ("/proc", "/sys", "/dev"):
        assert f"mount --move {d} /mnt{d}" in s
    assert 'exec switch_root /mnt /bin/sh "$job/stage2.sh"' in s
    # every failure path powers off instead of hanging
    assert "echo o > /proc/sysrq-trigger" in s


def _command_line(script: str) -> str:
    return next(line for line in script.splitlines() if line.startswith("( cd "))


def test_stage2_runs_command_with_exact_argv_cwd_and_env(tmp_path: Path):
    argv = [sys.executable, "-c",
            "import json, os, sys; print(json.dumps([sys.argv[1:], os.getcwd(), dict(os.environ)]))",
            "two words", "it's", "$HOME", "*", ""]
    env = {"PATH": os.environ["PATH"], "LANG": "C.UTF-8", "TRIKE_IN_VCAN_VM": "1", "ODD": "a 'b' $c"}
    script = vcan_vm.build_stage2_script(argv, tmp_path, env, tmp_path)
    assert "ip link add dev vcan0 type vcan && ip link set up vcan0" in script
    assert 'echo "$rc" > "$J/status.tmp" && mv "$J/status.tmp" "$J/status"' in script
    assert script.rstrip().splitlines()[-2:] == ["echo o > /proc/sysrq-trigger", "sleep 60"]
    # run just the command line of the script, as the VM's PID 1 would
    subprocess.run(["sh", "-c", _command_line(script)], env={"J": str(tmp_path)}, check=True)
    args, cwd, got_env = json.loads((tmp_path / "stdout").read_text())
    assert args == argv[3:]
    assert cwd == str(tmp_path)
    assert {k: v for k, v in got_env.items() if k not in ("PWD", "SHLVL", "_")} == env


def test_vm_environment_passes_what_matters(monkeypatch, tmp_path: Path):
    monkeypatch.setenv("VIRTUAL_ENV", "/some/venv")
    monkeypatch.setenv("REQUIRE_VCAN", "1")
    monkeypatch.setenv("TRIKE_SOMETHING", "x")
    monkeypatch.setenv("SECRET_TOKEN", "nope")
    env = vcan_vm.vm_environment({"EXTRA": "1"}, tmp_path)
    assert env["VIRTUAL_ENV"] == "/some/venv" and env["REQUIRE_VCAN"] == "1"
    assert env["TRIKE_SOMETHING"] == "x" and env["EXTRA"] == "1"
    assert env["TRIKE_IN_VCAN_VM"] == "1" and env["TMPDIR"] == str(tmp_path / "tmp")
    assert "SECRET_TOKEN" not in env
    assert "/usr/sbin" in env["PATH"].split(":")


def test_load_order_puts_dependencies_first_and_skips_builtins():
    deps = {"9p": ["9pnet", "netfs", "fscache"], "fscache": ["netfs"], "9pnet_virtio": ["9pnet", "virtio_ring"],
            "vcan": ["can_dev"], "can_raw": ["can"]}
    available = {"9p", "9pnet", "netfs", "fscache", "9pnet_virtio", "vcan", "can_dev", "can_raw", "can"}
    # virtio_ring: built in (not available as a module) -> skipped
    order = vcan_vm.load_order(["vcan", "9p", "9pnet_virtio", "can_raw", "virtio_ring"], deps, available)
    assert sorted(order) == sorted(available)
    for mod, needs in deps.items():
        for d in needs:
            if d in available:
                assert order.index(d) < order.index(mod), (d, mod, order)
    assert order[:2] == ["can_dev", "vcan"]  # otherwise the requested order is kept


def test_cpio_newc_roundtrip(tmp_path: Path):
    c = vcan_vm._Cpio()
    c.dir("bin")
    c.file("bin/busybox", b"\x7fELF" + b"x" * 1001, 0o755)
    c.symlink("bin/sh", "busybox")
    c.chardev("dev/console", 5, 1)
    c.file("init", b"#!/bin/sh\n", 0o755)
    data = c.finish()
    assert len(data) % 512 == 0
    entries = vcan_vm.read_cpio(data)
    assert list(entries) == ["bin", "bin/busybox", "bin/sh", "dev/console", "init"]
    assert entries["bin/busybox"] == (0o100755, b"\x7fELF" + b"x" * 1001)
    assert entries["bin/sh"] == (0o120777, b"busybox")
    if shutil.which("cpio"):
        (tmp_path / "a.cpio").write_bytes(data)
        r = subprocess.run(["cpio", "-t", "--quiet"], stdin=open(tmp_path / "a.cpio", "rb"),
                           capture_output=True, text=True, check=True)
        assert r.stdout.split() == list(entries)


def _fake_module(modinfo: bytes) -> bytes:
    """A minimal ELF64 relocatable with a .modinfo section."""
    shstr = b"\0.modinfo\0.shstrtab\0"
    body_off = 64
    mod_off, str_off = body_off, body_off + len(modinfo)
    shoff = (str_off + len(shstr) + 7) // 8 * 8
    hdr = (b"\x7fELF\x02\x01\x01" + b"\0" * 9
           + struct.pack("<HHIQQQIHHHHHH", 1, 62, 1, 0, 0, shoff, 0, 64, 0, 0, 64, 3, 2))
    sections = [struct.pack("<IIQQQQIIQQ", 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
                struct.pack("<IIQQQQIIQQ", 1, 1, 2, 0, mod_off, len(modinfo), 0, 0, 1, 0),
                struct.pack("<IIQQQQIIQQ", 10, 3, 0, 0, str_off, len(shstr), 0, 0, 1, 0)]
    blob = hdr + modinfo + shstr
    return blob + b"\0" * (shoff - len(blob)) + b"".join(sections)


def test_modinfo_reads_depends_from_elf():
    mod = _fake_module(b"license=GPL\0depends=can-dev,can\0name=vcan\0vermagic=6.1.0 SMP\0")
    info = vcan_vm.modinfo(mod)
    assert info["depends"] == "can-dev,can" and info["name"] == "vcan"
    assert vcan_vm.modinfo(_fake_module(b"depends=\0"))["depends"] == ""


def test_static_busybox_detection():
    assert not vcan_vm._elf_is_static(Path(sys.executable).resolve())  # dynamically linked
    bb = vcan_vm._find_static_busybox()
    if bb is not None:
        assert vcan_vm._elf_is_static(bb)


def _parse(argv):
    p = argparse.ArgumentParser(prog="trike vcan-vm")
    vcan_vm.add_arguments(p)
    return p, p.parse_args(argv)


def test_cli_arguments_and_help():
    p, a = _parse(["--timeout", "5", "--", "ls", "-l", "--timeout", "x"])
    assert a.timeout == 5.0 and not a.setup_only
    assert [x for x in a.cmd if x != "--"][:1] == ["ls"]
    assert a.cmd[-4:] == ["ls", "-l", "--timeout", "x"]
    _, a = _parse(["--setup-only"])
    assert a.setup_only and a.cmd == [] and a.timeout == vcan_vm.DEFAULT_TIMEOUT
    help_text = p.format_help()
    assert "trike vcan-vm -- ip -details link show vcan0" in help_text
    assert "--setup-only" in help_text and "--timeout" in help_text


def test_cli_without_command_is_a_usage_error(capsys):
    _, a = _parse([])
    assert vcan_vm.run(a) == 2
    assert "no command given" in capsys.readouterr().err


def test_vcan_available_is_false_for_a_missing_interface():
    assert vcan_vm.vcan_available("nosuchcan9", create=False) is False


# --------------------------------------------------------------------------
# The conftest machinery, with the VM faked by a host subprocess
# --------------------------------------------------------------------------

_FAKE_VM_PLUGIN = '''
import os, subprocess, sys
from pathlib import Path
from tools.bench import vcan_vm

calls = Path(os.environ["FAKE_VM_CALLS"])
vcan_vm.vcan_available = lambda *a, **k: False
vcan_vm.ensure_vm_assets = lambda progress=print: Path("/nonexistent")
if os.environ.get("FAKE_VM_POSSIBLE") == "1":
    vcan_vm.vm_possible = lambda: (True, "")
else:
    vcan_vm.vm_possible = lambda: (False, "faked: no qemu")

def fake_run_in_vm(argv, timeout, cwd, *, stdout=None, stderr=None, extra_env=None, **kw):
    with open(calls, "a") as f:
        f.write(repr(argv) + "\\n")
    env = dict(os.environ, TRIKE_IN_VCAN_VM="1", **(extra_env or {}))
    r = subprocess.run(argv, cwd=cwd, env=env, capture_output=True)
    stdout.write(r.stdout)
    stderr.write(r.stderr)
    return r.returncode

vcan_vm.run_in_vm = fake_run_in_vm
'''

_FAKE_TESTS = '''
import os
import pytest

@pytest.mark.vcan
def test_ok():
    assert os.environ["TRIKE_IN_VCAN_VM"] == "1"

@pytest.mark.vcan
def test_bad():
    assert 1 == 2, "boom in vm"

@pytest.mark.vcan
def test_skips():
    pytest.skip("not here")

@pytest.fixture
def broken():
    raise RuntimeError("fixture exploded")

@pytest.mark.vcan
def test_fixture_error(broken):
    pass

@pytest.mark.vcan
@pytest.mark.parametrize("x", ["a b", "c"])
def test_param(x):
    assert x

def test_host_only():
    assert os.environ.get("TRIKE_IN_VCAN_VM") != "1"
'''


def _run_fake_session(tmp_path: Path, *args: str, possible: bool = True, require: bool = False):
    import xml.etree.ElementTree as ET

    (tmp_path / "tests").mkdir(exist_ok=True)
    shutil.copy(Path(__file__).parents[2] / "conftest.py", tmp_path / "tests" / "conftest.py")
    (tmp_path / "tests" / "test_fake.py").write_text(_FAKE_TESTS)
    (tmp_path / "fakevm.py").write_text(_FAKE_VM_PLUGIN)
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    vcan: needs vcan0\n")
    calls = tmp_path / "calls.txt"
    env = {k: v for k, v in os.environ.items() if k not in ("TRIKE_IN_VCAN_VM", "REQUIRE_VCAN")}
    env.update(PYTHONPATH=str(tmp_path), FAKE_VM_CALLS=str(calls),
               FAKE_VM_POSSIBLE="1" if possible else "0", REQUIRE_VCAN="1" if require else "0")
    junit = tmp_path / "junit.xml"
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "fakevm", "-p", "no:cacheprovider",
                        "--junitxml", str(junit), *args], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    outcomes = {}
    for case in ET.parse(junit).iter("testcase"):
        kinds = [c.tag for c in case if c.tag in ("failure", "error", "skipped")]
        text = "".join((c.get("message") or "") + (c.text or "") for c in case)
        outcomes[case.get("name")] = (kinds[0] if kinds else "passed", text)
    n_calls = len(calls.read_text().splitlines()) if calls.exists() else 0
    return outcomes, n_calls, r.stdout + r.stderr


def test_conftest_runs_all_vcan_tests_in_one_vm_and_replays_outcomes(tmp_path: Path):
    outcomes, n_calls, out = _run_fake_session(tmp_path)
    assert n_calls == 1, out
    assert outcomes["test_ok"][0] == "passed", out
    assert outcomes["test_param[a b]"][0] == "passed" and outcomes["test_param[c]"][0] == "passed"
    assert outcomes["test_host_only"][0] == "passed"
    kind, text = outcomes["test_bad"]
    assert kind == "failure" and "boom in vm" in text and "trike vcan VM" in text
    kind, text = outcomes["test_fixture_error"]
    assert kind == "error" and "fixture exploded" in text
    kind, text = outcomes["test_skips"]
    assert kind == "skipped" and "not here" in text


def test_conftest_boots_no_vm_when_vcan_tests_are_deselected(tmp_path: Path):
    outcomes, n_calls, out = _run_fake_session(tmp_path, "-m", "not vcan")
    assert n_calls == 0, out
    assert list(outcomes) == ["test_host_only"]


def test_conftest_skips_or_fails_when_no_vm_is_possible(tmp_path: Path):
    outcomes, n_calls, out = _run_fake_session(tmp_path, possible=False)
    assert n_calls == 0
    assert outcomes["test_ok"][0] == "skipped" and "faked: no qemu" in outcomes["test_ok"][1], out
    assert outcomes["test_host_only"][0] == "passed"
    outcomes, n_calls, out = _run_fake_session(tmp_path, possible=False, require=True)
    assert outcomes["test_ok"][0] == "failure" and "REQUIRE_VCAN=1" in outcomes["test_ok"][1], out
    assert outcomes["test_host_only"][0] == "passed"


# --------------------------------------------------------------------------
# run_in_vm's supervision, with QEMU replaced by a shell script
# --------------------------------------------------------------------------

def _fake_qemu(monkeypatch, script: str) -> None:
    """Make run_in_vm start ``sh -c script`` (with $J = the job dir) instead of QEMU."""
    monkeypatch.setattr(vcan_vm, "ensure_vm_assets", lambda progress=print: Path("/nonexistent"))
    monkeypatch.setattr(vcan_vm, "_manifest", lambda assets: {"kernel_release": "fake"})
    monkeypatch.setattr(vcan_vm, "qemu_command",
                        lambda assets, job, *a: ["sh", "-c", f"J={job}; {script}"])


def _run_fake(argv=("true",), timeout=30.0):
    import io

    out, err, msgs = io.BytesIO(), io.BytesIO(), []
    rc = vcan_vm.run_in_vm(list(argv), timeout, Path.cwd(), stdout=out, stderr=err,
                           progress=msgs.append)
    return rc, out.getvalue(), err.getvalue(), msgs


def test_run_in_vm_returns_status_and_streams_output(monkeypatch):
    _fake_qemu(monkeypatch, 'echo "trike-vcan-vm: stage1"; echo "trike-vcan-vm: ready: vcan0 up"; '
                            'test -f "$J/stage2.sh" || exit 9; '
                            'echo out-text >> "$J/stdout"; echo err-text >> "$J/stderr"; '
                            'echo 3 > "$J/status"')
    rc, out, err, msgs = _run_fake()
    assert (rc, out, err) == (3, b"out-text\n", b"err-text\n")
    assert any("exit status 3" in m for m in msgs)


def test_run_in_vm_timeout_is_a_clear_error_not_a_hang(monkeypatch):
    _fake_qemu(monkeypatch, 'echo "trike-vcan-vm: stage1"; exec sleep 600')
    t0 = time.monotonic()
    with pytest.raises(vcan_vm.VcanVMError, match="did not finish within --timeout 2") as e:
        _run_fake(timeout=2)
    assert e.value.exit_code == vcan_vm.EXIT_TIMEOUT
    assert time.monotonic() - t0 < 20


def test_run_in_vm_without_status_reports_the_console(monkeypatch):
    _fake_qemu(monkeypatch, 'echo "Kernel panic - not syncing: fake"; exit 0')
    with pytest.raises(vcan_vm.VcanVMError, match="without reporting an exit status") as e:
        _run_fake()
    assert e.value.exit_code == vcan_vm.EXIT_VM_ERROR
    assert "Kernel panic - not syncing: fake" in str(e.value)


def test_run_in_vm_boot_failure_is_detected(monkeypatch):
    _fake_qemu(monkeypatch, "exec sleep 600")  # never reaches stage 1 (e.g. a KVM hang)
    monkeypatch.setattr(vcan_vm, "BOOT_TIMEOUT", 1.0)
    with pytest.raises(vcan_vm.VcanVMError, match="did not boot within 1 s") as e:
        _run_fake(timeout=60)
    assert e.value.exit_code == vcan_vm.EXIT_VM_ERROR
