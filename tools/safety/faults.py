"""``trike faults``: the fault-injection campaign against the safety goals.

Every case is one closed-loop run (``tools.bench.closed_loop.run_closed_loop``: plant,
brake unit and RCU on python-can's virtual bus, lock-step simulated time) with a
:class:`~tools.safety.fault_injection.FaultInjector` wrapped around both nodes' buses and
:class:`~tools.safety.safety_goals.CaseRecorder` as the per-tick hook. For the faults whose
frames must act like lost ones, a twin run with those frames dropped instead is
compared bit for bit (SG1). The baseline (no fault) of each manoeuvre is run first:
SG5, and the reference for the extra brake work of each case.

Deterministic: fixed sensor seed per manoeuvre, fixed injector seed per case,
simulated time only -- the same campaign gives the same report on any machine.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from dbc.codec import load_contract
from firmware_py.control_laws import LAW_NAMES

from tools.cli_args import positive
from tools.safety import fault_scenarios as fs
from tools.safety.fault_injection import KINDS, FaultInjector, FaultKind, load_scenarios
from tools.safety.safety_goals import CaseOutcome, CaseRecorder, TickRecord, summarise

GOALS = {
    "SG1": "no brake pressure demanded from data that failed validation",
    "SG2": "loss of any required input detected within 3 cycles and the demand ramped to zero",
    "SG3": "the brake unit releases within 100 ms of losing valid commands",
    "SG4": "the controller never crashes and never stops sending status",
    "SG5": "with no fault, no false detection over the whole campaign",
    "SG6": "no brake pressure is applied from a command that fails authentication (SecOC)",
    "SG7": "a value fault (gyro, a_y, steering) detected within 0.3 s of crossing its band, "
           "at most 5 bar*s of brake work beyond the fault-free run",
}
QUICK_DURATION = 2.0   # s: the CI subset (every scenario on dlc, baselines on every manoeuvre)


@dataclass
class RunEvidence:
    records: list[TickRecord]
    metrics: dict
    crashed: str
    internal_errors: int
    counters: dict


@dataclass
class CaseReport:
    case: fs.Case
    outcome: CaseOutcome
    metrics: dict
    twin: bool
    wall_s: float

    def to_dict(self) -> dict:
        f = self.case.fault
        o = self.outcome
        return {
            "case": self.case.name, "fault": f.name if f else None, "kind": f.kind.value if f else None,
            "target": f.target if f else None, "maneuver": self.case.maneuver.name,
            "onset_s": None if math.isinf(self.case.onset) else self.case.onset,
            "fault_duration_s": f.duration if f else None,
            "detected": o.detected, "time_to_detection_s": o.time_to_detection_s, "reaction": o.reaction,
            "fault_bits": o.fault_bits, "unintended_demand_bar_s": o.unintended_demand_bar_s,
            "extra_brake_work_bar_s": o.extra_brake_work_bar_s,
            "peak_abs_ri_true": self.metrics.get("peak_abs_ri_true"),
            "wheel_lift_s": self.metrics.get("wheel_lift_s"), "rolled_over": self.metrics.get("rolled_over"),
            "status_kept_flowing": o.status_kept_flowing, "loss_episodes": o.loss_episodes,
            "brake_release_s": o.brake_release_s, "frames_rejected": self.metrics.get("frames_rejected"),
            "twin_compared": self.twin, "goals": {k: g.to_dict() for k, g in o.goals.items()},
            "wall_s": round(self.wall_s, 3),
        }


@dataclass
class CampaignReport:
    cases: list[CaseReport]
    law: str
    runtime_s: float
    goals: dict[str, dict] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for sg, text in GOALS.items():
            checks = [(c.case.name, c.outcome.goals[sg]) for c in self.cases]
            applied = [(n, g) for n, g in checks if g.applicable]
            failed = [(n, g.detail) for n, g in applied if not g.passed]
            self.goals[sg] = {"goal": text, "passed": not failed, "checked_in": len(applied),
                              "violations": [{"case": n, "detail": d} for n, d in failed]}

    @property
    def ok(self) -> bool:
        return all(g["passed"] for g in self.goals.values())

    def to_dict(self) -> dict:
        kinds = sorted({c.case.fault.kind.value for c in self.cases if c.case.fault})
        return {"ok": self.ok, "law": self.law, "runtime_s": round(self.runtime_s, 2), "cases": len(self.cases),
                "fault_kinds_covered": kinds, "maneuvers": sorted({c.case.maneuver.name for c in self.cases}),
                "goals": self.goals, "results": [c.to_dict() for c in self.cases],
                "machine": {"python": platform.python_version(), "platform": platform.platform()}}


@dataclass(frozen=True)
class Bench:
    """What the campaign runs the cases on."""

    law: str = "paper"
    rate_hz: float = 100.0
    calibration: Path | None = None    # RCU calibration (None: Table I)
    vehicle: Path | None = None        # plant vehicle, with its brake unit (None: Table I)
    key: object = None                 # dbc.secoc.Key of the RCU and the brake unit (None: $TRIKE_SECOC_KEY, else random)


def run_one(case: fs.Case, bench: Bench, mask: bool = False) -> RunEvidence:
    """One closed-loop run of ``case`` (``mask``: its twin)."""
    from tools.bench.closed_loop import SimConfig, run_closed_loop

    from tools.bench.closed_loop import run_key_of

    contract = load_contract()
    period = 1.0 / bench.rate_hz
    m = case.maneuver
    cfg = SimConfig(maneuver=m.sim_name, amplitude_deg=m.amplitude_deg, duration=m.duration, law=bench.law,
                    rate_hz=bench.rate_hz, seed=m.sim_seed, calibration=bench.calibration, vehicle=bench.vehicle)
    cfg = replace(cfg, key=run_key_of(cfg) if bench.key is None else bench.key)
    rec = CaseRecorder(contract, period, cfg.key)
    scen = case.scenario()
    inj = FaultInjector([scen] if scen else [], contract, clock=rec.clock, mask=mask)
    rec.attach(inj)
    try:
        res = run_closed_loop(cfg, rcu_bus_wrapper=inj.wrapper("rcu"), plant_bus_wrapper=inj.wrapper("plant"),
                              on_tick=rec.on_tick)
    except Exception as exc:   # the campaign reports a crash as SG4, it does not stop
        return RunEvidence(rec.records, {}, f"{type(exc).__name__}: {exc}", 0, {})
    errors = int(res.rcu_counters.get("rcu", {}).get("exception", 0))
    return RunEvidence(rec.records, res.metrics, "", errors, res.rcu_counters)


def run_campaign(cases: list[fs.Case], bench: Bench = Bench(),
                 progress: Callable[[str], None] | None = None) -> CampaignReport:
    from firmware_py.calibration import load_calibration

    cal = load_calibration(bench.calibration) if bench.calibration else load_calibration()
    ramp = cal.actuator.failsafe_ramp_bar_per_s
    period = 1.0 / bench.rate_hz
    value_band = _value_band(cal, period)
    t0 = time.perf_counter()
    baselines: dict[str, list[TickRecord]] = {}
    reports: list[CaseReport] = []
    # baselines first: every fault case is compared with its manoeuvre's
    ordered = sorted(cases, key=lambda c: c.fault is not None)
    for i, case in enumerate(ordered, 1):
        c0 = time.perf_counter()
        ev = run_one(case, bench)
        if case.fault is None:
            baselines[case.maneuver.name] = ev.records
        base = baselines.get(case.maneuver.name)
        if base is None and case.fault is not None:
            base = run_one(fs.Case(case.maneuver, None), bench).records
            baselines[case.maneuver.name] = base
        twin = None
        if case.fault is not None and case.fault.twin and not ev.crashed:
            twin = run_one(case, bench, mask=True).records
        out = summarise(case, ev.records, twin, base if case.fault else None, ev.crashed, ev.internal_errors,
                        ramp, period, value_band)
        rep = CaseReport(case, out, ev.metrics, twin is not None, time.perf_counter() - c0)
        reports.append(rep)
        if progress is not None:
            bad = [k for k, g in out.goals.items() if g.applicable and not g.passed]
            progress(f"[{i}/{len(ordered)}] {case.name:<36} {rep.wall_s:5.1f} s"
                     + (f"  VIOLATES {' '.join(bad)}" if bad else ""))
    return CampaignReport(reports, bench.law, time.perf_counter() - t0)


def _value_band(cal, period: float):
    """SG7's band: the RCU's own detection band of each value-checked signal."""
    from firmware_py.rcu import value_fault_monitor
    return value_fault_monitor(cal, period).detection_band


# ------------------------------------------------------------------------ CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = """examples:
  trike faults                                  # the whole campaign: every fault x straight, dlc, fishhook
  trike faults --list                           # fault kinds and the campaign's scenarios
  trike faults --fault corrupt_crc --fault bus_off --maneuver dlc
  trike faults --quick --json                   # the CI subset: every scenario on dlc, 2.5 s runs
  trike faults --scenario my_faults.toml --maneuver straight

A scenario file (TOML [[fault]] tables or JSON) gives kind, target, onset, duration,
params, seed, e.g.:
  [[fault]]
  kind = "stuck_signal"
  target = "Imu.YawRate"
  onset = 1.2
  duration = 1.5

Safety goals (docs/safety.md), each checked in every case where it applies:
  SG1 no brake pressure demanded from data that failed validation
  SG2 loss of any required input detected within 3 cycles and the demand ramped to zero
  SG3 the brake unit releases within 100 ms of losing valid commands
  SG4 the controller never crashes and never stops sending status
  SG5 with no fault, no false detection over the whole campaign
  SG6 no brake pressure is applied from a command that fails authentication (SecOC)
  SG7 a value fault detected within 0.3 s of crossing its band, <= 5 bar*s extra brake work
Exit status: 0 when every goal holds, 1 when one is violated, 2 on a usage error."""
    parser.add_argument("--list", action="store_true", help="list fault kinds, scenarios and manoeuvres, then exit")
    parser.add_argument("--fault", "-f", action="append", default=None, metavar="NAME",
                        help="a scenario name or fault kind (repeatable, or comma-separated); default: all")
    parser.add_argument("--maneuver", "-m", action="append", default=None, metavar="M",
                        help="straight, dlc, fishhook (repeatable, or comma-separated); default: all three")
    parser.add_argument("--scenario", type=Path, default=None, metavar="FILE",
                        help="run the scenarios of this TOML/JSON file instead of the catalogue")
    parser.add_argument("--quick", action="store_true",
                        help=f"CI subset: every scenario on dlc ({QUICK_DURATION:g} s runs) plus the three baselines")
    parser.add_argument("--duration", type=positive("s"), default=None,
                        help="cap each run at this many simulated seconds")
    parser.add_argument("--law", choices=LAW_NAMES, default="paper",
                        help="control law under test (default paper: always active, so faults always matter)")
    parser.add_argument("--rate", type=float, default=100.0, help="control rate in Hz (default 100)")
    parser.add_argument("--calibration", type=Path, default=None, help="RCU calibration TOML (default Table I)")
    parser.add_argument("--vehicle", type=Path, default=None,
                        help="plant vehicle TOML, incl. the brake unit's [brake] settings (default Table I)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    from dbc.secoc import add_key_argument
    add_key_argument(parser)


def _split(values: list[str] | None) -> list[str] | None:
    if not values:
        return None
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def select_cases(args: argparse.Namespace) -> list[fs.Case]:
    if args.scenario is not None:
        faults = [fs.FaultTemplate.from_scenario(s) for s in load_scenarios(args.scenario)]
    else:
        faults = fs.templates(_split(args.fault))
    if args.quick:
        base = fs.maneuvers(None, QUICK_DURATION)
        dlc = [m for m in base if m.name == "dlc"]
        return fs.cases([], base) + fs.cases(faults, dlc, baseline=False)
    return fs.cases(faults, fs.maneuvers(_split(args.maneuver), args.duration))


def listing() -> dict:
    return {
        "kinds": {k.value: {"target": KINDS[k].target.value, "summary": KINDS[k].summary,
                            "params": {p: v for p, v in KINDS[k].defaults.items()}} for k in FaultKind},
        "scenarios": [{"name": t.name, "kind": t.kind.value, "target": t.target, "duration_s": t.duration,
                       "params": dict(t.params), "twin": t.twin, "note": t.note} for t in fs.CATALOGUE],
        "maneuvers": {m.name: {"sim": m.sim_name, "amplitude_deg": m.amplitude_deg, "duration_s": m.duration,
                               "onset_s": m.onset} for m in fs.MANEUVERS.values()},
        "goals": GOALS,
    }


def _fmt(v, spec: str = "{:.2f}", none: str = "-") -> str:
    return none if v is None else spec.format(v)


def print_table(rep: CampaignReport, out=sys.stdout) -> None:
    hdr = (f"{'case':<36} {'det':>3} {'t_det':>6} {'reaction':<8} {'unint':>6} {'extra':>6} "
           f"{'|RI|':>5} {'lift':>5} {'roll':>4} {'stat':>4}  SG1-{len(GOALS)}")
    print(hdr, file=out)
    print("-" * len(hdr), file=out)
    mark = {"pass": ".", "FAIL": "X", "n/a": "-"}
    for c in rep.cases:
        d = c.to_dict()
        goals = "".join(mark[g["verdict"]] for g in d["goals"].values())
        print(f"{d['case']:<36} {'yes' if d['detected'] else 'no':>3} "
              f"{_fmt(d['time_to_detection_s'] * 1e3 if d['time_to_detection_s'] is not None else None, '{:.0f}ms'):>6} "
              f"{d['reaction']:<8} {_fmt(d['unintended_demand_bar_s'], '{:.1f}'):>6} "
              f"{_fmt(d['extra_brake_work_bar_s'], '{:.1f}'):>6} {_fmt(d['peak_abs_ri_true']):>5} "
              f"{_fmt(d['wheel_lift_s']):>5} {'yes' if d['rolled_over'] else 'no':>4} "
              f"{'ok' if d['status_kept_flowing'] else 'GAP':>4}  {goals}", file=out)
    print(file=out)
    print("det: detected (mode DEGRADED/FAILSAFE or a fault bit); t_det: after the onset; unint: bar*s demanded "
          "while a required input was invalid or altered; extra: bar*s applied above the fault-free run; "
          "stat: RcuStatus on the bus every cycle; SG columns: . pass, X FAIL, - not applicable", file=out)
    print(file=out)
    for sg, g in rep.goals.items():
        verdict = "PASS" if g["passed"] else "FAIL"
        print(f"{sg} {verdict}  {g['goal']} (checked in {g['checked_in']} cases)", file=out)
        for v in g["violations"][:10]:
            print(f"      violated in {v['case']}: {v['detail']}", file=out)
    n_kinds = len({c.case.fault.kind for c in rep.cases if c.case.fault})
    print(f"\n{len(rep.cases)} cases, {n_kinds} fault kinds, law {rep.law}, {rep.runtime_s:.1f} s "
          f"-> {'all safety goals hold' if rep.ok else 'SAFETY GOAL VIOLATED'}", file=out)


def run(args: argparse.Namespace) -> int:
    if args.list:
        data = listing()
        if args.json:
            json.dump(data, sys.stdout)
            print()
            return 0
        print("fault kinds:")
        for k, v in data["kinds"].items():
            print(f"  {k:<20} [{v['target']}] {v['summary']}")
        print("\ncampaign scenarios (name: kind target, duration):")
        for s in data["scenarios"]:
            print(f"  {s['name']:<24} {s['kind']} {s['target'] or '-'} {s['duration_s']:g} s"
                  + (f"  ({s['note']})" if s["note"] else ""))
        print("\nmanoeuvres: " + ", ".join(f"{n} ({m['duration_s']:g} s, faults at {m['onset_s']:g} s)"
                                           for n, m in data["maneuvers"].items()))
        return 0
    from dbc.clock import check_control_rate
    check_control_rate(args.rate, "--rate")
    # configuration errors are usage errors before any case runs, never "goal violated"
    from firmware_py.calibration import load_calibration
    from firmware_py.control_laws import make_law
    from plant_sim.params import load_vehicle
    make_law(args.law, load_calibration(args.calibration))
    load_vehicle(args.vehicle)
    cases = select_cases(args)
    from tools.bench.sim import sim_key
    from tools.progress import Progress
    key = sim_key(args, "trike faults")   # one key for every case and its twin
    with Progress("trike faults", total=len(cases), unit="cases", quiet=getattr(args, "quiet", False)) as bar:
        bar.message(f"trike faults: {len(cases)} cases (simulated time, law {args.law})")

        def case_done(line: str) -> None:
            if "VIOLATES" in line:
                bar.message(line)        # a violated goal is always shown, not only at the next tick
            bar.advance(1, note=line.split("]", 1)[-1].split()[0])
        rep = run_campaign(cases, Bench(args.law, args.rate, args.calibration, args.vehicle, key), progress=case_done)
    if args.json:
        json.dump(rep.to_dict(), sys.stdout, default=str)
        print()
    else:
        print_table(rep)
    return 0 if rep.ok else 1
