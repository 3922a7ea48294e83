"""Project-wide pytest machinery: where tests marked ``vcan`` run.

``@pytest.mark.vcan`` tests need a SocketCAN ``vcan0``.  For each session:

* vcan0 exists or can be created here (or we are already inside the vcan
  VM, ``TRIKE_IN_VCAN_VM=1``)  -> the tests run directly;
* else, if the trike vcan VM can work here (QEMU installed, or
  installable as root) -> every collected vcan test is replaced by a proxy;
  the first proxy to run boots ONE VM (``tools.bench.vcan_vm.run_in_vm``) that runs
  all of them with pytest, and each proxy reports its test's outcome from
  the VM (pass / fail with the VM's traceback / skip / xfail);
* else -> skipped with the reason, or failed if ``REQUIRE_VCAN=1``.

``pytest -m "not vcan"`` deselects them before this runs: no VM is booted.
Knobs: ``TRIKE_VCAN_VM=0`` (never use the VM), ``TRIKE_VCAN_VM_TIMEOUT``
(seconds for the whole VM batch, default 1800).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tools.bench import vcan_vm

RESULTS_ENV = "TRIKE_VCAN_VM_RESULTS"
# The only SecOC key in the repository, for tests and the reference log: not a secret.
# Every node a test starts (in process or as a subprocess) finds it through the environment.
TEST_KEY = Path(__file__).resolve().parent / "data" / "secoc_TEST_KEY_not_secret.key"
os.environ["TRIKE_SECOC_KEY"] = str(TEST_KEY)
IN_VM = os.environ.get("TRIKE_IN_VCAN_VM") == "1"


def _require_vcan() -> bool:
    return os.environ.get("REQUIRE_VCAN", "") not in ("", "0")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "vcan: needs a SocketCAN vcan0 (runs directly or inside the trike vcan-vm)")
    # the compiled contracts of the suite's DBCs (dbc.compiled) in a temporary directory, not the user's cache
    os.environ.setdefault("TRIKE_CACHE_DIR", tempfile.mkdtemp(prefix="trike-test-contracts-"))
    if IN_VM and not os.environ.get("HYPOTHESIS_PROFILE"):
        # Emulated CPU, 20-40x slower: Hypothesis' 200 ms deadline would be noise.
        try:
            from hypothesis import settings
        except ImportError:
            pass
        else:
            settings.register_profile("trike-vcan-vm", deadline=None)
            settings.load_profile("trike-vcan-vm")
    if IN_VM and os.environ.get(RESULTS_ENV):
        config.pluginmanager.register(_ResultRecorder(Path(os.environ[RESULTS_ENV])),
                                      "trike-vcan-vm-results")


# --------------------------------------------------------------------------
# Inside the VM: record every test's outcome for the host session.
# --------------------------------------------------------------------------

class _ResultRecorder:
    def __init__(self, path: Path):
        self.path = path
        self.results: dict[str, dict] = {}
        self.collect_errors: list[str] = []

    def pytest_collectreport(self, report: pytest.CollectReport) -> None:
        if report.failed:
            self.collect_errors.append(f"{report.nodeid}: {report.longreprtext}")

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        r = self.results.setdefault(report.nodeid, {"outcome": "passed", "text": "", "reason": "",
                                                    "when": "call"})
        if report.failed:
            sections = "".join(f"\n--- {name} ---\n{body}" for name, body in report.sections)
            if r["outcome"] != "failed":
                r["when"] = report.when
            r["outcome"] = "failed"
            r["text"] += (f"[error in {report.when}]\n" if report.when != "call" else "") \
                + report.longreprtext + sections
        elif report.skipped and r["outcome"] == "passed":
            if hasattr(report, "wasxfail"):
                r["outcome"], r["reason"] = "xfailed", report.wasxfail
            else:
                lr = report.longrepr
                r["outcome"] = "skipped"
                reason = lr[2] if isinstance(lr, tuple) and len(lr) == 3 else str(lr)
                r["reason"] = reason.removeprefix("Skipped: ")
        r["duration"] = r.get("duration", 0.0) + report.duration

    def pytest_sessionfinish(self, session: pytest.Session, exitstatus: int) -> None:
        self.path.write_text(json.dumps({"results": self.results,
                                         "collect_errors": self.collect_errors,
                                         "exitstatus": int(exitstatus)}))


# --------------------------------------------------------------------------
# On the host: decide where the vcan tests run.
# --------------------------------------------------------------------------

class VcanVMFailure(Exception):
    """A test failed inside the VM (carries the VM's failure text)."""


class _VMBatch:
    """All collected vcan tests of this session, run in one VM boot, lazily."""

    def __init__(self, config: pytest.Config, nodeids: list[str]):
        self.config = config
        self.nodeids = nodeids
        self.ran = False
        self.results: dict[str, dict] = {}
        self.collect_errors: list[str] = []
        self.setup_error: str | None = None   # VM could not be set up
        self.vm_error: str | None = None      # VM did not boot / timed out
        self.exit_status: int | None = None
        self.output = ""
        self.seconds = 0.0

    def _say(self, line: str) -> None:
        tr = self.config.pluginmanager.getplugin("terminalreporter")
        capman = self.config.pluginmanager.getplugin("capturemanager")
        if tr is None:
            print(line, file=sys.stderr)
            return
        if capman is not None:
            with capman.global_and_fixture_disabled():
                tr.write_line(line)
        else:
            tr.write_line(line)

    def run(self) -> None:
        if self.ran:
            return
        self.ran = True
        t0 = time.monotonic()
        self._say(f"\nvcan: this kernel has no vcan0; running {len(self.nodeids)} vcan test(s) "
                  f"in one trike vcan VM boot (slow: software emulation)...")
        try:
            vcan_vm.ensure_vm_assets(progress=lambda s: self._say("  " + s))
        except vcan_vm.VcanVMError as e:
            self.setup_error = str(e)
            return
        tmp = Path(tempfile.mkdtemp(prefix="trike-vcan-results-"))
        results = tmp / "results.json"
        root = Path(self.config.rootpath)
        # -v: if the batch times out, the output tail shows which test hung
        argv = [sys.executable, "-m", "pytest", "-m", "vcan", "-p", "no:cacheprovider", "-v",
                "--rootdir", str(root), f"--import-mode={self.config.option.importmode}"]
        if self.config.inipath:
            argv += ["-c", str(self.config.inipath)]
        argv += self.nodeids
        timeout = float(os.environ.get("TRIKE_VCAN_VM_TIMEOUT", "1800"))
        out = io.BytesIO()
        live = _LinePrefixer(self._say, "  [vcan-vm] ") if self.config.option.verbose > 0 else None
        sink = _Tee(out, live)
        try:
            self.exit_status = vcan_vm.run_in_vm(
                argv, timeout=timeout, cwd=root, stdout=sink, stderr=sink,
                progress=lambda s: self._say("  " + s), extra_env={RESULTS_ENV: str(results)})
        except vcan_vm.VcanVMError as e:
            self.vm_error = str(e)
        finally:
            self.output = out.getvalue().decode("utf-8", "replace")
            self.seconds = time.monotonic() - t0
        try:
            data = json.loads(results.read_text())
            self.results = data.get("results", {})
            self.collect_errors = data.get("collect_errors", [])
        except (OSError, ValueError):
            pass
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        self._say(f"vcan: VM batch finished in {self.seconds:.1f} s "
                  f"(VM pytest exit status {self.exit_status})")

    def outcome(self, nodeid: str) -> tuple[str, str, str]:
        """(outcome, text, phase) for one test: outcome is passed/failed/skipped/xfailed,
        phase the one (setup/call/teardown) that failed in the VM."""
        self.run()
        if self.setup_error is not None:
            msg = f"vcan VM could not be set up: {self.setup_error}"
            return ("failed" if _require_vcan() else "skipped"), msg, "call"
        r = self.results.get(nodeid)
        if r is not None:
            text = r["text"] if r["outcome"] == "failed" else r["reason"]
            return r["outcome"], text, r.get("when", "call")
        why = []
        if self.vm_error:
            why.append(f"vcan VM run failed: {self.vm_error}")
            if self.vm_error.startswith("the command did not finish"):
                why[-1] += " (the batch limit is TRIKE_VCAN_VM_TIMEOUT, default 1800 s)"
        why.append(f"the vcan VM did not report a result for {nodeid} "
                   f"(VM pytest exit status: {self.exit_status})")
        why += self.collect_errors
        if self.output:
            why.append("--- VM pytest output (last 60 lines) ---\n"
                       + "\n".join(self.output.splitlines()[-60:]))
        return "failed", "\n".join(why), "call"


class _Tee(io.RawIOBase):
    def __init__(self, *outs):
        self.outs = [o for o in outs if o is not None]

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        for o in self.outs:
            o.write(b)
        return len(b)


class _LinePrefixer(io.RawIOBase):
    def __init__(self, say, prefix: str):
        self.say, self.prefix, self.buf = say, prefix, b""

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        self.buf += bytes(b)
        *lines, self.buf = self.buf.split(b"\n")
        for line in lines:
            self.say(self.prefix + line.decode("utf-8", "replace"))
        return len(b)


class VcanProxyItem(pytest.Item):
    """Stands in, on the host, for a vcan test that runs in the VM (or cannot run)."""

    def __init__(self, *, original: pytest.Item, batch: _VMBatch | None, unavailable: str = "",
                 **kw):
        super().__init__(**kw)
        self.original = original
        self.batch = batch
        self.unavailable = unavailable
        self.own_markers = list(original.own_markers)
        self.keywords.update(original.keywords)
        self.user_properties = original.user_properties

    def reportinfo(self):
        return self.original.reportinfo()

    def _outcome(self) -> tuple[str, str, str]:
        if self.batch is None:
            if _require_vcan():
                return "failed", f"REQUIRE_VCAN=1 but {self.unavailable}", "call"
            return "skipped", self.unavailable, "call"
        return self.batch.outcome(self.nodeid)

    def _report(self, phase: str) -> None:
        outcome, text, when = self._outcome()
        if outcome == "failed":
            if when == phase:
                raise VcanVMFailure(text)
        elif phase == "setup" and outcome == "skipped":
            _skip_at_item(text if self.batch is None else f"(in the vcan VM) {text}")
        elif phase == "call" and outcome == "xfailed":
            pytest.xfail(f"(in the vcan VM) {text}")

    # The VM's result is replayed in the phase it happened in, so a fixture
    # error in the VM is an ERROR here too, a failing test a FAILED.
    def setup(self) -> None:
        self._report("setup")

    def runtest(self) -> None:
        self._report("call")

    def teardown(self) -> None:
        self._report("teardown")

    def repr_failure(self, excinfo, style=None):
        if isinstance(excinfo.value, VcanVMFailure):
            text = str(excinfo.value)
            errors = [ln[1:].strip() for ln in text.splitlines() if ln.startswith("E ")]
            head = errors[0] if errors else text.strip().splitlines()[0] if text.strip() else ""
            return f"[in the trike vcan VM] {head}\n{text}"
        return super().repr_failure(excinfo, style=style)

    def _repr_failure_py(self, excinfo, style=None):  # used for setup/teardown errors
        if isinstance(excinfo.value, VcanVMFailure):
            return self.repr_failure(excinfo)
        return super()._repr_failure_py(excinfo, style=style)


def _skip_at_item(reason: str) -> None:
    """pytest.skip, reported at the test's own location (not this file's)."""
    try:
        raise pytest.skip.Exception(reason, _use_item_location=True)
    except TypeError:  # older/newer pytest without that keyword
        pytest.skip(reason)


@pytest.fixture(scope="session")
def _vcan_host_setup():
    """Direct mode: make candump/cansend available if we can (root + apt)."""
    if not IN_VM:   # never silent: an apt-get install is announced on the terminal
        vcan_vm.ensure_can_utils(progress=lambda s: print(s, file=sys.__stderr__, flush=True))


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config,
                                  items: list[pytest.Item]) -> None:
    vcan_items = [it for it in items if it.get_closest_marker("vcan") is not None]
    if not vcan_items:
        return
    if IN_VM or vcan_vm.vcan_available():
        for it in vcan_items:
            names = getattr(it, "fixturenames", None)
            if names is not None and "_vcan_host_setup" not in names:
                names.append("_vcan_host_setup")
        return
    possible, why = vcan_vm.vm_possible()
    batch = _VMBatch(config, [it.nodeid for it in vcan_items]) if possible else None
    unavailable = "" if possible else f"no vcan0 on this kernel and no vcan VM: {why}"
    proxies = {}
    for it in vcan_items:
        proxies[id(it)] = VcanProxyItem.from_parent(it.parent, name=it.name, original=it,
                                                    batch=batch, unavailable=unavailable)
    items[:] = [proxies.get(id(it), it) for it in items]
