"""Benchmark: one sweep serial in one process against the same sweep on a LocalCluster.

    .venv/bin/python benchmarks/sweep.py [--workers 2] [--duration S] [--blocks 2] [--json]

Goal (issue 12): >= 200 cases; LocalCluster(2 workers) at least 1.7x faster than serial
on this 2-core machine.

The run: dlc and fishhook at 7 speeds (8-20 m/s) x 5 amplitudes x laws off, paper,
threshold = 210 closed-loop runs of the manoeuvres' default durations (the envelope's
kind of case), grouped as ``trike sweep`` groups them (the laws of one manoeuvre/speed/
amplitude in one task: 70 tasks). ``serial`` runs the same tasks (``run_group``) one
after the other in one process of their own (spawned, like a worker); ``cluster`` is ``trike sweep``'s engine (``run_sweep``) on
an embedded LocalCluster, every case written to a store as in a real sweep; the outputs
(figures, sweep.json) are timed apart (``cluster_outputs_s``), since the serial side makes none. The two alternate block by
block (``--blocks``, default 2: the speeds in two halves, ~105 cases each), the first side
swapped each block (A B B A), so a change in the machine's load during the run falls on
both alike. Each block ends with a barrier on the cluster side (its last tasks run on one
worker while the other idles), so more, smaller blocks understate the cluster. Before the first block
every process (the serial one and each worker) runs one short case, in the start-up: a process's
first run pays imports and the compiled plant's cache load. Reported: wall time of
each, the ratio with and without the cluster's start-up, the per-case cost (the
workers' own clock around each run), and Dask's own per-task overhead measured with
200 empty tasks on the same cluster, and the share of a core each side actually got
(case CPU time / wall time): other processes on a shared machine take cores from the
cluster run more than from the serial one (it needs only one), which depresses the ratio.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

SPEC = {"maneuvers": "dlc,fishhook", "speeds": "8,10,12,13.9,16,18,20", "amplitudes": "2:6:1",
        "laws": "off,paper,threshold"}


def _noop(i: int) -> int:
    return i


def _warm() -> float:
    """Run one short closed-loop case here and return its CPU s: a process's first run pays the
    imports and the compiled plant's cache load (~1.3 s here), once per process. Both sides
    pay it before the timed blocks, as start-up: otherwise the serial side pays it once and the
    cluster once per worker (in parallel), a start-up cost that would read as a scaling loss."""
    from tools.sweep.case import Case
    from tools.sweep.task import run_group
    row, = run_group([(Case("dlc", 13.9, 1.0, "off", duration_s=0.2), "warm-up")], "warm-up")
    return row["cpu_s"]


def _own_session() -> int:
    """Run in a worker: make it a session (and so, with kernel autogroup, a CPU group) of its own."""
    try:
        return os.setsid()
    except OSError:        # already a session leader
        return os.getsid(0)


def task_overhead(client, n: int = 200) -> float:
    """Seconds per empty task: submit n, gather them all (scheduler + comms + worker bookkeeping)."""
    client.gather(client.map(_noop, range(20), pure=False))       # warm
    t0 = time.perf_counter()
    client.gather(client.map(_noop, range(n), pure=False))
    return (time.perf_counter() - t0) / n


def run_serial(spec) -> tuple[float, list[dict]]:
    """The sweep's tasks one after the other in this process; (wall s, rows)."""
    from tools.sweep.case import case_key, project_version
    from tools.sweep.engine import grid_cases, group_by_twin
    from tools.sweep.task import run_group
    version = project_version()
    groups = group_by_twin(grid_cases(spec))
    t0 = time.perf_counter()
    rows = [r for g in groups for r in run_group([(c, case_key(c, version)) for c in g], version)]
    return time.perf_counter() - t0, rows


def run_on_cluster(spec, client, out: Path) -> tuple[float, list[dict], float]:
    """The same sweep through ``trike sweep``'s engine and store; (wall s of the cases, rows,
    wall s of the outputs). The outputs (figures, sweep.json) are timed apart: the serial side
    makes none, and matplotlib's figures cost seconds per call whatever runs the cases."""
    from tools.progress import Progress
    from tools.sweep.case import project_version
    from tools.sweep.engine import run_sweep
    from tools.sweep.session import write_outputs
    from tools.sweep.store import ResultStore
    store, version = ResultStore(out), project_version()
    store.create()
    t0 = time.perf_counter()
    with Progress("sweep", total=None, quiet=True) as bar:
        sw = run_sweep(spec, client, store, version, bar)
    t1 = time.perf_counter()
    write_outputs(spec, sw, version, "benchmark")
    return t1 - t0, ResultStore(out).read_rows(), time.perf_counter() - t1


def speed_blocks(speeds: tuple[float, ...], n: int) -> list[tuple[float, ...]]:
    """``speeds`` in ``n`` consecutive blocks of (nearly) equal size."""
    n = max(1, min(n, len(speeds)))
    edges = [round(i * len(speeds) / n) for i in range(n + 1)]
    return [tuple(speeds[a:b]) for a, b in zip(edges, edges[1:])]


def bench(spec, workers: int, own_sessions: bool = False, n_blocks: int = 2) -> dict:
    """Serial and cluster, block by block (speeds in ``n_blocks`` blocks), alternating which
    goes first, so a change of the machine's load during the benchmark falls on both alike."""
    from dataclasses import replace

    from distributed import Client

    from tools.sweep.cluster import local_cluster
    tmp = Path(tempfile.mkdtemp(prefix="trike-bench-sweep-"))
    t = {"serial": 0.0, "cluster": 0.0}
    rows = {"serial": [], "cluster": []}
    blocks = []
    outputs_s = 0.0
    try:
        t0 = time.perf_counter()
        # the serial side runs in a process of its own (spawned, warmed once), as the cluster's
        # workers do: the benchmark's own process also hosts the LocalCluster's scheduler and
        # the client's threads, whose GIL share would otherwise be charged to the serial side
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as serial, \
                local_cluster(workers) as cl, Client(cl) as client:
            warm_cpu_s = [serial.submit(_warm).result()]
            client.wait_for_workers(workers)
            if own_sessions:
                client.run(_own_session)
            warm_cpu_s += list(client.run(_warm).values())
            startup = time.perf_counter() - t0
            for i, v in enumerate(speed_blocks(spec.speeds, n_blocks)):
                block = replace(spec, speeds=v)
                sides = ("serial", "cluster") if i % 2 == 0 else ("cluster", "serial")
                took = {}
                for side in sides:
                    if side == "serial":
                        dt, r = serial.submit(run_serial, block).result()
                    else:
                        dt, r, t_out = run_on_cluster(block, client, tmp / f"b{i}")
                        outputs_s += t_out
                    took[side] = dt
                    t[side] += dt
                    rows[side] += r
                blocks.append({"speeds_mps": list(v), "serial_s": round(took["serial"], 2),
                               "cluster_s": round(took["cluster"], 2), "loadavg_1min": os.getloadavg()[0]})
            overhead = task_overhead(client)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"t": t, "rows": rows, "blocks": blocks, "startup_s": startup, "task_overhead_s": overhead,
            "outputs_s": outputs_s, "warm_cpu_s": warm_cpu_s}


def _autogroup() -> str:
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip()
    except OSError:
        return "n/a"


def _fingerprint(rows: list[dict]) -> list:
    return sorted((r["case_key"], r.get("wheel_lift_s"), r.get("rolled_over"), r.get("brake_work_bar_s"))
                  for r in rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=None, help="simulated s per case (default: the manoeuvre's)")
    ap.add_argument("--own-sessions", action="store_true",
                    help="each worker in a session of its own, like a worker on its own machine "
                         "(with kernel autogroup, one session's processes share one CPU share)")
    ap.add_argument("--blocks", type=int, default=2, help="alternation blocks (A B B A ...; default 2)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from tools.sweep.engine import grid_cases, group_by_twin
    from tools.sweep.spec import build_spec
    spec = build_spec({**SPEC, **({"duration": str(a.duration)} if a.duration else {})})
    n_cases, n_tasks = len(grid_cases(spec)), len(group_by_twin(grid_cases(spec)))
    load0 = os.getloadavg()
    if a.own_sessions:
        _own_session()     # the serial side too: every side one autogroup share of its own
    b = bench(spec, a.workers, a.own_sessions, a.blocks)
    ser_s, par_s = b["t"]["serial"], b["t"]["cluster"]
    ser_rows, par_rows = b["rows"]["serial"], b["rows"]["cluster"]
    per_case = sorted(r["cpu_s"] for r in ser_rows)
    cpu_serial = sum(r["cpu_s"] for r in ser_rows)
    cpu_cluster = sum(r["cpu_s"] for r in par_rows)
    out = {
        "cases": n_cases, "tasks": n_tasks, "workers": a.workers, "cores": os.cpu_count(), "blocks_n": a.blocks,
        "own_sessions": a.own_sessions, "autogroup": _autogroup(),
        "serial_s": round(ser_s, 2), "cluster_s": round(par_s, 2), "cluster_startup_s": round(b["startup_s"], 2),
        "ratio": round(ser_s / par_s, 3), "ratio_incl_startup": round(ser_s / (par_s + b["startup_s"]), 3),
        "cluster_outputs_s": round(b["outputs_s"], 2),
        # each process's first run (serial, then each worker), paid in the start-up
        "warm_up_cpu_s": [round(x, 3) for x in b["warm_cpu_s"]],   # figures + sweep.json, not in either side's time
        "case_cpu_s": {"median": per_case[len(per_case) // 2], "min": per_case[0], "max": per_case[-1],
                       "mean": round(cpu_serial / len(per_case), 4)},
        # the share of a core each side got for its cases (1.0 on an idle machine); the ratio is
        # workers x (cluster share / serial share) x (serial CPU / cluster CPU)
        "serial_cpu_share": round(cpu_serial / ser_s, 3),
        "cluster_cpu_share": round(cpu_cluster / (a.workers * par_s), 3),
        "dask_task_overhead_ms": round(1e3 * b["task_overhead_s"], 2),
        "same_results": _fingerprint(ser_rows) == _fingerprint(par_rows),
        "loadavg_before": load0, "loadavg_after": os.getloadavg(), "blocks": b["blocks"],
    }
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>22}: {v}")
    return 0 if out["same_results"] else 1


if __name__ == "__main__":
    sys.exit(main())
