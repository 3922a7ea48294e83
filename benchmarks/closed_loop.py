"""Benchmark: real-time factor of one whole closed-loop run, with a per-stage breakdown,
and the start-up time of ``trike sim``.

    .venv/bin/python benchmarks/closed_loop.py [--law paper] [--maneuver dlc] [--repeats 3]
                                               [--no-startup] [--json]

One run is exactly ``tools.bench.closed_loop.run_closed_loop``: plant node (plant,
sensors, brake unit), RCU and logger on one lock-step bus channel, every frame through
encode -> bus -> decode, then the run summary. Bar (issue 11): >= 20x real time on one
core, goal 50x.

How it measures. CPU time of this process (``time.process_time``: the run is single-
threaded; other processes on the shared machine do not count, though they still slow it
through caches and clocks) and wall time beside it; best of ``--repeats`` after one
warm-up run (numba's compiled step loaded from its disk cache, the DBC parsed).

Breakdown: a second set of runs with the stage functions wrapped by a timer that
charges each call's *exclusive* time (its own, minus the wrapped calls inside it) to its
stage: ``plant`` (Plant._substep: hydraulics, steering, the compiled RK4 step,
statistics; Plant.truth / sample_sensors), ``plant node I/O`` (PlantNode and BrakeUnit
logic around them), ``bus`` (LockstepBus send / recv), ``codec`` (FrameEncoder.encode,
FrameDecoder.decode incl. E2E), ``filter`` (the RCU's Kalman filter step), ``rcu rest``
(the RCU's cycle minus the above: validation, laws, supervisor), ``rest`` (the loop, the
logger, the run summary, and the timer's own overhead). Shares are of the wrapped run's
CPU time, which is longer than an unwrapped run by the timer's cost.

Start-up: wall time of ``trike sim --help`` and of ``trike sim --law off --duration 0.1``
in fresh processes (best of 3), i.e. imports, DBC, numba's cache load.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

STAGES = ("plant", "plant node I/O", "bus", "codec", "filter", "rcu rest", "rest")


def _targets() -> list[tuple[object, str, str]]:
    """(class, method, stage) of every wrapped function."""
    from dbc.codec import FrameDecoder, FrameEncoder
    from dbc.lockstep_bus import LockstepBus
    from firmware_py.rcu import Rcu
    from firmware_py.state_estimator import StateEstimator
    from plant_sim.brake_unit import BrakeUnit
    from plant_sim.node import PlantNode
    from plant_sim.simulation import Plant

    return [(Plant, "_substep", "plant"), (Plant, "truth", "plant"), (Plant, "sample_sensors", "plant"),
            (PlantNode, "publish", "plant node I/O"), (PlantNode, "receive", "plant node I/O"),
            (PlantNode, "advance", "plant node I/O"), (BrakeUnit, "update", "plant node I/O"),
            (LockstepBus, "send", "bus"), (LockstepBus, "recv", "bus"),
            (FrameEncoder, "encode", "codec"), (FrameDecoder, "decode", "codec"),
            (StateEstimator, "step", "filter"), (Rcu, "service_sync", "rcu rest")]


class StageTimer:
    """Wraps methods so that each call's exclusive CPU time is charged to its stage."""

    def __init__(self) -> None:
        self.spent = dict.fromkeys(STAGES, 0.0)
        self._child = [0.0]          # time of wrapped calls inside the current one
        self._saved: list[tuple[object, str, object]] = []

    def _wrap(self, fn, stage: str):
        clock, child, spent = time.process_time, self._child, self.spent

        def timed(*a, **kw):
            child.append(0.0)
            t0 = clock()
            try:
                return fn(*a, **kw)
            finally:
                dt = clock() - t0
                inner = child.pop()
                spent[stage] += dt - inner
                child[-1] += dt
        return timed

    def __enter__(self) -> "StageTimer":
        for cls, name, stage in _targets():
            fn = cls.__dict__[name]
            self._saved.append((cls, name, fn))
            setattr(cls, name, self._wrap(fn, stage))
        return self

    def __exit__(self, *exc) -> None:
        for cls, name, fn in reversed(self._saved):
            setattr(cls, name, fn)


def one_run(cfg) -> tuple[float, float, float]:
    """(CPU s, wall s, simulated s) of one closed-loop run."""
    from tools.bench.closed_loop import run_closed_loop

    c0, w0 = time.process_time(), time.perf_counter()
    res = run_closed_loop(cfg)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return cpu, wall, float(res.series.t[-1])


def bench(law: str, maneuver: str, repeats: int) -> dict:
    from tools.bench.closed_loop import SimConfig

    cfg = SimConfig(maneuver=maneuver, law=law)
    one_run(cfg)                                   # warm-up: compiled step, DBC, caches
    runs = [one_run(cfg) for _ in range(repeats)]
    cpu = min(r[0] for r in runs)
    wall = min(r[1] for r in runs)
    sim = runs[0][2]
    best: dict[str, float] | None = None
    for _ in range(repeats):
        with StageTimer() as st:
            c, _, _ = one_run(cfg)
        spent = dict(st.spent)
        spent["rest"] = c - sum(v for k, v in spent.items() if k != "rest")
        if best is None or c < best["_total"]:
            best = dict(spent, _total=c)
    total = best.pop("_total")
    ticks = round(sim / 0.01)
    return {"law": law, "maneuver": maneuver, "sim_s": sim, "cpu_s": cpu, "wall_s": wall,
            "rtf_cpu": sim / cpu, "rtf_wall": sim / wall, "instrumented_cpu_s": total,
            "breakdown_us_per_tick": {k: 1e6 * v / ticks for k, v in best.items()},
            "breakdown_share": {k: v / total for k, v in best.items()}}


def startup(repeats: int = 3) -> dict:
    """Wall time of fresh ``trike sim`` processes."""
    trike = os.path.join(os.path.dirname(sys.executable), "trike")
    cmds = {"trike sim --help": [trike, "sim", "--help"],
            "trike sim --law off --duration 0.1": [trike, "sim", "--law", "off", "--duration", "0.1"]}
    out = {}
    for name, cmd in cmds.items():
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            times.append(time.perf_counter() - t0)
        out[name] = min(times)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--law", default="paper")
    ap.add_argument("--maneuver", default="dlc")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-startup", action="store_true", help="skip the start-up measurement")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = bench(a.law, a.maneuver, a.repeats)
    if not a.no_startup:
        res["startup_wall_s"] = startup()
    res["load_average"] = os.getloadavg()
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"closed loop, {a.maneuver} law {a.law}, {res['sim_s']:.2f} s simulated "
          f"(load average {res['load_average'][0]:.1f} on {os.cpu_count()} cores):")
    print(f"  {res['rtf_cpu']:.1f}x real time (CPU {res['cpu_s']:.3f} s), "
          f"{res['rtf_wall']:.1f}x by wall clock ({res['wall_s']:.3f} s)")
    print(f"  breakdown (instrumented run, CPU {res['instrumented_cpu_s']:.3f} s), per 10 ms tick:")
    for k in STAGES:
        print(f"    {k:<16} {res['breakdown_us_per_tick'][k]:7.1f} us  {100 * res['breakdown_share'][k]:5.1f} %")
    for k, v in res.get("startup_wall_s", {}).items():
        print(f"  start-up: {k:<36} {v:.2f} s (wall)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
