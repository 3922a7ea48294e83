"""``trike demo``: the paper's Section V on the embedded virtual bus.

Table I vehicle, 13.9 m/s, the ``dlc`` manoeuvre at the amplitude that lifts a rear
wheel without control; one run per law of the registry: ``off``, ``paper`` (k = -80),
``threshold`` and ``predictive``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from firmware_py.control_laws import LAW_NAMES
from tools.bench.closed_loop import SimConfig, run_closed_loop
from tools.bench.sim import METRIC_ROWS, format_value

LAWS = LAW_NAMES    # off first: the open-loop reference path of the others


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = """examples:
  trike demo                       # writes out/demo/{summary.json, run_*.log, fig5-7 PNGs}
  trike demo --out /tmp/demo --json
  trike demo --seed 2 --speed 12

Writes summary.json = {"runs": {"off": {...}, "paper": {...}, "threshold": {...}, "predictive": {...}},
"config": {...}}
with the per-run keys of `trike sim --json`."""
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (default ./out/demo)")
    parser.add_argument("--speed", type=float, default=13.9, help="initial speed in m/s (default 13.9)")
    parser.add_argument("--amplitude", type=float, default=None, help="dlc amplitude in degrees (default: lifts a wheel open loop)")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    parser.add_argument("--json", action="store_true", help="print summary.json's object on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    from dbc.secoc import add_key_argument
    add_key_argument(parser)


def _progress(bar, law: str):
    def show(t: float, total: float) -> None:
        bar.advance(0, note=f"{law} t = {t:5.2f} / {total:.2f} s")
    return show


def run(args: argparse.Namespace) -> int:
    from plant_sim.maneuvers import make_maneuver
    from tools.cli_args import output_dir

    from tools.bench.sim import sim_key
    base = SimConfig(maneuver="dlc", speed=args.speed, amplitude_deg=args.amplitude, seed=args.seed,
                     key=sim_key(args, "trike demo"))
    man = make_maneuver(base.maneuver, amplitude_deg=base.amplitude_deg, speed=base.speed)  # bad values: exit 2 now
    out: Path = output_dir(args.out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    from tools.logs.logio import write_candump

    from tools.progress import Progress

    t0 = time.perf_counter()
    results = {}
    ref_path = None
    with Progress("trike demo", total=len(LAWS), unit="runs", quiet=getattr(args, "quiet", False)) as bar:
        bar.message(f"trike demo: paper Section V - dlc at {base.speed} m/s, Table I, laws {', '.join(LAWS)}")
        for law in LAWS:
            res = run_closed_loop(replace(base, law=law), reference_path=ref_path, progress=_progress(bar, law))
            if law == "off":
                ref_path = (res.series.x, res.series.y)
            results[law] = res
            write_candump(out / f"run_{law}.log", res.frames)
            bar.advance(1, note=f"{law} done")
        bar.message(f"  {len(LAWS)} runs done in {time.perf_counter() - t0:.1f} s")

    from tools.bench.figures import plot_demo
    figs = plot_demo({k: r.series for k, r in results.items()}, out, subtitle=f", {base.speed} m/s")
    summary = {"runs": {k: r.metrics for k, r in results.items()},
               "config": {"maneuver": "dlc", "speed": base.speed, "amplitude_deg": man.amplitude_deg,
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
