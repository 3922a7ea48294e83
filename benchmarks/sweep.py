"""Benchmark: one sweep serial in one process against the same sweep on a LocalCluster.

    .venv/bin/python benchmarks/sweep.py [--workers 2] [--duration S] [--json]

Goal (issue 12): >= 200 cases; LocalCluster(2 workers) at least 1.7x faster than serial
on this 2-core machine.

The run: dlc and fishhook at 7 speeds (8-20 m/s) x 5 amplitudes x laws off, paper,
threshold = 210 closed-loop runs of the manoeuvres' default durations (the envelope's
kind of case), grouped as ``trike sweep`` groups them (the laws of one manoeuvre/speed/
amplitude in one task: 70 tasks). ``serial`` runs the same tasks (``run_group``) one
after the other in this process; ``cluster`` is ``run_session`` on an embedded
LocalCluster, results written to a store as in a real sweep. Reported: wall time of
each, the ratio with and without the cluster's start-up, the per-case cost (the
workers' own clock around each run), and Dask's own per-task overhead measured with
200 empty tasks on the same cluster. The machine's load average is printed before and
after each part: other processes on a shared machine take cores from the cluster run
(and from the serial run less, since it needs one), which depresses the ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

SPEC = {"maneuvers": "dlc,fishhook", "speeds": "8,10,12,13.9,16,18,20", "amplitudes": "2:6:1",
        "laws": "off,paper,threshold"}


def _noop(i: int) -> int:
    return i


def task_overhead(client, n: int = 200) -> float:
    """Seconds per empty task: submit n, gather them all (scheduler + comms + worker bookkeeping)."""
    client.gather(client.map(_noop, range(20), pure=False))       # warm
    t0 = time.perf_counter()
    client.gather(client.map(_noop, range(n), pure=False))
    return (time.perf_counter() - t0) / n


def run_serial(spec) -> tuple[float, list[dict]]:
    from tools.sweep.case import case_key, project_version
    from tools.sweep.engine import grid_cases, group_by_twin
    from tools.sweep.task import run_group
    version = project_version()
    groups = group_by_twin(grid_cases(spec))
    t0 = time.perf_counter()
    rows = [r for g in groups for r in run_group([(c, case_key(c, version)) for c in g], version)]
    return time.perf_counter() - t0, rows


def run_cluster(spec, workers: int) -> dict:
    from distributed import Client

    from tools.sweep.cluster import local_cluster
    from tools.sweep.session import run_session
    from tools.sweep.store import ResultStore
    out = Path(tempfile.mkdtemp(prefix="trike-bench-sweep-"))
    try:
        t0 = time.perf_counter()
        with local_cluster(workers) as cl, Client(cl) as client:
            client.wait_for_workers(workers)
            t_up = time.perf_counter()
            res = run_session(spec, ResultStore(out), client=client, quiet=True)
            t_done = time.perf_counter()
            overhead = task_overhead(client)
        rows = ResultStore(out).read_rows()
        return {"startup_s": t_up - t0, "sweep_s": t_done - t_up, "total_s": t_done - t0,
                "cases": res["cases"], "rows": rows, "task_overhead_s": overhead}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=None, help="simulated s per case (default: the manoeuvre's)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from tools.sweep.engine import grid_cases, group_by_twin
    from tools.sweep.spec import build_spec
    spec = build_spec({**SPEC, **({"duration": str(a.duration)} if a.duration else {})})
    n_cases, n_tasks = len(grid_cases(spec)), len(group_by_twin(grid_cases(spec)))
    load = {"before_cluster": os.getloadavg()}
    par = run_cluster(spec, a.workers)
    load["after_cluster"] = os.getloadavg()
    ser_s, ser_rows = run_serial(spec)
    load["after_serial"] = os.getloadavg()
    per_case = sorted(r["run_s"] for r in ser_rows)
    cpu_serial = sum(r["cpu_s"] for r in ser_rows)
    cpu_cluster = sum(r["cpu_s"] for r in par["rows"])
    same = sorted((r["case_key"], r.get("wheel_lift_s"), r.get("brake_work_bar_s")) for r in ser_rows) == \
        sorted((r["case_key"], r.get("wheel_lift_s"), r.get("brake_work_bar_s")) for r in par["rows"])
    out = {
        "cases": n_cases, "tasks": n_tasks, "workers": a.workers, "cores": os.cpu_count(),
        "serial_s": round(ser_s, 2), "cluster_sweep_s": round(par["sweep_s"], 2),
        "cluster_startup_s": round(par["startup_s"], 2), "cluster_total_s": round(par["total_s"], 2),
        "ratio": round(ser_s / par["sweep_s"], 3), "ratio_incl_startup": round(ser_s / par["total_s"], 3),
        "per_case_s": {"median": per_case[len(per_case) // 2], "min": per_case[0], "max": per_case[-1],
                       "mean": round(sum(per_case) / len(per_case), 4)},
        "case_cpu_s_serial": round(cpu_serial, 2), "case_cpu_s_cluster": round(cpu_cluster, 2),
        # the share of a core each side got for its cases: 1.0 on an idle machine; the ratio is
        # workers x (cluster share / serial share) x (serial CPU / cluster CPU)
        "serial_cpu_share": round(cpu_serial / ser_s, 3),
        "cluster_cpu_share": round(cpu_cluster / (a.workers * par["sweep_s"]), 3),
        "dask_task_overhead_ms": round(1e3 * par["task_overhead_s"], 2),
        "same_results": same, "loadavg_1_5_15": load,
    }
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>24}: {v}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
