"""Child processes that live and die together (the HIL bench's nodes).

Every child gets ``PR_SET_PDEATHSIG`` (Linux), so it is killed if the orchestrator
dies without cleaning up, and default signal dispositions: a shell starts ``cmd &``
with SIGINT and SIGQUIT ignored, a child would inherit that and never hear the polite
SIGINT that asks it to print its summary and stop. ``stop_all`` asks politely (SIGINT, then SIGTERM) and
then kills; ``watch`` reports the first child that exits unexpectedly, with its
exit code and the tail of its stderr. The children's stdout/stderr live in a work
directory of the group's own (``/tmp/trike-hil-*``), removed by ``close()`` (or the
``with`` block's end, or at the latest when the interpreter exits).
"""
from __future__ import annotations

import ctypes
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path


RESET_SIGNALS = (signal.SIGINT, signal.SIGQUIT, signal.SIGTERM, signal.SIGHUP)


def _child_setup() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.signal.restype = ctypes.c_void_p
        for sig in RESET_SIGNALS:
            libc.signal(int(sig), ctypes.c_void_p(0))   # SIG_DFL (works from any thread, unlike signal.signal)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen
    stdout_path: Path
    stderr_path: Path
    expected_exit: bool = False   # True once we asked it to stop, or it is allowed to finish

    def returncode(self) -> int | None:
        return self.proc.poll()

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace") if self.stdout_path.exists() else ""

    def stderr_tail(self, lines: int = 15) -> str:
        if not self.stderr_path.exists():
            return ""
        return "\n".join(self.stderr_path.read_text(errors="replace").splitlines()[-lines:])

    def describe_exit(self) -> str:
        rc = self.proc.returncode
        if rc is None:
            return f"{self.name} is still running"
        why = f"killed by signal {signal.Signals(-rc).name}" if rc < 0 else f"exited with status {rc}"
        tail = self.stderr_tail()
        return f"{self.name} {why}" + (f"; its last stderr lines:\n{tail}" if tail else "")


@dataclass
class ProcessGroup:
    """Start, watch and stop a set of named child processes."""

    workdir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="trike-hil-")))
    children: dict[str, Child] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # the work directory goes with the group: at close(), or when it is collected / the interpreter exits
        self._remove_workdir = weakref.finalize(self, shutil.rmtree, str(self.workdir), ignore_errors=True)

    def __enter__(self) -> "ProcessGroup":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self, grace: float = 5.0) -> None:
        """Stop every child and remove the work directory (read the children's output first)."""
        self.stop_all(grace)
        self._remove_workdir()

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Child:
        out = self.workdir / f"{name}.stdout"
        err = self.workdir / f"{name}.stderr"
        with open(out, "wb") as fo, open(err, "wb") as fe:
            proc = subprocess.Popen(argv, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL,
                                    env=env, preexec_fn=_child_setup if sys.platform == "linux" else None)
        child = Child(name, argv, proc, out, err)
        self.children[name] = child
        return child

    def unexpected_exit(self) -> Child | None:
        """The first child that has exited without being asked to, or None."""
        for c in self.children.values():
            if not c.expected_exit and c.returncode() is not None:
                return c
        return None

    def wait(self, name: str, timeout: float, poll: float = 0.05) -> Child | None:
        """Wait for ``name`` to exit; return another child that died meanwhile, if any."""
        end = time.monotonic() + timeout
        target = self.children[name]
        target.expected_exit = True
        while time.monotonic() < end:
            if target.returncode() is not None:
                return None
            bad = self.unexpected_exit()
            if bad is not None:
                return bad
            time.sleep(poll)
        raise TimeoutError(f"{name} did not finish within {timeout:.0f} s")

    def stop(self, name: str, grace: float = 5.0) -> int | None:
        c = self.children[name]
        c.expected_exit = True
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if c.returncode() is not None:
                break
            try:
                c.proc.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                c.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        return c.returncode()

    def stop_all(self, grace: float = 5.0) -> None:
        for name in reversed(list(self.children)):
            self.stop(name, grace)

    def alive(self) -> list[str]:
        return [n for n, c in self.children.items() if c.returncode() is None]


def python_module_argv(module: str, *args: str) -> list[str]:
    """argv that runs ``python -m module args`` with this interpreter."""
    return [sys.executable, "-m", module, *args]


def child_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.update(extra)
    return env


def rss_bytes(pid: int | str = "self") -> int | None:
    """Resident set size of ``pid`` from /proc (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        return None
    return None


def cpu_seconds(pid: int | str = "self") -> float | None:
    """User + system CPU time of ``pid`` so far, s, from /proc/<pid>/stat (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime, stime
    except (OSError, ValueError, IndexError):
        return None
