"""The physical limit of rear-brake rollover mitigation: an oracle that knows the manoeuvre.

No RCU, no bus: the plant itself (:class:`plant_sim.simulation.Plant`) is run with a
rear-brake *schedule* decided in advance, and scipy searches the schedule. A schedule
is one rectangular pressure pulse per rear wheel -- (onset s, level bar, duration s) --
the demand the brake hydraulics then follow (dead time, lag, rate limit); ``--pulses 2``
gives each wheel two such pulses (overlapping pulses: the higher level). Two forms:

- ``preview``: a pulse may start at any time, even before the steering input does;
- ``causal``: no pulse before the steering input starts (the first instant with
  delta != 0), which is all an RCU can know.

Two questions, at a speed v0:

- **lowest peak |RI|** at a given amplitude, with the speed loss ``v0 - min speed`` at
  most ``speed_loss_max`` (3 m/s): minimise ``J = peak |RI| + lift time (s) +
  10 max(0, v0 - v_min - speed_loss_max)`` (a lifted run has peak |RI| = 1; its lift
  time orders such runs);
- **best onset amplitude**, for a *target*: ``lift`` -- the largest amplitude at which
  some schedule within that speed loss keeps every wheel down; ``rollover`` -- the
  largest at which some schedule within that speed loss prevents the rollover (a lift
  allowed). By bisection on the amplitude with the same search inside; the search at
  one amplitude stops at the first schedule that holds (the question is only whether
  one exists), which makes the bisection a few times cheaper than the peak search.

The search is Nelder-Mead (``scipy.optimize.minimize``, bounded) from starts placed from
the open-loop run (each wheel's pulse ends where its side's |RI| first peaks); it is
deterministic. It is a local search over a few parameters, so its figures are lower
bounds of the true limit (a better schedule may exist), upper bounds of what a causal
controller can reach only in the causal form.

    python -m tools.bench.oracle --speeds 8,13.9,20 --json
    python -m tools.bench.oracle --maneuver fishhook --forms causal --targets lift,rollover --no-peak
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

FORMS = ("preview", "causal")
TARGETS = ("lift", "rollover")  # what a schedule must prevent for an amplitude to be held
CONTROL_PERIOD = 0.01          # s, the demand is updated at the RCU's default rate
PARAMS_PER_WHEEL = 3           # onset s, level bar, duration s
SECOND_PULSE_BAR = 4.0         # a later pulse's level in the second start of a multi-pulse search


@dataclass(frozen=True)
class Case:
    """One manoeuvre at one speed and amplitude on one plant vehicle."""

    maneuver: str = "dlc"
    speed: float = 13.9
    amplitude_deg: float = 3.5
    vehicle: str | None = None
    speed_loss_max: float = 3.0
    level_max_bar: float = 40.0


@dataclass(frozen=True)
class Outcome:
    peak_abs_ri: float
    lift_time_s: float
    rolled_over: bool
    min_speed_mps: float
    brake_work_bar_s: float

    @property
    def lifted(self) -> bool:
        return self.lift_time_s > 0 or self.rolled_over


@dataclass
class Schedule:
    """(onset s, level bar, duration s) for the left and the right rear wheel; with n
    pulses per wheel each side holds 3 n numbers, pulse after pulse."""

    left: tuple[float, ...] = (0.0, 0.0, 0.0)
    right: tuple[float, ...] = (0.0, 0.0, 0.0)

    @staticmethod
    def _level(pulses: tuple[float, ...], t: float) -> float:
        return max((pulses[i + 1] for i in range(0, len(pulses), PARAMS_PER_WHEEL)
                    if pulses[i] <= t < pulses[i] + pulses[i + 2]), default=0.0)

    def demand(self, t: float) -> tuple[float, float]:
        return self._level(self.left, t), self._level(self.right, t)

    def as_vector(self) -> list[float]:
        return [*self.left, *self.right]

    @classmethod
    def from_vector(cls, x: Sequence[float], pulses: int = 1) -> "Schedule":
        n = PARAMS_PER_WHEEL * pulses
        return cls(tuple(float(v) for v in x[:n]), tuple(float(v) for v in x[n:2 * n]))


def _maneuver(case: Case):
    from plant_sim.maneuvers import make_maneuver

    return make_maneuver(case.maneuver, amplitude_deg=case.amplitude_deg, speed=case.speed)


def steering_start(case: Case, step: float = 0.001) -> float:
    """First time (s) the manoeuvre's steering is non-zero: the causal bound on onsets."""
    m = _maneuver(case)
    n = int(m.duration / step)
    return next((k * step for k in range(n) if m.delta(k * step) != 0.0), m.duration)


def evaluate(case: Case, schedule: Schedule) -> Outcome:
    """Run the plant open loop with ``schedule`` to the manoeuvre's end (or rollover)."""
    from plant_sim.simulation import Plant

    m = _maneuver(case)
    plant = Plant(case.vehicle, m, seed=0)
    v_min, work = plant.speed, 0.0
    for k in range(int(round(m.duration / CONTROL_PERIOD))):
        plant.apply_brake_demand(*schedule.demand(k * CONTROL_PERIOD))
        plant.step(CONTROL_PERIOD)
        v_min = min(v_min, plant.speed)
        work += (plant.brakes.left + plant.brakes.right) * CONTROL_PERIOD
        if plant.rolled_over:
            break
    st = plant.stats
    return Outcome(st["max_abs_ri"], st["lift_time_total"], plant.rolled_over, v_min, work)


def holds(case: Case, out: Outcome, target: str) -> bool:
    """The run meets ``target`` (no lift | no rollover) within the speed loss."""
    if target not in TARGETS:
        raise ValueError(f"target {target!r}: choose {', '.join(TARGETS)}")
    failed = out.lifted if target == "lift" else out.rolled_over
    return not failed and case.speed - out.min_speed_mps <= case.speed_loss_max + 1e-9


class _Held(Exception):
    """Raised inside the search to stop it at the first schedule that holds."""


def cost(case: Case, out: Outcome) -> float:
    """J of the module docstring (lower is better)."""
    excess = max(0.0, case.speed - out.min_speed_mps - case.speed_loss_max)
    return out.peak_abs_ri + out.lift_time_s + (5.0 if out.rolled_over else 0.0) + 10.0 * excess


def _side_peaks(case: Case) -> dict[int, list[float]]:
    """Times of the |RI| peaks (above 0.3, then down by 0.1) on each side in the
    open-loop run (+1: RI > 0), in order; a side's last rise counts if the run ends in it,
    and a side never past 0.3 gets the time of its largest |RI|."""
    from plant_sim.simulation import Plant

    m = _maneuver(case)
    plant = Plant(case.vehicle, m, seed=0)
    peaks: dict[int, list[float]] = {1: [], -1: []}
    best: dict[int, tuple[float, float]] = {}      # the side's rise under way: (|RI|, t)
    done: set[int] = set()                         # sides whose last rise has peaked
    for k in range(int(round(m.duration / CONTROL_PERIOD))):
        plant.step(CONTROL_PERIOD)
        if plant.rolled_over:
            break
        ri = plant.truth().ri
        side = 1 if ri > 0 else -1
        done.discard(-side)                        # the other side's load has gone: it may rise again
        if side in done:
            continue
        b = best.get(side, (0.0, 0.0))
        if abs(ri) > b[0]:
            best[side] = (abs(ri), plant.t)
        elif abs(ri) < b[0] - 0.1 and b[0] > 0.3:
            peaks[side].append(b[1])
            del best[side]
            done.add(side)
    for side, (a, t) in best.items():
        if a > 0.3 or not peaks[side]:     # a side never loaded past 0.3: its largest |RI| (as before)
            peaks[side].append(t)
    return peaks


def _first_peaks(case: Case) -> dict[int, float]:
    """Time of the first |RI| peak on each side in the open-loop run (+1: RI > 0)."""
    return {side: ts[0] for side, ts in _side_peaks(case).items() if ts}


def _bounds(case: Case, form: str, t0: float, t_end: float, pulses: int = 1) -> list[tuple[float, float]]:
    lo = t0 if form == "causal" else 0.0
    one = [(lo, t_end), (0.0, case.level_max_bar), (0.0, 2.0)]
    return one * (2 * pulses)


def _starts(case: Case, form: str, t0: float, pulses: int = 1) -> list[list[float]]:
    """Initial schedules: each wheel's i-th pulse ends at the i-th peak of the side it
    loads (RI > 0: load on the left wheel), two lengths and two levels; a pulse with no
    such peak starts 0.5 s after the wheel's previous one, once at level 0 (the search
    from the one-pulse start) and once at ``SECOND_PULSE_BAR``."""
    peaks = _side_peaks(case)
    lo = t0 if form == "causal" else 0.0
    starts = []
    for dur, lvl in ((0.3, 6.0), (0.6, 4.0)):
        for spare in ((0.0, SECOND_PULSE_BAR) if pulses > 1 else (0.0,)):
            x = []
            for side in (+1, -1):               # left wheel is the loaded one when RI > 0
                t_prev = t0
                for i in range(pulses):
                    ts = peaks.get(side, [])
                    if i < len(ts):
                        t_pk, level = ts[i], lvl
                    else:
                        t_pk, level = (t0 + 0.5 if i == 0 else t_prev + 0.5 + dur + 0.2), (lvl if i == 0 else spare)
                    x += [max(lo, t_pk - dur - 0.2), level, dur]
                    t_prev = t_pk
            starts.append(x)
    return starts


@dataclass
class Best:
    schedule: Schedule
    outcome: Outcome
    cost: float
    evaluations: int = 0


def optimise(case: Case, form: str, max_evaluations: int = 150, stop_at: str | None = None,
             pulses: int = 1) -> Best:
    """Best schedule for ``case`` in ``form`` (preview | causal): Nelder-Mead from each start,
    ``pulses`` per wheel. ``stop_at`` (a target): stop at the first schedule that holds it."""
    from scipy.optimize import minimize

    if form not in FORMS:
        raise ValueError(f"form {form!r}: choose {', '.join(FORMS)}")
    t0 = steering_start(case)
    t_end = _maneuver(case).duration
    bounds = _bounds(case, form, t0, t_end, pulses)
    none = Schedule()
    out0 = evaluate(case, none)
    best = Best(none, out0, cost(case, out0), 1)
    if stop_at and holds(case, out0, stop_at):
        return best

    def f(x) -> float:
        s = Schedule.from_vector(x, pulses)
        o = evaluate(case, s)
        best.evaluations += 1
        c = cost(case, o)
        if c < best.cost:
            best.schedule, best.outcome, best.cost = s, o, c
        if stop_at and holds(case, o, stop_at):
            best.schedule, best.outcome, best.cost = s, o, c
            raise _Held
        return c

    try:
        for x0 in _starts(case, form, t0, pulses):
            x0 = [min(max(v, lo), hi) for v, (lo, hi) in zip(x0, bounds)]
            minimize(f, x0, method="Nelder-Mead", bounds=bounds,
                     options={"maxfev": max_evaluations // 2, "xatol": 0.005, "fatol": 1e-4,
                              "initial_simplex": _simplex(x0, bounds)})
    except _Held:
        pass
    return best


def _simplex(x0: list[float], bounds: list[tuple[float, float]]) -> list[list[float]]:
    """A first simplex with steps of a physical size: 0.1 s, 2 bar, 0.1 s."""
    steps = [0.1, 2.0, 0.1] * (len(x0) // PARAMS_PER_WHEEL)
    pts = [list(x0)]
    for i, d in enumerate(steps):
        x = list(x0)
        lo, hi = bounds[i]
        x[i] = x[i] + d if x[i] + d <= hi else x[i] - d
        x[i] = min(max(x[i], lo), hi)
        pts.append(x)
    return pts


def open_loop_onset(case: Case, lo: float = 0.5, hi: float = 30.0, tol: float = 0.02,
                    target: str = "lift") -> float:
    """Smallest amplitude (deg) at which the uncontrolled plant lifts a wheel (``target``
    lift) or rolls over (rollover)."""
    def fails(a: float) -> bool:
        return not holds(_with(case, amplitude_deg=a), evaluate(_with(case, amplitude_deg=a), Schedule()), target)
    return _bisect(fails, lo, hi, tol)


def limit_onset(case: Case, form: str, lo: float, hi: float, tol: float = 0.05,
                max_evaluations: int = 80, target: str = "lift", pulses: int = 1) -> tuple[float, Best | None]:
    """Smallest amplitude (deg) at which no schedule found holds ``target``: the limit's
    onset (bisection; at ``lo`` some schedule must hold, e.g. the open-loop onset)."""
    found: dict[float, Best] = {}

    def fails(a: float) -> bool:
        c = _with(case, amplitude_deg=a)
        b = optimise(c, form, max_evaluations, stop_at=target, pulses=pulses)
        found[a] = b
        return not holds(c, b.outcome, target)
    a = _bisect(fails, lo, hi, tol)
    held = [x for x, b in found.items() if x < a and holds(_with(case, amplitude_deg=x), b.outcome, target)]
    return a, (found[max(held)] if held else None)


def lift_onset(case: Case, form: str, lo: float, hi: float, tol: float = 0.05,
               max_evaluations: int = 80) -> tuple[float, Best | None]:
    """Largest amplitude (deg) some schedule keeps every wheel down at: ``limit_onset``
    for the lift."""
    return limit_onset(case, form, lo, hi, tol, max_evaluations, "lift")


def _with(case: Case, **kw) -> Case:
    return Case(**{**asdict(case), **kw})


def _bisect(fails, lo: float, hi: float, tol: float) -> float:
    """Smallest x in [lo, hi] with fails(x), to ``tol`` (hi if none fails at hi)."""
    if not fails(hi):
        return hi
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if fails(mid):
            hi = mid
        else:
            lo = mid
    return hi


@dataclass
class SpeedReport:
    speed: float
    amplitude_deg: float
    open_loop_onset_deg: float
    open_loop: dict
    forms: dict = field(default_factory=dict)
    open_loop_rollover_onset_deg: float | None = None


def _peak_row(case: Case, form: str, max_evaluations: int, pulses: int = 1) -> dict:
    b = optimise(case, form, max_evaluations, pulses=pulses)
    return {"peak_abs_ri": b.outcome.peak_abs_ri, "lifted": b.outcome.lifted,
            "min_speed_mps": b.outcome.min_speed_mps, "brake_work_bar_s": b.outcome.brake_work_bar_s,
            "schedule": {"left": list(b.schedule.left), "right": list(b.schedule.right)},
            "evaluations": b.evaluations}


def _onset_row(base: Case, form: str, target: str, a_off: float, max_evaluations: int, pulses: int = 1) -> dict:
    """The limit's onset for ``target`` in [a_off, 2 a_off], with the schedule that held
    at the largest amplitude below it."""
    a, held = limit_onset(base, form, a_off, 2.0 * a_off, max_evaluations=max_evaluations, target=target,
                          pulses=pulses)
    row: dict = {f"{target}_onset_deg": a}
    if held is not None:
        row[f"{target}_held_schedule"] = {"left": list(held.schedule.left), "right": list(held.schedule.right),
                                          "min_speed_mps": held.outcome.min_speed_mps,
                                          "peak_abs_ri": held.outcome.peak_abs_ri}
    return row


def run_report(maneuver: str, speeds: Sequence[float], amplitude_ratio: float, vehicle: str | None,
               onset: bool, max_evaluations: int, progress=None, forms: Sequence[str] = FORMS,
               targets: Sequence[str] = ("lift",), peak: bool = True, pulses: int = 1) -> list[SpeedReport]:
    """For each speed: the amplitude ``amplitude_ratio`` x the open-loop onset (3.5/3.19
    at 13.9 m/s, the paper's demo), its lowest peak |RI| per form (``peak``), and
    (``onset``) the limit's onset amplitude per form and target."""
    reports = []
    for v in speeds:
        base = Case(maneuver, v, 1.0, vehicle)
        a_off = open_loop_onset(base)
        a_roll = open_loop_onset(base, target="rollover") if onset and "rollover" in targets else None
        amp = 3.5 if (maneuver == "dlc" and abs(v - 13.9) < 1e-9) else round(amplitude_ratio * a_off, 2)
        case = _with(base, amplitude_deg=amp)
        rep = SpeedReport(v, amp, a_off, asdict(evaluate(case, Schedule())), open_loop_rollover_onset_deg=a_roll)
        for form in forms:
            row = _peak_row(case, form, max_evaluations, pulses) if peak else {}
            for target in (targets if onset else ()):
                lo = a_off if target == "lift" else a_roll
                row.update(_onset_row(base, form, target, lo, max_evaluations // 2, pulses))
            rep.forms[form] = row
            if progress:
                progress(f"{maneuver} {v:g} m/s {form}: " + ", ".join(
                    f"{k} {val:.3f}" for k, val in row.items() if isinstance(val, float)))
        reports.append(rep)
    return reports


def _choices(text: str, allowed: Sequence[str], flag: str) -> list[str]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in items if x not in allowed]
    if not items or bad:
        raise ValueError(f"oracle: {flag} {text!r}: choose from {', '.join(allowed)}")
    return items


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.oracle", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--maneuver", default="dlc")
    ap.add_argument("--speeds", default="8,13.9,20", help="comma-separated m/s (default 8,13.9,20)")
    ap.add_argument("--amplitude-ratio", type=float, default=3.5 / 3.19,
                    help="amplitude / open-loop lift onset at speeds other than 13.9 (default 3.5/3.19)")
    ap.add_argument("--vehicle", default=None, help="plant vehicle TOML (default paper_table1)")
    ap.add_argument("--no-onset", action="store_true", help="skip the lift-onset bisection (faster)")
    ap.add_argument("--evaluations", type=int, default=150, help="plant runs per optimisation (default 150)")
    ap.add_argument("--forms", default=",".join(FORMS), help="comma-separated: preview,causal (default both)")
    ap.add_argument("--targets", default="lift", help="onsets to search: lift,rollover (default lift)")
    ap.add_argument("--no-peak", action="store_true", help="skip the lowest-peak search at the amplitude")
    ap.add_argument("--pulses", type=int, default=1, help="pulses per rear wheel, 1-3 (default 1)")
    ap.add_argument("--json", action="store_true", help="print the report as one JSON object")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON report to this file")
    args = ap.parse_args(argv)
    try:
        speeds = [float(s) for s in args.speeds.split(",") if s.strip()]
    except ValueError:
        print(f"oracle: --speeds {args.speeds!r}: expected comma-separated numbers", file=sys.stderr)
        return 2
    if not speeds or any(not (math.isfinite(v) and 3.0 <= v <= 40.0) for v in speeds):
        print(f"oracle: --speeds {args.speeds!r}: each speed must be in [3, 40] m/s", file=sys.stderr)
        return 2
    if not 1 <= args.pulses <= 3:
        print(f"oracle: --pulses {args.pulses}: expected 1, 2 or 3 pulses per wheel", file=sys.stderr)
        return 2
    try:
        forms = _choices(args.forms, FORMS, "--forms")
        targets = _choices(args.targets, TARGETS, "--targets")
    except ValueError as e:
        print(e, file=sys.stderr)
        return 2
    say = (lambda msg: print(msg, file=sys.stderr, flush=True))
    reps = run_report(args.maneuver, speeds, args.amplitude_ratio, args.vehicle, not args.no_onset,
                      args.evaluations, progress=say, forms=forms, targets=targets, peak=not args.no_peak,
                      pulses=args.pulses)
    obj = {"maneuver": args.maneuver, "pulses_per_wheel": args.pulses, "forms": forms, "targets": targets if not args.no_onset else [],
           "speed_loss_max_mps": Case().speed_loss_max, "speeds": [asdict(r) for r in reps]}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(obj, indent=2) + "\n")
    if args.json:
        json.dump(obj, sys.stdout)
        print()
    else:
        for r in reps:
            print(f"{args.maneuver} {r.speed:g} m/s, {r.amplitude_deg:.2f} deg (open-loop onset {r.open_loop_onset_deg:.2f}):"
                  f" open loop peak |RI| {r.open_loop['peak_abs_ri']:.3f}")
            for form, row in r.forms.items():
                extra = "".join(f", {t} onset {row[t + '_onset_deg']:.2f} deg" for t in TARGETS
                                if t + "_onset_deg" in row)
                peak = (f" peak |RI| {row['peak_abs_ri']:.3f}, min speed {row['min_speed_mps']:.2f} m/s,"
                        f" brake work {row['brake_work_bar_s']:.1f} bar s" if "peak_abs_ri" in row else "")
                print(f"  {form:<8}{peak}{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
