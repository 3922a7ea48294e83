"""``trike sim``: one closed-loop run in simulated time on the virtual bus."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from firmware_py.control_laws import LAW_NAMES

METRIC_ROWS = [
    ("peak_abs_ri_true", "peak |RI| true", "{:.3f}"),
    ("peak_abs_ri_est", "peak |RI| estimated", "{:.3f}"),
    ("ri_rmse", "RI RMSE (on ground)", "{:.3f}"),
    ("beta_rmse_rad", "beta RMSE [deg]", "deg"),
    ("wheel_lift_s", "wheel lifted [s]", "{:.2f}"),
    ("lift_ay_mps2", "a_y at first lift [m/s^2]", "{:.2f}"),
    ("rolled_over", "rolled over", "{}"),
    ("min_speed_mps", "min speed [m/s]", "{:.2f}"),
    ("max_brake_bar", "peak brake pressure [bar]", "{:.1f}"),
    ("brake_work_bar_s", "brake work [bar*s]", "{:.1f}"),
    ("max_lateral_deviation_m", "max lateral deviation [m]", "{:.2f}"),
    ("deadline_misses", "deadline misses", "{}"),
    ("frames_rejected", "frames rejected", "{}"),
]


def format_value(v, fmt: str) -> str:
    if v is None:
        return "-"
    if fmt == "deg":
        return f"{v * 57.29577951308232:.2f}"
    return fmt.format(v)


def add_mu_argument(g) -> None:
    """``--mu``: the road's friction in place of the vehicle's ``[tire] mu`` (plant only: the
    RCU's calibration keeps its own figure, as a real one would on an unknown road)."""
    g.add_argument("--mu", type=float, default=None,
                   help="road friction coefficient, 0.1-1.5, instead of the vehicle's [tire] mu "
                        "(the RCU's calibration is not told)")


def add_sim_arguments(parser: argparse.ArgumentParser, law: bool = True) -> None:
    g = parser.add_argument_group("run")
    g.add_argument("--maneuver", "-m", default="dlc",
                   help="dlc, iso3888-1, fishhook, step-steer, sine-dwell, ramp-steer, constant, csv:FILE (default dlc)")
    g.add_argument("--speed", type=float, default=13.9, help="initial speed in m/s (default 13.9, the paper's)")
    g.add_argument("--amplitude", type=float, default=None,
                   help="steering amplitude in degrees at the road wheel, + = left (default: the manoeuvre's)")
    g.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the manoeuvre's)")
    g.add_argument("--vehicle", type=Path, default=None, help="plant vehicle TOML (default paper_table1)")
    g.add_argument("--calibration", type=Path, default=None, help="RCU calibration TOML (default paper_table1)")
    add_mu_argument(g)
    if law:
        g.add_argument("--law", choices=LAW_NAMES, default="paper", help="control law (default paper)")
    g.add_argument("--rate", type=float, default=100.0, help="control rate in Hz, 50-1000 (default 100)")
    g.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    g.add_argument("--physics-dt", type=float, default=0.001, metavar="SECONDS",
                   help="plant RK4 step in s, at most 1 ms and a divisor of the control period (default 0.001)")
    from dbc.secoc import add_key_argument
    add_key_argument(g)


def sim_key(args: argparse.Namespace, prog: str):
    """The run's SecOC key: ``--key``, ``$TRIKE_SECOC_KEY``, else a random one for this run
    (said on stderr when the command has succeeded: its frames' MAC bytes are then not
    reproducible; a command that fails on a bad input says only that)."""
    from dbc.secoc import RANDOM_KEY_NOTE, run_key

    from tools.cli_args import notice_after_success
    key, random_key = run_key(getattr(args, "key", None))
    if random_key:
        notice_after_success(f"{prog}: {RANDOM_KEY_NOTE}")
    return key


def config_from_args(args: argparse.Namespace, law: str | None = None, prog: str = "trike sim"):
    """The :class:`tools.bench.closed_loop.SimConfig` the options describe."""
    from tools.bench.closed_loop import SimConfig   # late: `trike sim --help` needs no CAN stack

    return SimConfig(maneuver=args.maneuver, speed=args.speed, amplitude_deg=args.amplitude,
                     duration=args.duration, vehicle=args.vehicle, calibration=args.calibration,
                     law=law or args.law, rate_hz=args.rate, seed=args.seed, mu=args.mu,
                     physics_dt=getattr(args, "physics_dt", 0.001), key=sim_key(args, prog))


def public_config(cfg: SimConfig) -> dict:
    """The config as a report shows it: paths as text, the key never (only that there is one)."""
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(cfg).items() if k != "key"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = """examples:
  trike sim                                     # paper law, dlc at 13.9 m/s, Table I
  trike sim --law off --json                    # uncontrolled: does a wheel lift?
  trike sim --law threshold --maneuver fishhook --speed 12 --plot fishhook.png
  trike sim --vehicle plant_sim/vehicles/loaded_offset_cog.toml --calibration loaded_offset_cog --law threshold
  trike sim --seed 3 --key my.key --log run.log # same seed and key -> same log, byte for byte

JSON keys: peak_abs_ri_true, peak_abs_ri_est, ri_rmse, beta_rmse_rad, wheel_lift_s, lift_ay_mps2,
rolled_over, min_speed_mps, max_brake_bar, max_brake_demand_bar, brake_work_bar_s,
max_lateral_deviation_m (from the law=off path), deadline_misses, frames_rejected, frames, outcome, config."""
    add_sim_arguments(parser)
    o = parser.add_argument_group("output")
    o.add_argument("--log", type=Path, default=None, help="write every frame as a candump -L log")
    o.add_argument("--plot", type=Path, default=None, help="write a PNG of steering, RI, loads and pressures")
    o.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def run(args: argparse.Namespace) -> int:
    from tools.bench.closed_loop import run_with_reference
    from tools.cli_args import atomic_output, output_file

    cfg = config_from_args(args)
    from dbc.clock import check_control_rate
    check_control_rate(cfg.rate_hz, "--rate")
    if args.log:
        output_file(args.log, "--log")
    if args.plot:
        output_file(args.plot, "--plot")
    res, _ = run_with_reference(cfg)
    if args.log:
        from tools.logs.logio import write_candump
        with atomic_output(args.log) as tmp:
            write_candump(tmp, res.frames)
    if args.plot:
        from tools.bench.figures import plot_run
        with atomic_output(args.plot) as tmp:
            plot_run(res.series, tmp, title=f"{cfg.maneuver} at {cfg.speed} m/s, law {cfg.law}")
    out = dict(res.metrics)
    out["config"] = public_config(cfg)
    if args.json:
        json.dump(out, sys.stdout)
        print()
    else:
        print(f"trike sim: {cfg.maneuver} at {cfg.speed} m/s, law {cfg.law}, seed {cfg.seed}: {res.outcome}")
        for key, label, fmt in METRIC_ROWS:
            print(f"  {label:<30} {format_value(res.metrics.get(key), fmt)}")
        if args.log:
            print(f"  log: {args.log}")
    return 0
