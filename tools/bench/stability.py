"""``trike stability``: closed-loop stability of the paper's law (Routh-Hurwitz vs eq. 32)."""
from __future__ import annotations

import argparse
import json
import math
import sys

EPILOG = """\
examples:
  trike stability
        Table I at 13.9 m/s, k from the calibration (-80): eigenvalues, k_max, paper bound
  trike stability --speed 5 13.9 20 --k -80 --rate 100 --json
        several speeds, one JSON object; top-level keys are those of the first speed
  trike stability --plot stable_region.png
        also plot the stable region of k over 3-25 m/s

The exact stable range of M_z = k J psi_dot with A from eq. (17) is k < k_max =
min(trace bound, det bound) (Routh-Hurwitz). The paper's eq. (32) gives k < a11 + a22,
the trace condition with a sign slip (NOTES.md). "discrete" checks the loop as it
runs: the moment held over each period (ZOH), with and without one period of delay,
and forward Euler for comparison.

JSON keys: speed, k, k_max, k_max_det, k_max_trace, binding_condition, paper_bound,
stable, satisfies_paper_bound, eigenvalues ([re, im] pairs, 1/s), open_loop_eigenvalues,
discrete {...}, results (one such object per --speed), calibration, plot.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--speed", type=float, nargs="+", default=[13.9], metavar="V",
                        help="speed(s) in m/s (default: 13.9, Table I)")
    parser.add_argument("--k", type=_finite_number, default=None, metavar="K",
                        help="gain k in 1/s (default: control.paper.k of the calibration, -80)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                        help="loop rate for the discrete-time check (default: 100)")
    parser.add_argument("--calibration", default=None, metavar="FILE",
                        help="calibration TOML (default: firmware_py/calibration/paper_table1.toml)")
    parser.add_argument("--plot", default=None, metavar="FILE", help="write the stable region over 3-25 m/s")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _finite_number(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(f"{text} is not a finite number")
    return x


def run(args: argparse.Namespace) -> int:
    from firmware_py.calibration import load_calibration
    from firmware_py.stability import analyse
    from tools.cli_args import output_file

    if args.plot:
        output_file(args.plot, "--plot")

    cal = load_calibration(args.calibration)
    k = cal.control.paper.k if args.k is None else args.k
    for v in args.speed:
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"--speed {v:g}: must be > 0 m/s")
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise ValueError(f"--rate {args.rate:g}: must be > 0 Hz")
    results = [analyse(cal.vehicle, v, k, args.rate) for v in args.speed]
    out = dict(results[0])
    out["results"] = results
    out["calibration"] = cal.source
    if args.plot:
        from tools.bench.figures import plot_stable_region
        out["plot"] = plot_stable_region(cal.vehicle, args.plot, k=k)
    else:
        out["plot"] = None
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"paper law M_z = k J psi_dot, k = {k:g} 1/s, loop {args.rate:g} Hz, calibration {cal.source}")
    print(f"{'v m/s':>6} {'k_max':>8} {'(det)':>8} {'(trace)':>8} {'eq.32':>8} {'stable':>6}  "
          f"{'eigenvalues 1/s':<26} {'rho_zoh':>7} {'rho_d1':>7} {'Euler T_max ms':>14}")
    for r in results:
        ev = ", ".join(_c(re, im) for re, im in r["eigenvalues"])
        d = r["discrete"]
        print(f"{r['speed']:6.2f} {r['k_max']:8.2f} {r['k_max_det']:8.2f} {r['k_max_trace']:8.2f} "
              f"{r['paper_bound']:8.2f} {'yes' if r['stable'] else 'NO':>6}  {ev:<26} "
              f"{d['spectral_radius_zoh']:7.3f} {d['spectral_radius_zoh_one_step_delay']:7.3f} "
              f"{d['max_step_forward_euler'] * 1e3:14.1f}")
    if out["plot"]:
        print(f"plot: {out['plot']}")
    return 0


def _c(re: float, im: float) -> str:
    return f"{re:.1f}" if abs(im) < 1e-9 else f"{re:.1f}{im:+.1f}j"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="trike stability", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
