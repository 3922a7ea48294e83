"""Never worse than open loop: a grid of closed-loop runs of one law against ``off``.

For each manoeuvre and speed, the open-loop lift-onset L and rollover-onset R
amplitudes are found first (plant only, bisection to 0.05 deg: with no braking the
closed loop and the bare plant are the same physics); then the law runs in the full
closed loop (plant node, RCU, every frame over the virtual bus) at amplitudes around
and beyond them, up to 1.5 R. A case is **worse** when the law turns an open-loop
no-lift into a lift, or an open-loop lift into a rollover.

    .venv/bin/python benchmarks/law_grid.py --law predictive --json > grid.json
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from firmware_py.control_laws import LAW_NAMES  # noqa: E402
from tools.bench.closed_loop import SimConfig, run_closed_loop  # noqa: E402
from tools.bench.oracle import Case, Schedule, _bisect, evaluate  # noqa: E402
from tools.progress import Progress  # noqa: E402

FRACTIONS = (("0.8 L", 0.8, "L"), ("0.95 L", 0.95, "L"), ("1.05 L", 1.05, "L"), ("mid", 0.5, "M"),
             ("0.98 R", 0.98, "R"), ("1.05 R", 1.05, "R"), ("1.25 R", 1.25, "R"), ("1.5 R", 1.5, "R"))


def onsets(maneuver: str, speed: float, vehicle: str | None) -> tuple[float, float]:
    """(lift onset, rollover onset) in deg of the uncontrolled plant."""
    case = Case(maneuver, speed, 1.0, vehicle)

    def at(a: float):
        return evaluate(replace(case, amplitude_deg=a), Schedule())
    lift = _bisect(lambda a: at(a).lifted, 0.3, 40.0, 0.05)
    roll = _bisect(lambda a: at(a).rolled_over, lift, 40.0, 0.05)
    return lift, roll


def outcome_class(lifted: bool, rolled: bool) -> int:
    """0 no lift, 1 lift, 2 rollover."""
    return 2 if rolled else (1 if lifted else 0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--law", default="predictive", choices=LAW_NAMES)
    ap.add_argument("--maneuvers", default="dlc,fishhook,step-steer")
    ap.add_argument("--speeds", default="8,13.9,20")
    ap.add_argument("--vehicle", default=None)
    ap.add_argument("--calibration", default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    mans = [m for m in args.maneuvers.split(",") if m]
    speeds = [float(s) for s in args.speeds.split(",") if s]
    rows, worse = [], []
    with Progress("law grid", total=len(mans) * len(speeds) * len(FRACTIONS)) as bar:
        for man in mans:
            for v in speeds:
                lift, roll = onsets(man, v, args.vehicle)
                for label, f, ref in FRACTIONS:
                    a = round(f * (lift if ref == "L" else roll) if ref != "M" else 0.5 * (lift + roll), 3)
                    off = evaluate(Case(man, v, a, args.vehicle), Schedule())
                    res = run_closed_loop(SimConfig(maneuver=man, speed=v, amplitude_deg=a, law=args.law,
                                                    vehicle=Path(args.vehicle) if args.vehicle else None,
                                                    calibration=Path(args.calibration) if args.calibration else None))
                    m = res.metrics
                    c_off = outcome_class(off.lifted, off.rolled_over)
                    c_law = outcome_class(bool(m["wheel_lift_s"]) or m["rolled_over"], bool(m["rolled_over"]))
                    row = {"maneuver": man, "speed": v, "amplitude_deg": a, "label": label,
                           "lift_onset_off": lift, "rollover_onset_off": roll,
                           "off": {"class": c_off, "peak_abs_ri": off.peak_abs_ri, "min_speed": off.min_speed_mps},
                           "law": {"class": c_law, "peak_abs_ri": m["peak_abs_ri_true"], "min_speed": m["min_speed_mps"],
                                   "brake_work": m["brake_work_bar_s"], "outcome": m["outcome"]}}
                    rows.append(row)
                    if c_law > c_off:
                        worse.append(row)
                    bar.advance(note=f"{man} {v:g} m/s {a:.2f} deg: off {c_off} law {c_law}")
    names = ("no lift", "lift", "rollover")
    if args.json:
        json.dump({"law": args.law, "rows": rows, "worse": worse}, sys.stdout)
        print()
    else:
        print(f"{'manoeuvre':<11}{'v':>6}{'amp':>8}  {'off':<10}{args.law:<10}{'peak off':>9}{'peak law':>9}{'v_min':>7}{'work':>7}")
        for r in rows:
            print(f"{r['maneuver']:<11}{r['speed']:>6g}{r['amplitude_deg']:>8.2f}  {names[r['off']['class']]:<10}"
                  f"{names[r['law']['class']]:<10}{r['off']['peak_abs_ri']:>9.3f}{r['law']['peak_abs_ri']:>9.3f}"
                  f"{r['law']['min_speed']:>7.2f}{r['law']['brake_work']:>7.1f}" + ("  WORSE" if r in worse else ""))
        print(f"\n{len(worse)} case(s) worse than open loop out of {len(rows)}")
    return 1 if worse else 0


if __name__ == "__main__":
    sys.exit(main())
