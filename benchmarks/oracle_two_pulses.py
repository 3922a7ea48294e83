"""Is 1.3 x the dlc's open-loop onset reachable at 13.9 m/s with two brake pulses per rear
wheel? The causal oracle (``tools.bench.oracle``) searched at fixed amplitudes, stopping at
the first schedule that holds: the lift target at 3.45 deg and 1.3 x the open-loop lift
onset, the rollover target at 4.45 deg and 1.3 x the rollover onset (the one-pulse limits:
3.28 and 4.28 deg, docs/results/oracle_dlc_onsets_compliant.json).

    .venv/bin/python benchmarks/oracle_two_pulses.py --evaluations 1600 --out docs/results/oracle_dlc_two_pulses.json
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tools.bench import oracle as o  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--speed", type=float, default=13.9)
    ap.add_argument("--pulses", type=int, default=2)
    ap.add_argument("--evaluations", type=int, default=1600, help="plant runs per search (default 1600)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    base = o.Case("dlc", args.speed, 1.0)
    off = {t: o.open_loop_onset(base, target=t) for t in o.TARGETS}
    rows = []
    for target, amps in (("lift", (3.45, 1.3 * off["lift"])), ("rollover", (4.45, 1.3 * off["rollover"]))):
        for a in amps:
            case = o._with(base, amplitude_deg=round(a, 2))
            b = o.optimise(case, "causal", args.evaluations, stop_at=target, pulses=args.pulses)
            rows.append({"target": target, "amplitude_deg": case.amplitude_deg,
                         "ratio_to_open_loop": case.amplitude_deg / off[target],
                         "held": o.holds(case, b.outcome, target), "evaluations": b.evaluations,
                         "best_schedule": {"left": list(b.schedule.left), "right": list(b.schedule.right)},
                         "best_outcome": asdict(b.outcome)})
            print(f"{target} {case.amplitude_deg:.2f} deg ({rows[-1]['ratio_to_open_loop']:.2f} x open loop):"
                  f" {'held' if rows[-1]['held'] else 'not held'} after {b.evaluations} runs", file=sys.stderr)
    obj = {"maneuver": "dlc", "speed_mps": args.speed, "pulses_per_wheel": args.pulses, "form": "causal",
           "open_loop_onsets_deg": off, "rows": rows}
    if args.out:
        args.out.write_text(json.dumps(obj, indent=1) + "\n")
    json.dump(obj, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
