"""``trike sweep``: many closed-loop runs on a Dask cluster, resumable, with the envelope."""
from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from tools.cli_args import output_dir
from tools.sweep.spec import KEYS, SpecError, SweepSpec, build_spec, load_spec

EPILOG = """examples:
  trike sweep sweeps/envelope.toml --out out/envelope           # the envelope, embedded cluster
  trike sweep --maneuvers dlc,fishhook --speeds 8,13.9,20 --amplitudes 2:5:0.5 --laws off,paper
  trike sweep --maneuvers dlc --speeds 13.9 --laws off,threshold --boundary --json
  trike sweep sweeps/envelope.toml --out out/envelope --resume  # after Ctrl-C or a crash
  dask scheduler &  dask worker tcp://127.0.0.1:8786 &  trike sweep SPEC --scheduler tcp://127.0.0.1:8786

Spec keys (TOML; the flags take comma lists or start:stop:step): maneuvers, speeds [m/s],
amplitudes [deg], laws, vehicles, calibrations, seeds, mu, duration [s], boundary, bracket [deg],
tolerance [deg], coarse_points, reference_runs. See tools/sweep/spec.py.

Outputs in --out: parts/ (one Parquet row per finished case, written at once), results.parquet,
sweep.json, boundary.png (boundary mode), heatmap_speed_loss.png, heatmap_brake_work.png.
--json prints the sweep.json object: keys cases, boundary, ratios, never_worse_violations, errors, ..."""

FLAG_KEYS = {  # key: (metavar, help)
    "maneuvers": ("dlc,fishhook", "manoeuvre names (default dlc)"),
    "speeds": ("8,13.9,20", "initial speeds in m/s, list or start:stop:step (default 13.9)"),
    "amplitudes": ("2:5:0.5", "grid steering amplitudes in deg at the road wheel"),
    "laws": ("off,paper", "control laws (default: every registered law)"),
    "vehicles": ("FILE,...", "vehicle TOML files or bundled names (default paper_table1)"),
    "calibrations": ("FILE,...", "RCU calibration files or bundled names (default paper_table1)"),
    "seeds": ("0,1", "sensor-noise seeds (default 0)"),
    "mu": ("0.9,0.5", "road friction, overrides the vehicle's [tire] mu (default: the vehicle's)"),
    "duration": ("S", "simulated seconds per run (default: the manoeuvre's)"),
    "bracket": ("LO,HI", "boundary search bracket in deg (default 0.5,30)"),
    "tolerance": ("DEG", "boundary resolution in deg (default 0.02)"),
    "coarse_points": ("N", "amplitudes of the coarse scan before bisection (default 24)"),
    "reference_runs": ("true|false", "an off run beside each closed-loop case, for the lateral deviation "
                                     "(default true)"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    parser.add_argument("spec", nargs="?", type=Path, help="sweep spec TOML (flags below override its keys)")
    g = parser.add_argument_group("spec keys as flags")
    for key, (meta, text) in FLAG_KEYS.items():
        g.add_argument("--" + key.replace("_", "-"), dest=key, metavar=meta, default=None, help=text)
    g.add_argument("--boundary", action="store_const", const=True, default=None,
                   help="search lift- and rollover-onset amplitudes by bisection")
    e = parser.add_argument_group("engine and output")
    e.add_argument("--scheduler", default=None,
                   help="Dask scheduler ADDRESS (default: $DASK_SCHEDULER_ADDRESS, else an embedded LocalCluster)")
    e.add_argument("--workers", type=int, default=None, help="embedded cluster size (default: one per core)")
    e.add_argument("--out", type=Path, default=Path("out/sweep"), help="output directory (default out/sweep)")
    e.add_argument("--resume", action="store_true",
                   help="skip cases already finished in --out (error rows are run again and replaced)")
    e.add_argument("--json", action="store_true", help="print the sweep.json object on stdout")
    e.add_argument("--quiet", action="store_true", help="no progress on stderr")


def spec_from_args(args: argparse.Namespace) -> SweepSpec:
    base = load_spec(args.spec) if args.spec else SweepSpec()
    flags = {k: getattr(args, k) for k in KEYS if getattr(args, k, None) is not None}
    if not flags:
        return base
    return build_spec(flags, source="<flags>", base=base)


def run(args: argparse.Namespace) -> int:
    from tools.sweep.store import ResultStore
    spec = spec_from_args(args)             # SpecError (a ValueError): one line, exit 2, nothing written
    if args.workers is not None and args.workers < 1:
        raise SpecError(f"--workers {args.workers}: need at least 1")
    output_dir(args.out, "--out")           # a file, a path under a file, unwritable: named as --out
    if (args.out / "parts").exists() and not (args.out / "parts").is_dir():
        raise SpecError(f"--out {args.out}: {args.out / 'parts'} is a file, not the results directory")
    store = ResultStore(args.out)
    if store.keys and not args.resume:
        raise SpecError(f"--out {args.out} already holds {len(store.keys)} results: "
                        "add --resume to continue that sweep, or choose another --out")
    from tools.sweep.session import run_session
    signal.signal(signal.SIGTERM, _terminated)     # kill PID: the same orderly stop as Ctrl-C
    try:
        result = run_session(spec, store, scheduler=args.scheduler, workers=args.workers, quiet=args.quiet)
    except ConnectionError as exc:
        print(f"trike sweep: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        done = ResultStore(args.out)
        print(f"trike sweep: interrupted: {len(done.finished)} finished cases are in {store.parts}"
              f"{_error_note(done)}; run the same command with --resume to go on", file=sys.stderr)
        return 130
    if args.json:
        json.dump(result, sys.stdout)
        print()
    else:
        _print_summary(result)
    return 0 if result["complete"] else 1


def _terminated(signum, frame) -> None:
    raise KeyboardInterrupt


def _error_note(store) -> str:
    n = len(store.error_keys)
    return f" (and {n} error rows, which --resume runs again)" if n else ""


def _print_summary(res: dict) -> None:
    print(f"trike sweep: {res['cases']} cases ({res['cases_run']} run now, {res['cases_reused']} from the store) "
          f"on {res['cluster']}")
    if res["boundary"]:
        from tools.sweep.report import boundary_notes, envelope_table
        laws = list(dict.fromkeys(b["law"] for b in res["boundary"]))
        print(envelope_table(res["boundary"], res["ratios"], laws))
        for line in boundary_notes(res["boundary"]):
            print(f"  {line}")
    print(f"  never worse than open loop: {len(res['never_worse_violations'])} violations")
    for v in res["never_worse_violations"][:20]:
        print(f"    {v['maneuver']} {v['speed_mps']:g} m/s {v['amplitude_deg']:g} deg {v['law']}: "
              f"open loop {v['open_loop']}, closed loop {v['closed_loop']}")
    if res["errors"]:
        print(f"  error rows: {len(res['errors'])} (first: {res['errors'][0]['error']})")
    for f in res["engine_failures"]:
        print(f"  lost to the engine (not stored; --resume reruns them): {f}")
    for name, p in res["outputs"].items():
        print(f"  {name}: {p}")
