"""``trike controller``: run the RCU firmware as a CAN node (dispatched by tools/cli.py)."""
from __future__ import annotations

import argparse
import os
import json
import sys
from pathlib import Path

from .control_laws import LAW_NAMES

EPILOG = """\
examples:
  trike controller --interface socketcan --channel vcan0
        100 Hz on the wall clock, paper law (k = -80), Table I calibration
  trike controller -i socketcan -c vcan0 --law threshold --rate 200 --duration 30 --json
        threshold law at 200 Hz for 30 s, one JSON summary on stdout at the end
  trike controller -i virtual -c trike --clock sync --calibration my_trike.toml
        lock-step: one cycle per Sync frame from the plant (SimTime is the clock)

The SecOC key (--key, the calibration's [secoc] key_file, or $TRIKE_SECOC_KEY) must be the
brake unit's; without one the controller does not start (trike keygen PATH makes one).
--duration is wall-clock seconds with --clock real and simulated seconds (Sync SimTime)
with --clock sync. Without it the node runs until Ctrl-C. Calibration files are checked
at start-up; a wrong value is an error naming the key and its allowed range.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from dbc.bus import add_bus_arguments
    from dbc.secoc import add_key_argument

    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    add_bus_arguments(parser)
    add_key_argument(parser)
    parser.add_argument("--calibration", default=None, metavar="FILE",
                        help="calibration TOML (default: firmware_py/calibration/paper_table1.toml)")
    parser.add_argument("--law", choices=LAW_NAMES, default="paper",
                        help="control law (default: paper)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                        help="loop rate, 50..1000 Hz (default: 100)")
    parser.add_argument("--clock", choices=("real", "sync"), default="real",
                        help="real: own fixed-rate timer; sync: one cycle per Sync frame (default: real)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (wall with real, simulated with sync)")
    parser.add_argument("--json", action="store_true", help="print the run summary as one JSON object")
    parser.add_argument("--ready-file", default=None, metavar="FILE",
                        help="create FILE once the bus is open (HIL orchestration waits for it)")
    from .realtime import add_realtime_arguments
    add_realtime_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from dbc.bus import open_bus
    from dbc.codec import load_contract
    from dbc.secoc import SYNC, node_key

    from .calibration import load_calibration
    from .input_validation import CONSUMED
    from .rcu import RATE_MAX_HZ, RATE_MIN_HZ, run_controller
    from .realtime import apply_realtime, loop_gc, options_from_args

    if not (RATE_MIN_HZ <= args.rate <= RATE_MAX_HZ):
        raise ValueError(f"--rate {args.rate:g}: must be in [{RATE_MIN_HZ:g}, {RATE_MAX_HZ:g}] Hz")
    if args.duration is not None and not args.duration > 0:   # also NaN
        raise ValueError(f"--duration {args.duration:g}: must be > 0 s")
    rt = options_from_args(args)
    cal = load_calibration(args.calibration)
    key = node_key(args.key, cal.source)   # before the bus: no key, no start
    contract = load_contract()
    bus = open_bus(args.interface, args.channel, consumed_ids=contract.ids(list(CONSUMED) + [SYNC]),
                   bitrate=getattr(args, "bitrate", None))
    try:
        if args.ready_file:  # frames are queued from here on: the plant may start
            Path(args.ready_file).write_text(f"{os.getpid()}\n")
        realtime = apply_realtime(rt)   # after start-up: imports, calibration, bus
        if not args.json:
            print(f"trike controller: law={args.law} rate={args.rate:g} Hz clock={args.clock} "
                  f"calibration={cal.source} bus={bus.trike_bus.describe()}", file=sys.stderr)
            print("trike controller: real-time options: " + "; ".join(f"{k} {v}" for k, v in realtime.items()),
                  file=sys.stderr)
        with loop_gc(rt):
            result = run_controller(bus, cal, law=args.law, rate_hz=args.rate, clock=args.clock,
                                    duration=args.duration, contract=contract, key=key,
                                    on_idle=_sync_wait_hint(bus.channel_info))
        result["realtime"] = realtime
        result["bus"] = bus.trike_bus.describe()
    finally:
        bus.shutdown()
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        _print_summary(result)
    return 0


IDLE_HINT_S = 2.0   # wall seconds without Sync before telling the user why nothing happens


def _sync_wait_hint(bus_name: str):
    """An ``on_idle`` that says once per silent stretch that lock-step needs a plant."""
    told = [False]

    def hint(idle_s: float) -> None:
        if idle_s < IDLE_HINT_S:
            told[0] = False
        elif not told[0]:
            told[0] = True
            print(f"trike controller: no Sync frame for {idle_s:.0f} s on {bus_name}; --clock sync runs one "
                  "cycle per Sync: start a plant (trike plant --clock lockstep) on this bus", file=sys.stderr)
    return hint


def _print_summary(r: dict) -> None:
    cpu = r.get("cycle_cpu_us", {})
    print(f"cycles {r['cycles']}  mode {r['mode']}  faults {r['faults'] or '-'}  filter {r['filter_state']}")
    print(f"deadline misses {r['deadline_misses']}  frames rejected {r['frames_rejected']}  "
          f"cycle CPU p50/p99/max {_us(cpu.get('p50'))}/{_us(cpu.get('p99'))}/{_us(cpu.get('max'))} us")
    for name, per in sorted(r["counters"].items()):
        print(f"  {name:<12} " + "  ".join(f"{k}={v}" for k, v in sorted(per.items())))
    if r.get("interrupted"):
        print("(interrupted)")


def _us(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="trike controller", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
