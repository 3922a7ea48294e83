"""A real cluster: `dask scheduler` and two `dask worker` processes on localhost, and
`trike sweep --scheduler` as a separate process. The client is interrupted (Ctrl-C), then
killed outright, and in the last `--resume` a worker is killed mid-sweep; that run
completes the sweep with every case exactly once."""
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
# big enough that the sweep cannot finish between two of the test's steps on a fast idle machine
# (24 cases once finished in a 2 s burst of results, before the test's Ctrl-C: the workers start
# on submission, the client writes its first part seconds later)
GRID = ["--maneuvers", "dlc,step-steer", "--speeds", "8,10,12,13.9", "--amplitudes", "2.5,2.75,3.0,3.25,3.5,3.75",
        "--laws", "off,threshold", "--duration", "2.5"]
N_CASES = 2 * 4 * 6 * 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spawn(args, **kw) -> subprocess.Popen:
    return subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, **kw)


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
    os.killpg(first.pid, signal.SIGINT)                 # Ctrl-C
    _, err = first.communicate(timeout=60)
    assert first.returncode == 130, err.decode()
    assert "--resume" in err.decode()
    after_ctrl_c = _parts(out)
    assert 2 <= after_ctrl_c < N_CASES

    second = _spawn(_sweep(address, out, "--resume"))
    _wait_for(lambda: _parts(out) >= after_ctrl_c + 1, 120, "a resumed case")
    _kill(second)                                       # the client is killed outright
    after_kill = _parts(out)

    # a worker dies mid-sweep, last: after a worker's death the client may wait seconds for
    # its lost result and then take the rest in one burst, so no step may follow it
    third = _spawn(_sweep(address, out, "--resume", "--json", "--quiet"))
    _wait_for(lambda: _parts(out) >= after_kill + 1, 120, "a case of the third run")
    assert third.poll() is None, "the third run ended before a worker could die in it"
    _kill(workers[0])
    stdout, err = third.communicate(timeout=300)
    assert third.returncode == 0, err.decode()
    res = json.loads(stdout)
    assert res["cases"] == N_CASES and res["complete"] and res["errors"] == []
    assert res["cases_reused"] >= after_kill            # nothing finished before was run again
    assert res["cluster"].startswith(f"scheduler {address}")
    table = pq.read_table(out / "results.parquet")
    keys = table.column("case_key").to_pylist()
    assert len(keys) == len(set(keys)) == N_CASES       # every case exactly once
    assert _parts(out) == N_CASES
    assert set(table.column("status").to_pylist()) == {"ok"}
