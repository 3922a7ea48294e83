"""A real cluster: `dask scheduler` and two `dask worker` processes on localhost, and
`trike sweep --scheduler` as a separate process. A worker is killed mid-sweep, the
client is interrupted (Ctrl-C) and later killed outright; `--resume` then completes
the sweep with every case exactly once."""
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

BIN = Path(sys.executable).parent
GRID = ["--maneuvers", "dlc,step-steer", "--speeds", "10,13.9", "--amplitudes", "2.5,3.0,3.5",
        "--laws", "off,threshold", "--duration", "1.5"]
N_CASES = 2 * 2 * 3 * 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _default_sigint() -> None:
    # a command started in the background of a non-interactive shell (`make test &`, a CI
    # runner's `... &`) inherits SIGINT ignored, and a Python started so never installs its
    # KeyboardInterrupt handler: the test's Ctrl-C would be lost. The user at a terminal has it.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _spawn(args, **kw) -> subprocess.Popen:
    return subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, preexec_fn=_default_sigint, **kw)


def _wait_for(cond, timeout: float, what: str) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def _parts(out: Path) -> int:
    return len(list((out / "parts").glob("*.parquet"))) if (out / "parts").is_dir() else 0


def _kill(p: subprocess.Popen, sig=signal.SIGKILL) -> None:
    if p.poll() is None:
        os.killpg(p.pid, sig)
    p.communicate(timeout=60)


@pytest.fixture
def cluster():
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    sched = _spawn([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                    "--no-dashboard"])
    workers = [_spawn([str(BIN / "dask"), "worker", address, "--nthreads", "1", "--no-nanny",
                       "--no-dashboard", "--name", f"w{i}"]) for i in range(2)]
    from distributed import Client
    try:
        _wait_for(lambda: _n_workers(address, Client) == 2, 90, "two workers")
        yield address, workers
    finally:
        for p in workers + [sched]:
            _kill(p, signal.SIGTERM)


def _n_workers(address, Client) -> int:
    try:
        with Client(address, timeout=5) as c:
            return len(c.scheduler_info()["workers"])
    except OSError:
        return 0


def _sweep(address, out, *extra) -> list[str]:
    return [sys.executable, "-m", "tools.cli", "sweep", *GRID, "--scheduler", address, "--out", str(out), *extra]


def test_kill_worker_interrupt_and_kill_client_then_resume(cluster, tmp_path):
    address, workers = cluster
    out = tmp_path / "out"
    first = _spawn(_sweep(address, out))
    _wait_for(lambda: _parts(out) >= 2, 120, "the first finished cases")
    _kill(workers[0])                                   # a worker dies mid-sweep
    n_before = _parts(out)
    _wait_for(lambda: _parts(out) >= n_before + 2, 120, "cases after the worker died")
    os.killpg(first.pid, signal.SIGINT)                 # Ctrl-C
    _, err = first.communicate(timeout=60)
    assert first.returncode == 130, err.decode()
    assert "--resume" in err.decode()
    after_ctrl_c = _parts(out)
    assert 4 <= after_ctrl_c < N_CASES

    second = _spawn(_sweep(address, out, "--resume"))
    _wait_for(lambda: _parts(out) >= after_ctrl_c + 1, 120, "a resumed case")
    _kill(second)                                       # the client is killed outright
    after_kill = _parts(out)

    third = subprocess.run(_sweep(address, out, "--resume", "--json", "--quiet"), capture_output=True,
                           timeout=300, stdin=subprocess.DEVNULL)
    assert third.returncode == 0, third.stderr.decode()
    res = json.loads(third.stdout)
    assert res["cases"] == N_CASES and res["complete"] and res["errors"] == []
    assert res["cases_reused"] >= after_kill            # nothing finished before was run again
    assert res["cluster"].startswith(f"scheduler {address}")
    table = pq.read_table(out / "results.parquet")
    keys = table.column("case_key").to_pylist()
    assert len(keys) == len(set(keys)) == N_CASES       # every case exactly once
    assert _parts(out) == N_CASES
    assert set(table.column("status").to_pylist()) == {"ok"}
