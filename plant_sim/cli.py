"""``trike plant``: the plant (vehicle, sensors, brake unit) as a CAN node."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

EPILOG = """\
examples:
  # plant on SocketCAN, real time, the paper's double lane change at 13.9 m/s
  trike plant --interface socketcan --channel vcan0 --maneuver dlc

  # lock-step with an RCU in another process (advances only when its BrakeCmd is in)
  trike plant -i socketcan -c vcan0 --clock lockstep --maneuver fishhook --amplitude 6

  # the loaded vehicle with the CoG off-centre, ISO 3888-1 driver, summary as JSON
  trike plant -i socketcan -c vcan0 --vehicle loaded_offset_cog --maneuver iso3888-1 --json

  # a steering profile from a file (time s, delta deg)
  trike plant -i socketcan -c vcan0 --maneuver csv:steer.csv --duration 8

manoeuvres: dlc, iso3888-1, fishhook, step-steer, sine-dwell, ramp-steer, constant, csv:FILE
(amplitude in degrees at the road wheel, + = left). Vehicles: a TOML path or a bundled
name (paper_table1, loaded_offset_cog). Frames: Steering, Imu, WheelSpeeds, BrakeStatus,
PlantTruthA/B/C and Sync every 10 ms, SecOcSync every 100 ms; consumes BrakeCmd.
The brake unit authenticates every BrakeCmd with the SecOC key (--key, the vehicle TOML's
[secoc] key_file, or $TRIKE_SECOC_KEY; trike keygen PATH makes one); without one the plant
does not start. --trip is its SecOC trip counter (a real unit counts its power-ups).
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from dbc.bus import add_bus_arguments
    from dbc.secoc import add_key_argument

    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    add_bus_arguments(parser)
    add_key_argument(parser)
    parser.add_argument("--trip", type=int, default=1, metavar="N",
                        help="the brake unit's SecOC trip counter, 0..65535 (default: 1)")
    g = parser.add_argument_group("plant")
    g.add_argument("--vehicle", default=None,
                   help="vehicle TOML file or bundled name (default: paper_table1)")
    g.add_argument("--mu", type=float, default=None,
                   help="road friction coefficient, 0.1-1.5, instead of the vehicle's [tire] mu")
    g.add_argument("--maneuver", "-m", default="dlc", help="steering manoeuvre (default: dlc)")
    g.add_argument("--speed", type=float, default=13.9, help="initial speed, m/s (default: 13.9)")
    g.add_argument("--amplitude", type=float, default=None,
                   help="steer amplitude, deg at the road wheel, signed (default: the manoeuvre's)")
    g.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the manoeuvre's)")
    g.add_argument("--seed", type=int, default=0, help="sensor noise seed (default: 0)")
    g.add_argument("--clock", choices=("real", "lockstep"), default="real",
                   help="real: wall-clock 100 Hz; lockstep: wait for the RCU's BrakeCmd each Sync")
    g.add_argument("--lockstep-timeout", type=float, default=None, metavar="S",
                   help="lock-step: wall seconds without the RCU's BrakeCmd after which the run fails "
                        "(the controller is gone; a slow one only makes the run slower; default: 60)")
    g.add_argument("--rate", type=float, default=100.0,
                   help="control rate in Hz: one Sync per period (default: 100)")
    g.add_argument("--json", action="store_true", help="print the run summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    from dbc.bus import open_bus
    from dbc.codec import load_contract
    from dbc.secoc import node_key

    from .maneuvers import make_maneuver
    from .node import run_plant
    from .params import load_vehicle

    from .node import LOCKSTEP_TIMEOUT_S, LockstepStalled

    timeout = LOCKSTEP_TIMEOUT_S if args.lockstep_timeout is None else args.lockstep_timeout
    if not timeout > 0:   # also NaN
        raise ValueError(f"--lockstep-timeout {args.lockstep_timeout}: must be > 0 s")
    vehicle = load_vehicle(args.vehicle, args.mu)
    if not 0 <= args.trip <= 0xFFFF:
        raise ValueError(f"--trip {args.trip}: must be 0..65535")
    key = node_key(args.key, vehicle.source if vehicle.source.endswith(".toml") else None)
    maneuver = make_maneuver(args.maneuver, amplitude_deg=args.amplitude, speed=args.speed,
                             duration=args.duration)
    contract = load_contract()
    kw = {}
    if (args.interface or "virtual") == "virtual":
        kw["preserve_timestamps"] = True   # frame timestamps are simulated time
    bus = open_bus(args.interface, args.channel, consumed_ids=contract.ids(["BrakeCmd"]),
                   bitrate=getattr(args, "bitrate", None), **kw)
    if not args.json:
        print(f"trike plant: bus {bus.trike_bus.describe()}", file=sys.stderr)
    stop = threading.Event()   # Ctrl-C / SIGINT ends the run at the next tick, with its summary
    old = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        res = run_plant(bus, vehicle, maneuver, seed=args.seed, clock=args.clock,
                        duration=maneuver.duration, lockstep_timeout=timeout, stop=stop,
                        control_period=1.0 / args.rate, on_wait=_brake_cmd_wait_hint(), key=key, trip=args.trip)
    except LockstepStalled as exc:
        print(f"trike plant: {exc}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGINT, old)
        bus.shutdown()
    if hasattr(bus, "kernel_filter"):
        res["receive_filter"] = bus.kernel_filter
    if args.json:
        json.dump(res, sys.stdout, default=str)
        sys.stdout.write("\n")
    else:
        st = res["stats"]
        print(f"trike plant: {res['maneuver']} {res['amplitude_deg']:+.2f} deg at {res['speed']:.1f} m/s, "
              f"{res['vehicle']}, {res['clock']} clock: {res['outcome']}")
        print(f"  simulated {res['sim_time']:.2f} s in {res['wall_time']:.2f} s "
              f"(x{res['real_time_factor']:.2f}), overruns {res['overruns']}")
        print(f"  peak |RI| {st['max_abs_ri']:.3f}, lift time {st['lift_time_total']:.3f} s, "
              f"max wheel lift {100 * st['max_lift_height']:.1f} cm; BrakeCmd accepted "
              f"{res['brake_unit']['accepted']}, rejected {res['brake_unit']['rejected']}, "
              f"timeouts {res['brake_unit']['timeouts']}")
    return 0


def _brake_cmd_wait_hint():
    """An ``on_wait`` that says once per wait of over 2 s why the plant is not moving."""
    told = [False]

    def hint(waited_s: float) -> None:
        if waited_s < 2.0:
            told[0] = False
        elif not told[0]:
            told[0] = True
            print("trike plant: lock-step is waiting for the RCU's BrakeCmd (start trike controller "
                  "--clock sync on this bus)", file=sys.stderr)
    return hint
