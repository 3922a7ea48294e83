"""``trike timing``: plant and controller in real time, and what their timing really is.

The controller loop is built here on :class:`dbc.clock.FixedRateScheduler` around
``Rcu.cycle(now)`` (the firmware needs no change), so each cycle's wake-up lateness,
CPU time (``time.thread_time``) and wall time are measured where they happen. The
plant runs beside it on its wall clock (``plant_sim.node.run_plant(clock="real")``):
as a thread on ``virtual`` (python-can's virtual bus cannot cross processes), as a
separate process (``trike plant``) on ``socketcan``. A recorder takes every frame off
the bus; from its timestamps (the send time on ``virtual``, the kernel's receive time
on SocketCAN) come the period jitter of each message and the end-to-end latency from
a sensor frame to the ``BrakeCmd`` that used it (``BrakeCmd.SyncEcho`` names the
plant tick whose frames the RCU had; the first command echoing a tick is the one
that used them).

Deployment options, each reported as applied or refused: SCHED_FIFO, CPU pinning,
``gc`` disabled and frozen in the loop (default on), timer slack. ``--load N`` runs
the measurement twice, without and with N CPU-hog processes.
"""
from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import platform
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from dbc.codec import FrameDecoder, load_contract

from tools.bench.recorder import Recorder

PR_SET_TIMERSLACK = 29
PLANT_MARGIN = 1.0      # s the plant runs beyond the measured loop (it starts first)
QUANTILES = (("p50", 50.0), ("p99", 99.0), ("p99.9", 99.9), ("max", 100.0))
SENSORS = ("Steering", "Imu", "WheelSpeeds")
TX_MESSAGES = ("Steering", "Imu", "WheelSpeeds", "BrakeStatus", "Sync", "BrakeCmd", "RcuStatus", "RcuEstimate")


@dataclass(frozen=True)
class RealtimeOptions:
    fifo: int | None = None          # SCHED_FIFO priority for the controller thread
    cpu: int | None = None           # pin the controller thread to this CPU
    gc_control: bool = True          # gc.freeze() + gc.disable() in the loop
    timer_slack_ns: int | None = None


def percentiles(values_s, scale: float = 1e6) -> dict[str, float | int | None]:
    """p50/p99/p99.9/max (and n) of ``values_s`` in s, reported in µs by default."""
    a = np.asarray(values_s, dtype=float)
    if a.size == 0:
        return {k: None for k, _ in QUANTILES} | {"n": 0}
    out: dict[str, float | int | None] = {k: round(float(np.percentile(a, q)) * scale, 1) for k, q in QUANTILES}
    out["n"] = int(a.size)
    return out


def apply_realtime(opts: RealtimeOptions) -> dict[str, str]:
    """Apply the options to the calling thread; say what was applied and what refused."""
    rep: dict[str, str] = {}
    if opts.fifo is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(opts.fifo))
            rep["sched_fifo"] = f"applied (priority {opts.fifo})"
        except (PermissionError, OSError) as exc:
            rep["sched_fifo"] = f"refused: {exc}"
    else:
        rep["sched_fifo"] = "not requested (SCHED_OTHER)"
    if opts.cpu is not None:
        try:
            os.sched_setaffinity(0, {opts.cpu})
            rep["cpu_affinity"] = f"applied (CPU {opts.cpu})"
        except (PermissionError, OSError, ValueError) as exc:
            rep["cpu_affinity"] = f"refused: {exc}"
    else:
        rep["cpu_affinity"] = f"not requested (CPUs {sorted(os.sched_getaffinity(0))})"
    if opts.timer_slack_ns is not None:
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(opts.timer_slack_ns), 0, 0, 0) != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            rep["timer_slack"] = f"applied ({opts.timer_slack_ns} ns)"
        except OSError as exc:
            rep["timer_slack"] = f"refused: {exc}"
    else:
        rep["timer_slack"] = "not requested (kernel default, 50 us)"
    rep["gc"] = "disabled and frozen in the loop" if opts.gc_control else "left enabled"
    return rep


@dataclass
class LoopTiming:
    lateness: list[float] = field(default_factory=list)    # s, woke - deadline
    starts: list[float] = field(default_factory=list)       # time.time() at each cycle's start (bus clock)
    cpu: list[float] = field(default_factory=list)          # s, thread CPU time of rcu.cycle
    wall: list[float] = field(default_factory=list)         # s, wall time of rcu.cycle
    deadline_misses: int = 0
    skipped: int = 0
    ticks: int = 0
    options: dict[str, str] = field(default_factory=dict)
    error: str = ""


def make_rcu(bus: can.BusABC, rate_hz: float, law: str = "paper", calibration: Path | None = None, key=None):
    from firmware_py.calibration import load_calibration
    from firmware_py.rcu import Rcu

    return Rcu(bus, load_calibration(calibration) if calibration else load_calibration(), law=law, rate_hz=rate_hz,
               key=key)


def controller_loop(rcu, rate_hz: float, duration: float, stop: threading.Event,
                    opts: RealtimeOptions) -> LoopTiming:
    """``rcu`` on a fixed-rate wall-clock loop for ``duration`` s, measured cycle by cycle."""
    from dbc.clock import FixedRateScheduler, WallClock

    res = LoopTiming()
    res.options = apply_realtime(opts)
    n = int(round(duration * rate_hz))
    cpu = res.cpu
    wall = res.wall
    starts = res.starts
    if opts.gc_control:
        gc.collect()
        gc.freeze()      # everything alive now is never scanned again
        gc.disable()
    try:
        sched = FixedRateScheduler(WallClock(), 1.0 / rate_hz, keep=n + 10)
        thread_time, perf, epoch = time.thread_time, time.perf_counter, time.time
        end = sched.deadline(n)
        while not stop.is_set():
            t = sched.wait_next()
            if t >= end:
                break
            rcu.report_deadline_misses(sched.deadline_misses)
            c0, w0 = thread_time(), perf()
            starts.append(epoch())
            rcu.cycle(t)
            cpu.append(thread_time() - c0)
            wall.append(perf() - w0)
        res.lateness = list(sched.lateness[:-1]) if sched.lateness else []
        res.deadline_misses, res.skipped, res.ticks = sched.deadline_misses, sched.skipped, sched.ticks
    except Exception as exc:  # reported, the plant is stopped
        res.error = f"{type(exc).__name__}: {exc}"
    finally:
        if opts.gc_control:
            gc.enable()
            gc.unfreeze()
    return res


def bus_timing(frames: list[can.Message], period: float, starts: list[float] | None = None) -> dict[str, Any]:
    """Period jitter of each message and sensor -> BrakeCmd latency, from the bus alone.

    With the controller's cycle start times (same clock as the bus timestamps) the
    latency is split into the data's age when the cycle starts (the phase between two
    free-running loops: up to one period) and cycle start -> BrakeCmd on the bus."""
    contract = load_contract()
    dec = FrameDecoder(contract, consumed=None, max_counter_jump=15)
    stamps: dict[str, list[float]] = {n: [] for n in TX_MESSAGES}
    sensor_at: dict[str, float] = {}
    tick_sensors: dict[int, dict[str, float]] = {}
    used: set[int] = set()
    latency: dict[str, list[float]] = {n: [] for n in SENSORS}
    age: list[float] = []
    processing: list[float] = []
    st = np.asarray(starts if starts else [], dtype=float)
    for m in frames:
        spec = contract.by_id.get(m.arbitration_id) if not m.is_error_frame else None
        if spec is None or spec.name not in stamps:
            continue
        ts = float(m.timestamp)
        stamps[spec.name].append(ts)
        if spec.name in SENSORS:
            sensor_at[spec.name] = ts
        elif spec.name == "Sync":
            r = dec.decode(m)
            if r.signals:
                e = int(r.signals["SyncCounter"]) & 0xFF   # BrakeCmd echoes SyncCounter mod 256
                tick_sensors[e] = dict(sensor_at)
                used.discard(e)
        elif spec.name == "BrakeCmd":
            r = dec.decode(m)
            if r.signals:
                echo = int(r.signals["SyncEcho"])
                if echo not in used and echo in tick_sensors:
                    used.add(echo)
                    for n, t_s in tick_sensors[echo].items():
                        latency[n].append(ts - t_s)
                    i = int(np.searchsorted(st, ts, side="right")) - 1
                    if i >= 0 and "Imu" in tick_sensors[echo]:
                        age.append(st[i] - tick_sensors[echo]["Imu"])
                        processing.append(ts - st[i])
    jitter = {}
    for n, ts in stamps.items():
        d = np.diff(np.asarray(ts))
        jitter[n] = {"frames": len(ts), "mean_period_ms": round(float(d.mean()) * 1e3, 4) if d.size else None,
                     "abs_deviation_us": percentiles(np.abs(d - period)) if d.size else percentiles([])}
    all_lat = [x for v in latency.values() for x in v]
    return {"jitter": jitter, "latency_us": {"all_sensors": percentiles(all_lat),
                                             **{n: percentiles(v) for n, v in latency.items()},
                                             "imu_age_at_cycle_start": percentiles(age),
                                             "cycle_start_to_brakecmd": percentiles(processing)},
            "latency_samples": {n: v for n, v in latency.items()}}


def contract_id(name: str) -> int:
    return load_contract()[name].frame_id


def machine() -> dict[str, Any]:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu or platform.processor(), "cpus": os.cpu_count(),
            "affinity": sorted(os.sched_getaffinity(0)), "kernel": platform.release(),
            "python": platform.python_version(), "implementation": platform.python_implementation(),
            "loadavg_at_start": [round(x, 2) for x in os.getloadavg()],
            "emulated": os.environ.get("TRIKE_IN_VCAN_VM") == "1"}


class CpuHogs:
    """N busy-looping processes beside the measurement (killed with us, PDEATHSIG)."""

    def __init__(self, n: int) -> None:
        from tools.bench.process_group import ProcessGroup

        self.n = n
        self.group = ProcessGroup()

    def __enter__(self) -> "CpuHogs":
        for i in range(self.n):
            self.group.start(f"hog{i}", [sys.executable, "-c", "while True: pass"])
        time.sleep(0.2 if self.n else 0.0)
        return self

    def __exit__(self, *exc) -> None:
        self.group.stop_all(grace=0.5)


@dataclass
class RunSpec:
    interface: str
    channel: str
    rate_hz: float
    duration: float
    load: int
    opts: RealtimeOptions
    maneuver: str = "constant"   # a steady 1 deg turn: the law works every cycle and nothing rolls over
    law: str = "paper"
    key: Any = None              # dbc.secoc.Key of both nodes
    key_path: str | None = None  # its file, for a plant process


def measure(spec: RunSpec) -> dict[str, Any]:
    """One real-time run with ``spec.load`` CPU hogs beside it."""
    from dbc.bus import open_bus

    period = 1.0 / spec.rate_hz
    with CpuHogs(spec.load):
        stop = threading.Event()
        plant_report: dict[str, Any] = {}
        rec_bus = open_bus(spec.interface, spec.channel)
        rcu_bus = open_bus(spec.interface, spec.channel)
        rcu = make_rcu(rcu_bus, spec.rate_hz, spec.law, key=spec.key)   # imports and set-up before the plant starts
        recorder = Recorder(rec_bus).start()
        plant_thread = None
        group = None
        t0 = time.monotonic()
        try:
            if spec.interface == "virtual":
                plant_bus = open_bus(spec.interface, spec.channel)
                plant_thread = threading.Thread(target=_plant_thread, name="plant", daemon=True,
                                                args=(plant_bus, spec, stop, plant_report))
                plant_thread.start()
            else:
                from tools.bench.process_group import ProcessGroup, child_env, python_module_argv
                group = ProcessGroup()
                group.start("plant", python_module_argv(
                    "tools.cli", "plant", "--interface", spec.interface, "--channel", spec.channel,
                    "--maneuver", spec.maneuver, "--rate", str(spec.rate_hz), "--duration", str(spec.duration + PLANT_MARGIN),
                    "--clock", "real", "--json", *(["--key", spec.key_path] if spec.key_path else [])),
                    env=child_env())
            # measure only while the plant is live: wait for its first Sync (a process may take a
            # while to import, 20-40x longer inside the emulated VM)
            if not recorder.wait_for(contract_id("Sync"), timeout=120.0):
                raise RuntimeError("the plant sent no Sync within 120 s")
            loop = controller_loop(rcu, spec.rate_hz, spec.duration, stop, spec.opts)
        except RuntimeError as exc:
            loop = LoopTiming(error=str(exc))
        finally:
            stop.set()
            if plant_thread is not None:
                plant_thread.join(timeout=10)
            if group is not None:
                # let the plant finish its (short) remaining run so it prints its report
                try:
                    group.wait("plant", timeout=120.0)
                except TimeoutError:
                    plant_report["note"] = "stopped before it finished: no report"
                group.stop_all(grace=2.0)
                plant_report.update(_plant_process_report(group))
            frames = recorder.stop()
            for b in (rec_bus, rcu_bus):
                b.shutdown()
        wall = time.monotonic() - t0
    bt = bus_timing(frames, period, loop.starts)
    imu_id = contract_id("Imu")
    out = {
        "load_processes": spec.load, "rate_hz": spec.rate_hz, "duration_s": spec.duration, "wall_s": round(wall, 2),
        "controller": {
            "wakeup_lateness_us": percentiles(loop.lateness), "cycle_cpu_us": percentiles(loop.cpu),
            "cycle_wall_us": percentiles(loop.wall), "deadline_misses": loop.deadline_misses,
            "skipped_cycles": loop.skipped, "ticks": loop.ticks, "budget_us": round(period * 1e6, 1),
            "options": loop.options, "error": loop.error},
        "latency_sensor_to_brakecmd_us": bt["latency_us"],
        "jitter": bt["jitter"],
        "plant": plant_report,
        "frames": len(frames),
        "_samples": {"lateness": loop.lateness, "cpu": loop.cpu, "wall": loop.wall,
                     "latency": [x for v in bt["latency_samples"].values() for x in v],
                     "jitter_imu": list(np.diff([float(m.timestamp) for m in frames
                                                 if m.arbitration_id == imu_id and not m.is_error_frame]) - period)},
    }
    return out


def _plant_thread(bus: can.BusABC, spec: RunSpec, stop: threading.Event, out: dict) -> None:
    from plant_sim.maneuvers import make_maneuver
    from plant_sim.node import run_plant

    try:
        man = make_maneuver(spec.maneuver, duration=spec.duration + PLANT_MARGIN)
        rep = run_plant(bus, maneuver=man, clock="real", duration=spec.duration + PLANT_MARGIN,
                        control_period=1.0 / spec.rate_hz, physics_dt=min(0.001, 1.0 / spec.rate_hz), stop=stop,
                        key=spec.key)
        out.update({k: rep.get(k) for k in ("outcome", "ticks", "overruns", "real_time_factor", "sim_time")
                    if k in rep})
    except Exception as exc:
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        bus.shutdown()


def _plant_process_report(group) -> dict:
    from tools.bench.hil import _json_of

    c = group.children.get("plant")
    if c is None:
        return {}
    rep = _json_of(c.stdout())
    return {k: rep.get(k) for k in ("outcome", "ticks", "overruns", "real_time_factor", "sim_time") if k in rep}


# ------------------------------------------------------------------------ report

def _row(label: str, p: dict, unit: str = "us") -> str:
    def f(v):
        return "-" if v is None else f"{v:9.1f}"
    return f"  {label:<34} {f(p.get('p50'))} {f(p.get('p99'))} {f(p.get('p99.9'))} {f(p.get('max'))}  {unit}"


def print_report(rep: dict, out=sys.stdout) -> None:
    m = rep["machine"]
    print(f"trike timing: {rep['interface']}/{rep['channel']} at {rep['rate_hz']:g} Hz, {rep['duration_s']:g} s per run"
          f" ({'emulated, QEMU TCG' if m['emulated'] else 'native'})", file=out)
    print(f"  machine: {m['cpu']}, {m['cpus']} CPUs, kernel {m['kernel']}, Python {m['python']}, "
          f"load average {m['loadavg_at_start']}", file=out)
    for run in rep["runs"]:
        c = run["controller"]
        print(f"\n  -- {run['load_processes']} CPU-hog process(es) beside it --", file=out)
        print(f"  {'':<34} {'p50':>9} {'p99':>9} {'p99.9':>9} {'max':>9}", file=out)
        print(_row("controller wake-up lateness", c["wakeup_lateness_us"]), file=out)
        print(_row("CPU time per cycle (thread)", c["cycle_cpu_us"]), file=out)
        print(_row("wall time per cycle", c["cycle_wall_us"]), file=out)
        lat = run["latency_sensor_to_brakecmd_us"]
        print(_row("sensor frame -> BrakeCmd latency", lat["all_sensors"]), file=out)
        print(_row("  of which: Imu age at cycle start", lat["imu_age_at_cycle_start"]), file=out)
        print(_row("  of which: cycle start -> BrakeCmd", lat["cycle_start_to_brakecmd"]), file=out)
        for n in ("Imu", "Sync", "BrakeCmd", "RcuStatus"):
            j = run["jitter"].get(n, {})
            print(_row(f"{n} period |deviation|", j.get("abs_deviation_us", {})), file=out)
        print(f"  deadline misses {c['deadline_misses']}, skipped cycles {c['skipped_cycles']} of {c['ticks']} "
              f"(budget {c['budget_us']:.0f} us per cycle); plant: {run['plant']}", file=out)
        if c["error"]:
            print(f"  controller error: {c['error']}", file=out)
    print("\n  options: " + "; ".join(f"{k} {v}" for k, v in rep["runs"][0]["controller"]["options"].items()), file=out)


def plot(rep: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    panels = (("lateness", "controller wake-up lateness [us]", axes[0][0]),
              ("cpu", "CPU time per cycle [us]", axes[0][1]),
              ("latency", "sensor frame -> BrakeCmd latency [us]", axes[1][0]),
              ("jitter_imu", "Imu period - nominal [us]", axes[1][1]))
    for key, title, ax in panels:
        for run in rep["runs"]:
            data = np.asarray(run["_samples"][key]) * 1e6
            if data.size:
                ax.hist(data, bins=100, histtype="step", log=True, label=f"{run['load_processes']} hog(s)")
        ax.set_title(title)
        ax.set_xlabel("us")
        ax.set_ylabel("cycles (log)")
        ax.legend()
    m = rep["machine"]
    fig.suptitle(f"trike timing, {rep['interface']} at {rep['rate_hz']:g} Hz - {m['cpu']}, kernel {m['kernel']}, "
                 f"Python {m['python']}" + (" (emulated)" if m["emulated"] else ""))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------ CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = """examples:
  trike timing                                  # virtual bus, 100 Hz, 5 s
  trike timing --rate 1000 --duration 10 --plot out/timing_1khz.png
  trike timing --load 2 --json                  # twice: alone, then beside 2 CPU-hog processes
  trike timing --fifo 50 --pin 1 --timer-slack 1000   # real-time options (reported when refused)
  trike vcan-vm -- trike timing --interface socketcan --channel vcan0 --rate 100

The controller loop is a FixedRateScheduler around Rcu.cycle(now) in this process; the
plant runs on its wall clock beside it (a thread on virtual, a `trike plant` process on
socketcan). Figures: wake-up lateness, CPU and wall time per cycle, period jitter of each
message on the bus, sensor frame -> BrakeCmd latency (matched by BrakeCmd.SyncEcho; split into
the data's age when the cycle starts, set by the phase between the two free-running loops, and
cycle start -> BrakeCmd on the bus), deadline misses; p50/p99/p99.9/max. The loop starts once the
plant's first Sync is on the bus. Never a pass/fail: the machine decides the numbers."""
    g = parser.add_argument_group("bus")
    g.add_argument("--interface", "-i", default="virtual", help="virtual (default) or socketcan")
    g.add_argument("--channel", "-c", default=None, help="e.g. vcan0 (default vcan0 on socketcan, private on virtual)")
    r = parser.add_argument_group("run")
    r.add_argument("--rate", type=float, default=100.0, help="loop rate in Hz, 50-1000 (default 100)")
    r.add_argument("--duration", type=float, default=5.0, help="seconds per run (default 5)")
    r.add_argument("--load", type=int, default=0, metavar="N",
                   help="also measure beside N CPU-hog processes (default 0: one run, no load)")
    r.add_argument("--law", choices=("paper", "threshold", "off"), default="paper", help="control law (default paper)")
    r.add_argument("--maneuver", "-m", default="constant",
                   help="plant manoeuvre (default constant: a steady 1 deg turn, the law busy every cycle, "
                        "no rollover to end the run early)")
    o = parser.add_argument_group("real-time options (applied to the controller thread, reported when refused)")
    o.add_argument("--fifo", type=int, default=None, metavar="PRIO", help="SCHED_FIFO at this priority (1-99)")
    o.add_argument("--pin", type=int, default=None, metavar="CPU", help="pin the controller thread to this CPU")
    o.add_argument("--no-gc-control", action="store_true", help="leave the garbage collector on in the loop")
    o.add_argument("--timer-slack", type=int, default=None, metavar="NS", help="prctl(PR_SET_TIMERSLACK) in ns")
    out = parser.add_argument_group("output")
    out.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    out.add_argument("--plot", type=Path, default=None, help="histogram PNG")
    from dbc.secoc import add_key_argument
    add_key_argument(r)


def run(args: argparse.Namespace) -> int:
    if not 50 <= args.rate <= 1000:
        raise ValueError(f"--rate {args.rate} Hz outside 50..1000 Hz")
    if args.duration <= 0 or args.load < 0:
        raise ValueError("--duration must be > 0 and --load >= 0")
    channel = args.channel or ("vcan0" if args.interface == "socketcan" else f"trike-timing-{os.getpid()}")
    opts = RealtimeOptions(args.fifo, args.pin, not args.no_gc_control, args.timer_slack)
    from dbc.secoc import KEY_ENV, node_key
    if args.interface == "virtual":   # plant and RCU in this process: a random key will do
        from tools.bench.sim import sim_key
        key, key_path = sim_key(args, "trike timing"), None
    else:                             # a plant process: both read one key file
        key, key_path = node_key(args.key, None, "trike timing"), args.key or os.environ.get(KEY_ENV)
    rep: dict[str, Any] = {"interface": args.interface, "channel": channel, "rate_hz": args.rate,
                           "duration_s": args.duration, "machine": machine(), "runs": []}
    for load in sorted({0, args.load}):
        if not args.json:
            print(f"trike timing: measuring {args.duration:g} s at {args.rate:g} Hz with {load} CPU hog(s)...",
                  file=sys.stderr)
        rep["runs"].append(measure(RunSpec(args.interface, channel, args.rate, args.duration, load, opts,
                                           maneuver=args.maneuver, law=args.law, key=key, key_path=key_path)))
    if args.plot:
        plot(rep, args.plot)
        rep["plot"] = str(args.plot)
    for run_ in rep["runs"]:
        run_.pop("_samples")
    if args.json:
        json.dump(rep, sys.stdout, default=str)
        print()
    else:
        print_report(rep)
    bad = [r["controller"]["error"] for r in rep["runs"] if r["controller"]["error"]]
    return 1 if bad else 0
