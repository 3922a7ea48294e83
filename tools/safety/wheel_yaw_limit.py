"""What limits the wheel-speed yaw witness (W1) in a manoeuvre: its systematic error, measured.

W1 is a kinematic identity, r = (v_rr - v_rl) / b, up to each rear wheel's longitudinal
slip kappa_i (and rolling radius: the plant's is rigid). This measures, on the plant's
*true* wheel speeds and yaw rate (no sensor noise: the noise part of a band is derived in
``firmware_py/redundancy.py``), low-passed like the monitor's residuals (tau =
``redundancy_filter_time``), over the cycles in which both rear brakes were released
(< ``wheel_yaw_pressure_max_bar``) for ``wheel_yaw_settle_time`` and before any wheel lifted,
binned by |RI| (true, eq. 19):

- **W1**, both rear wheels;
- **W1o**, the loaded rear wheel and the front wheel, whose speed along its plane gives the
  body's forward speed at the front contact, v_x - r y_f = v_f cos(delta - alpha_f) / cos(alpha_f)
  (alpha_f from the calibration's linear front tyre, y_f = (b_l - b_r)/2), so
  r = (v_x,f (1 + kappa_0) - v_rl) / (b/2) (left) or (v_rr - v_x,f (1 + kappa_0)) / (b/2)
  (right); kappa_0 the rear-minus-front slip measured at the start (|RI| < 0.3);
- **predicted** W1 error from the drive slip on the unequal loads: with the same drive force
  on both rear wheels and a slip stiffness in proportion to the load, kappa_i = kappa_r / (2 s_i)
  (s_l = b_r/b + RI/2, s_r = 1 - s_l), so r - r_w = v (kappa_l - kappa_r) / b; kappa_r, the rear
  wheels' slip at equal loads, is the measured rear-minus-front slip at the start plus the
  front's own (rolling-resistance) slip, -f_r / (B_x C_x mu) of the plant's tyre.

    python -m tools.safety.wheel_yaw_limit off,predictive [--speed 13.9] [--mu 0.5] [--maneuver dlc]

prints one row per law: the largest |error| per |RI| bin (rad/s). docs/safety.md (SG7, "W1
through the manoeuvre") has the table and the derivation.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field

from firmware_py.calibration import load_calibration
from plant_sim.params import load_vehicle
from plant_sim.simulation import Truth
from tools.bench.closed_loop import SimConfig, run_closed_loop

RI_BINS = (0.3, 0.5, 0.7, 0.9, 1.0)     # upper edges of the |RI| bins


@dataclass
class Limit:
    """Largest low-passed |error| (rad/s) per |RI| bin (nan: no quiet cycle in that bin)."""

    w1: list[float] = field(default_factory=lambda: [math.nan] * len(RI_BINS))
    w1o: list[float] = field(default_factory=lambda: [math.nan] * len(RI_BINS))
    predicted: list[float] = field(default_factory=lambda: [math.nan] * len(RI_BINS))
    outcome: str = ""

    def add(self, which: str, ri: float, err: float) -> None:
        k = next((i for i, edge in enumerate(RI_BINS) if abs(ri) < edge), None)
        if k is not None:
            row = getattr(self, which)
            row[k] = abs(err) if math.isnan(row[k]) else max(row[k], abs(err))


class _Meter:
    """Per tick: the witnesses' systematic errors from the plant's truth (module docstring)."""

    def __init__(self, period: float, front_slip: float) -> None:
        cal = load_calibration()    # Table I, as the run
        self.p, vc = cal.vehicle, cal.validation
        self.a = min(1.0, period / vc.redundancy_filter_time)
        self.p_max, self.settle = vc.wheel_yaw_pressure_max_bar, vc.wheel_yaw_settle_time
        self.front_slip = front_slip
        self.kappa0: float | None = None
        self.f = [0.0, 0.0, 0.0]
        self.since: float | None = None
        self.lifted = False
        self.out = Limit()

    def tick(self, tr: Truth) -> None:
        p = self.p
        b, y_f = p.b_l + p.b_r, 0.5 * (p.b_l - p.b_r)
        if tr.lift_left or tr.lift_right:
            self.lifted = True
        released = max(tr.pressure_left, tr.pressure_right) < self.p_max
        self.since = (self.since if self.since is not None else tr.t) if released else None
        quiet = self.since is not None and tr.t - self.since >= self.settle - 1e-9 and not self.lifted
        if not quiet or tr.wheel_speed_front < 1.0:
            self.f = [0.0, 0.0, 0.0]
            return
        alpha_f = p.m * tr.ay * p.l_r / (p.l * p.C_alpha_f)
        vxf = tr.wheel_speed_front * math.cos(tr.delta - alpha_f) / math.cos(alpha_f)
        if self.kappa0 is None:
            if abs(tr.ri) < 0.3:
                self.kappa0 = (0.5 * (tr.wheel_speed_rl + tr.wheel_speed_rr) - vxf) / vxf
            return
        s_l = min(0.95, max(0.05, p.b_r / b + 0.5 * tr.ri))
        vref = vxf * (1.0 + self.kappa0)
        r_o = (vref - tr.wheel_speed_rl) / (p.b_l - y_f) if s_l >= 0.5 else (tr.wheel_speed_rr - vref) / (p.b_r + y_f)
        kappa_r = self.kappa0 - self.front_slip   # kappa0 = kappa_r - kappa_f, kappa_f = -f_r / (B_x C_x mu)
        pred = vxf * kappa_r * (0.5 / s_l - 0.5 / (1.0 - s_l)) / b
        errs = (tr.yaw_rate - (tr.wheel_speed_rr - tr.wheel_speed_rl) / b, tr.yaw_rate - r_o, pred)
        for i, e in enumerate(errs):
            self.f[i] += self.a * (e - self.f[i])
        for which, x in zip(("w1", "w1o", "predicted"), self.f):
            self.out.add(which, tr.ri, x)


def measure(law: str, speed: float, maneuver: str, amplitude_deg: float | None, mu: float | None,
            seed: int = 3) -> Limit:
    """One fault-free closed-loop run (Table I, its calibration) and its witnesses' systematic errors."""
    cfg = SimConfig(maneuver=maneuver, law=law, amplitude_deg=amplitude_deg, speed=speed, duration=3.0,
                    seed=seed, mu=mu)
    tire = load_vehicle(None).tire
    friction = mu if mu is not None else tire.mu
    meter = _Meter(1.0 / cfg.rate_hz, tire.rolling_resistance / (tire.B_x * tire.C_x * friction))
    res = run_closed_loop(cfg, on_tick=lambda plant, rcu, k: meter.tick(plant.truth))
    meter.out.outcome = res.outcome
    return meter.out


def _row(xs: list[float]) -> str:
    return " ".join("   -  " if math.isnan(x) else f"{x:6.3f}" for x in xs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.safety.wheel_yaw_limit", description=__doc__.split("\n")[0])
    ap.add_argument("laws", help="comma-separated laws, e.g. off,predictive")
    ap.add_argument("--speed", type=float, default=13.9, help="m/s (default 13.9)")
    ap.add_argument("--maneuver", default="dlc", help="dlc (default), fishhook, step-steer, ...")
    ap.add_argument("--amplitude", type=float, default=None, help="steering amplitude, deg (default: the manoeuvre's)")
    ap.add_argument("--mu", type=float, default=None, help="road friction (default: the vehicle file's)")
    args = ap.parse_args(argv)
    from tools.cli_args import laws_or_none
    if (laws := laws_or_none(args.laws, "wheel_yaw_limit")) is None:
        return 2
    if not args.speed > 0.0:
        print(f"wheel_yaw_limit: --speed {args.speed} must be positive (m/s)", file=sys.stderr)
        return 2
    try:
        rows = [(law, measure(law, args.speed, args.maneuver, args.amplitude, args.mu)) for law in laws]
    except ValueError as exc:    # a manoeuvre or friction the simulator refuses
        print(f"wheel_yaw_limit: {exc}", file=sys.stderr)
        return 2
    edges = " ".join(f"<{e:<5}" for e in RI_BINS)
    print(f"|RI| bins      {edges}   (rad/s, low-passed, largest |error|)")
    for law, m in rows:
        print(f"{law:10s} W1   {_row(m.w1)}   {m.outcome}")
        print(f"{'':10s} W1o  {_row(m.w1o)}")
        print(f"{'':10s} pred {_row(m.predicted)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
