"""Benchmark: does the closed loop converge in the physics step? (issue 11, item 3)

    .venv/bin/python benchmarks/convergence.py [--laws off,paper,threshold] [--maneuvers dlc,fishhook]
                                               [--steps 0.001,0.0005,0.00025] [--json]

Each (law, manoeuvre) runs the whole closed loop (tools.bench.closed_loop) at each physics
step, the control rate unchanged (100 Hz), and reports peak true |RI|, time with a wheel up
and minimum speed, with the relative change from each step to the next half step. Bar:
<= 1 % from 1 ms to 0.5 ms for every law and manoeuvre. Deterministic (seed 0): the
figures do not depend on the machine, only the run time does.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

KEYS = ("peak_abs_ri_true", "wheel_lift_s", "min_speed_mps")


def rel(a: float, b: float) -> float:
    """|a - b| relative to |b| (for lift time, relative to the lift time, or 0 if both are 0)."""
    if a == b:
        return 0.0
    return abs(a - b) / max(abs(b), 1e-9)


def table(laws: list[str], maneuvers: list[str], steps: list[float]) -> list[dict]:
    from tools.bench.closed_loop import SimConfig, run_closed_loop

    rows = []
    for man in maneuvers:
        for law in laws:
            runs = [run_closed_loop(SimConfig(maneuver=man, law=law, physics_dt=h)).metrics for h in steps]
            row = {"maneuver": man, "law": law}
            for k in KEYS:
                row[k] = [float(r[k]) for r in runs]
                row[k + "_change"] = [rel(runs[i + 1][k], runs[i][k]) for i in range(len(runs) - 1)]
            row["worst_change_first_halving"] = max(row[k + "_change"][0] for k in KEYS)
            rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laws", default="off,paper,threshold")
    ap.add_argument("--maneuvers", default="dlc,fishhook")
    ap.add_argument("--steps", default="0.001,0.0005,0.00025")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    steps = [float(s) for s in a.steps.split(",")]
    rows = table(a.laws.split(","), a.maneuvers.split(","), steps)
    if a.json:
        print(json.dumps({"steps": steps, "rows": rows}))
        return 0
    hdr = " / ".join(f"{1e3 * h:g}" for h in steps)
    print(f"physics step [ms]: {hdr}; change = from one step to the next half")
    print("| manoeuvre | law | peak |RI| true | wheel up [s] | min speed [m/s] | worst change 1 -> 0.5 ms |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        cells = [" / ".join(f"{v:.4f}" if k != "wheel_lift_s" else f"{v:.3f}" for v in r[k]) for k in KEYS]
        print(f"| {r['maneuver']} | {r['law']} | {cells[0]} | {cells[1]} | {cells[2]} | "
              f"{100 * r['worst_change_first_halving']:.2f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
