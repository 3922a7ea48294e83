"""SG5 over a fault-free envelope grid: no false detection in any case.

Every law x speed x manoeuvre x vehicle, closed loop, no fault: any DEGRADED or FAILSAFE
mode or fault bit (the low-speed state aside) after start-up is a false detection. The
fishhook and step-steer amplitudes are given at 13.9 m/s and scaled by (13.9/v)^2 (the
same lateral acceleration at every speed: up to rollover amplitudes); the dlc follows its
path; the FMVSS 126 sine with dwell runs at its default amplitude (11.7 deg). Vehicles: Table I, the offset-CoG trike (with its own calibration), Table I on a
mu = 0.5 road.

    python -m tools.safety.sg5_envelope off,paper,threshold,predictive

prints one line per run (``ok`` or ``FALSE`` with the time, mode and the RCU's reasons)
and the count; exit status 1 when any run had a false detection.
"""
from __future__ import annotations

import argparse
import itertools
import sys
from dataclasses import dataclass
from pathlib import Path

from tools.bench.closed_loop import SimConfig, run_closed_loop
from tools.safety.safety_goals import LOW_SPEED_BIT

SPEEDS = (8.0, 13.9, 20.0)
REFERENCE_SPEED = 13.9
MANOEUVRES = (("dlc", None), ("dlc", 4.5), ("fishhook", 3.0), ("fishhook", 5.0),
              ("step-steer", 2.0), ("step-steer", 3.5), ("sine-dwell", None))
_OFFSET = (Path("plant_sim/vehicles/loaded_offset_cog.toml"), Path("firmware_py/calibration/loaded_offset_cog.toml"))
VEHICLES = (("table1", None, None, None), ("offset", *_OFFSET, None), ("mu0.5", None, None, 0.5))


@dataclass(frozen=True)
class EnvelopeCase:
    law: str
    speed: float
    maneuver: str
    amplitude_deg: float | None
    vehicle: str
    vehicle_file: Path | None
    calibration: Path | None
    mu: float | None

    def config(self, seed: int) -> SimConfig:
        return SimConfig(maneuver=self.maneuver, law=self.law, amplitude_deg=self.amplitude_deg, speed=self.speed,
                         duration=3.0, seed=seed, vehicle=self.vehicle_file, calibration=self.calibration, mu=self.mu)


def scaled_amplitude(maneuver: str, amplitude_deg: float | None, speed: float) -> float | None:
    """The same lateral acceleration as ``amplitude_deg`` at 13.9 m/s (a_y ~ v^2 delta / l)."""
    if maneuver == "dlc" or amplitude_deg is None:
        return amplitude_deg
    return round(amplitude_deg * (REFERENCE_SPEED / speed) ** 2, 2)


def grid(laws: list[str]) -> list[EnvelopeCase]:
    return [EnvelopeCase(law, v, man, scaled_amplitude(man, amp, v), name, veh, cal, mu)
            for law, v, (man, amp), (name, veh, cal, mu) in itertools.product(laws, SPEEDS, MANOEUVRES, VEHICLES)]


def first_detection(case: EnvelopeCase, seed: int = 3) -> tuple[dict, str]:
    """The first false detection of a fault-free run ({} if none) and the run's outcome."""
    first: dict = {}

    def tick(plant, rcu, k: int) -> None:
        if first or k < 5:
            return
        if rcu.mode.name in ("DEGRADED", "FAILSAFE") or (rcu.fault_bits & ~LOW_SPEED_BIT):
            first.update(t=k * rcu.period, mode=rcu.mode.name, bits=rcu.fault_bits, why="; ".join(rcu.reasons))
    res = run_closed_loop(case.config(seed), on_tick=tick)
    return first, res.outcome


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.safety.sg5_envelope", description=__doc__.split("\n")[0])
    ap.add_argument("laws", help="comma-separated laws, e.g. off,paper,threshold,predictive")
    ap.add_argument("--seed", type=int, default=3, help="sensor-noise seed (default 3)")
    args = ap.parse_args(argv)
    from tools.cli_args import laws_or_none
    if (laws := laws_or_none(args.laws, "sg5_envelope")) is None:
        return 2
    cases, bad = grid(laws), 0
    for c in cases:
        first, outcome = first_detection(c, args.seed)
        bad += bool(first)
        head = f"{'FALSE' if first else 'ok   '} {c.law:10s} v={c.speed:4.1f} {c.maneuver:10s} amp={c.amplitude_deg} {c.vehicle:6s} {outcome}"
        print(head + (f": t={first['t']:.2f} {first['mode']} bits=0x{first['bits']:04X} {first['why']}" if first else ""),
              flush=True)
    print(f"{len(cases)} runs, {bad} with a false detection")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
