"""``trike demo``: the paper's Section V on the embedded virtual bus.

Table I vehicle, 13.9 m/s, the ``dlc`` manoeuvre at the amplitude that lifts a rear
wheel without control; three runs: ``off``, ``paper`` (k = -80) and ``threshold``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from tools.bench.closed_loop import SimConfig, run_closed_loop
from tools.bench.sim import METRIC_ROWS, format_value

LAWS = ("off", "paper", "threshold")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = """examples:
  trike demo                       # writes out/demo/{summary.json, run_*.log, fig5-7 PNGs}
  trike demo --out /tmp/demo --json
  trike demo --seed 2 --speed 12

Writes summary.json = {"runs": {"off": {...}, "paper": {...}, "threshold": {...}}, "config": {...}}
with the per-run keys of `trike sim --json`."""
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (default ./out/demo)")
    parser.add_argument("--speed", type=float, default=13.9, help="initial speed in m/s (default 13.9)")
    parser.add_argument("--amplitude", type=float, default=None, help="dlc amplitude in degrees (default: lifts a wheel open loop)")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    parser.add_argument("--json", action="store_true", help="print summary.json's object on stdout")
    from dbc.secoc import add_key_argument
    add_key_argument(parser)


def _progress(law: str):
    def show(t: float, total: float) -> None:
        print(f"\r  running {law:<9} t = {t:5.2f} / {total:.2f} s", end="", file=sys.stderr, flush=True)
    return show


def run(args: argparse.Namespace) -> int:
    from tools.bench.sim import sim_key
    base = SimConfig(maneuver="dlc", speed=args.speed, amplitude_deg=args.amplitude, seed=args.seed,
                     key=sim_key(args, "trike demo"))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    from tools.logs.logio import write_candump

    t0 = time.perf_counter()
    results = {}
    print(f"trike demo: paper Section V - dlc at {base.speed} m/s, Table I, laws {', '.join(LAWS)}", file=sys.stderr)
    ref_path = None
    for law in LAWS:
        res = run_closed_loop(replace(base, law=law), reference_path=ref_path, progress=_progress(law))
        if law == "off":
            ref_path = (res.series.x, res.series.y)
        results[law] = res
        write_candump(out / f"run_{law}.log", res.frames)
    print(f"\r  3 runs done in {time.perf_counter() - t0:.1f} s" + " " * 30, file=sys.stderr)

    from tools.bench.figures import plot_demo
    figs = plot_demo({k: r.series for k, r in results.items()}, out, subtitle=f", {base.speed} m/s")
    summary = {"runs": {k: r.metrics for k, r in results.items()},
               "config": {"maneuver": "dlc", "speed": base.speed, "amplitude_deg": base.amplitude_deg,
                          "seed": base.seed, "vehicle": "paper_table1", "bus": "virtual (one process, simulated time)"},
               "files": {"logs": [f"run_{k}.log" for k in LAWS], "figures": [p.name for p in figs]}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.json:
        json.dump(summary, sys.stdout)
        print()
        return 0
    w = 14
    print(f"{'':<30}" + "".join(f"{law:>{w}}" for law in LAWS))
    for key, label, fmt in METRIC_ROWS:
        print(f"{label:<30}" + "".join(f"{format_value(results[law].metrics.get(key), fmt):>{w}}" for law in LAWS))
    print(f"\nwrote {out}/summary.json, run_{{{','.join(LAWS)}}}.log, " + ", ".join(p.name for p in figs))
    return 0
