"""What a worker runs: a group of cases that share everything but the law.

The group's ``off`` case runs first and its path is the reference for
``max_lateral_deviation_m`` of the others, exactly as ``trike sim`` does it
(``run_with_reference``); if the group has no ``off`` case and needs one, it runs
one anyway and returns its row too (it is a closed-loop run like any other) - unless
the spec says ``reference_runs = false``: then ``max_lateral_deviation_m`` is null.
Grouping makes a task long enough that Dask's per-task overhead stays small.

A case that raises becomes an error row (``status = "error"``, ``error`` = the
message) and the group goes on. Rows are plain dicts of JSON values.
"""
from __future__ import annotations

import os
import socket
import time
import traceback

from tools.sweep.case import Case


def case_row(case: Case, key: str, version: str) -> dict:
    """The input columns of a row."""
    return {"case_key": key, "version": version, **case.inputs()}


def _run_one(case: Case, reference_path) -> tuple[dict, tuple | None]:
    from tools.bench.closed_loop import run_closed_loop
    res = run_closed_loop(case.sim_config(), reference_path=reference_path)
    return dict(res.metrics), (res.series.x, res.series.y)


def run_group(cases: list[tuple[Case, str]], version: str) -> list[dict]:
    """Run ``cases`` (each with its key); the off case (if any) first. Never raises for a case."""
    ordered = sorted(cases, key=lambda ck: ck[0].law != "off")
    reference = None
    rows = []
    for case, key in ordered:
        row = case_row(case, key, version)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            metrics, path = _run_one(case, None if case.law == "off" else reference)
            if case.law == "off":
                reference = path
            elif reference is None:
                metrics["max_lateral_deviation_m"] = None  # no reference path to measure it from
            row.update(metrics)
            row["status"], row["error"] = "ok", None
        except Exception as exc:  # a failing case is a result (an error row), not the end of the sweep
            row["status"] = "error"
            row["error"] = f"{type(exc).__name__}: {exc}"
            row["traceback"] = traceback.format_exc(limit=6)
        row["run_s"] = round(time.perf_counter() - t0, 4)     # wall, on the worker
        row["cpu_s"] = round(time.process_time() - c0, 4)     # CPU of this run (the per-case cost)
        row["host"] = f"{socket.gethostname()}:{os.getpid()}"
        rows.append(row)
    return rows
