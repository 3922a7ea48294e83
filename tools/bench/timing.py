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
from firmware_py.control_laws import LAW_NAMES
from firmware_py.realtime import RealtimeOptions, add_realtime_arguments, apply_realtime, loop_gc, options_from_args, options_to_argv

from tools.bench.recorder import FrameStore, Recorder

DEFAULT_PLANT_PRIORITY = "bench"   # tools/bench/plant_priority.py PRESETS
PLANT_MARGIN = 1.0      # s the plant runs beyond the measured loop (it starts first)
RSS_EVERY = 1.0         # s between RSS samples of each process
RSS_WARMUP = 60.0       # s after which RSS must stay flat (or a quarter of a shorter run)
QUANTILES = (("p50", 50.0), ("p99", 99.0), ("p99.9", 99.9), ("max", 100.0))
SENSORS = ("Steering", "Imu", "WheelSpeeds")
TX_MESSAGES = ("Steering", "Imu", "WheelSpeeds", "BrakeStatus", "Sync", "BrakeCmd", "RcuStatus", "RcuEstimate")


def percentiles(values_s, scale: float = 1e6) -> dict[str, float | int | None]:
    """p50/p99/p99.9/max (and n) of ``values_s`` in s, reported in µs by default."""
    a = np.asarray(values_s, dtype=float)
    if a.size == 0:
        return {k: None for k, _ in QUANTILES} | {"n": 0}
    out: dict[str, float | int | None] = {k: round(float(np.percentile(a, q)) * scale, 1) for k, q in QUANTILES}
    out["n"] = int(a.size)
    return out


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
    gc_ctx = loop_gc(opts)
    gc_ctx.__enter__()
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
        gc_ctx.__exit__(None, None, None)
    return res


class BusTiming:
    """Period jitter of each message, sensor -> BrakeCmd latency and E2E statuses, fed
    one frame at a time (a ten-minute soak's frames need not stay in memory).

    With the controller's cycle start times (same clock as the bus timestamps) the
    latency is split into the data's age when the cycle starts (the phase between two
    free-running loops: up to one period) and cycle start -> BrakeCmd on the bus.
    Every frame of every E2E-protected message is checked (CRC, counter): a counter
    jump on the bus is a frame lost somewhere between sender and this recorder."""

    def __init__(self, period: float, contract=None) -> None:
        from plant_sim.node import ticks_per_frame

        self.period = period
        self.contract = contract or load_contract()
        # each message's own period: the plant's at its DBC cycle time in whole ticks, the RCU's every cycle
        plant = ticks_per_frame(self.contract, period)
        self.periods = {n: plant.get(n, 1) * period for n in TX_MESSAGES}
        # a 4-bit counter: a jump of up to 14 frames is told apart (and counted lost)
        self._dec = FrameDecoder(self.contract, consumed=None, max_counter_jump=15)
        self.stamps: dict[str, list[float]] = {n: [] for n in TX_MESSAGES}
        self.e2e: dict[str, dict[str, int]] = {}
        self.lost: dict[str, int] = {}
        self._sensor_at: dict[str, float] = {}   # sensor frames since the last Sync (a tick's new data)
        self._tick_sensors: dict[int, dict[str, float]] = {}
        self._used: set[int] = set()
        self._cmd: list[tuple[float, dict[str, float]]] = []   # (BrakeCmd time, its tick's sensor times)

    def add(self, m: can.Message) -> None:
        spec = self.contract.by_id.get(m.arbitration_id) if not m.is_error_frame else None
        if spec is None:
            return
        r = self._dec.decode(m)
        per = self.e2e.setdefault(spec.name, {})
        per[r.status.value] = per.get(r.status.value, 0) + 1
        if r.counter_jump:
            self.lost[spec.name] = self.lost.get(spec.name, 0) + r.counter_jump
        if spec.name not in self.stamps:
            return
        ts = float(m.timestamp)
        self.stamps[spec.name].append(ts)
        if spec.name in SENSORS:
            self._sensor_at[spec.name] = ts
        elif spec.name == "Sync" and r.signals:
            tick = int(r.signals["SyncCounter"]) & 0xFF   # BrakeCmd echoes SyncCounter mod 256 (256 entries at most)
            # the sensor frames new in this tick (at 1 kHz a 10 ms sensor is new in one tick of ten)
            self._tick_sensors[tick] = self._sensor_at
            self._sensor_at = {}
            self._used.discard(tick)
        elif spec.name == "BrakeCmd" and r.signals:
            echo = int(r.signals["SyncEcho"])
            if echo not in self._used and echo in self._tick_sensors:
                self._used.add(echo)
                self._cmd.append((ts, self._tick_sensors[echo]))

    def result(self, starts=None) -> dict[str, Any]:
        latency: dict[str, list[float]] = {n: [] for n in SENSORS}
        age: list[float] = []
        processing: list[float] = []
        st = np.asarray(starts if starts is not None else [], dtype=float)
        for ts, sensors in self._cmd:
            for n, t_s in sensors.items():
                latency[n].append(ts - t_s)
            i = int(np.searchsorted(st, ts, side="right")) - 1
            if i >= 0 and "Imu" in sensors:
                age.append(st[i] - sensors["Imu"])
                processing.append(ts - st[i])
        jitter = {}
        for n, ts_ in self.stamps.items():
            d = np.diff(np.asarray(ts_))
            jitter[n] = {"frames": len(ts_), "mean_period_ms": round(float(d.mean()) * 1e3, 4) if d.size else None,
                         "period_ms": round(self.periods[n] * 1e3, 4),
                         "abs_deviation_us": percentiles(np.abs(d - self.periods[n])) if d.size else percentiles([])}
        all_lat = [x for v in latency.values() for x in v]
        return {"jitter": jitter, "latency_us": {"all_sensors": percentiles(all_lat),
                                                 **{n: percentiles(v) for n, v in latency.items()},
                                                 "imu_age_at_cycle_start": percentiles(age),
                                                 "cycle_start_to_brakecmd": percentiles(processing)},
                "latency_samples": latency,
                "e2e": {"statuses": self.e2e, "frames_lost_by_counter": self.lost}}


def bus_timing(frames: list[can.Message], period: float, starts: list[float] | None = None) -> dict[str, Any]:
    """:class:`BusTiming` over a list of frames."""
    bt = BusTiming(period)
    for m in frames:
        bt.add(m)
    return bt.result(starts)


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
        self.group.close(grace=0.5)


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
    processes: bool = False      # RCU and plant in their own OS processes
    phase_us: float | None = None   # processes: RCU cycle k starts this long after the plant's tick k (None: measured)
    phase_retune: bool = True       # processes, measured phase: re-estimated in the loop
    witness: bool = False           # processes: a bare loop on the other CPU notes its own stalls
    key: Any = None              # dbc.secoc.Key of both nodes
    key_path: str | None = None  # its file, for a plant process
    plant_priority: Any = None   # processes: tools.bench.plant_priority.PlantPriority (None: the default set)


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
            def plant_gone() -> bool:
                if plant_thread is not None:
                    return not plant_thread.is_alive()
                return group is not None and group.unexpected_exit() is not None
            if not recorder.wait_for(contract_id("Sync"), timeout=120.0, give_up=plant_gone):
                why = plant_report.get("error") or (group.unexpected_exit().describe_exit()
                                                    if group is not None and group.unexpected_exit() else "")
                raise RuntimeError(f"the plant sent no Sync: {why}" if why else "the plant sent no Sync within 120 s")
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
                group.close()
            frames = recorder.stop()
            for b in (rec_bus, rcu_bus):
                b.shutdown()
        wall = time.monotonic() - t0
    bt = bus_timing(frames, period, loop.starts)
    imu = [float(m.timestamp) for m in frames if m.arbitration_id == contract_id("Imu") and not m.is_error_frame]
    samples = {"lateness": loop.lateness, "cpu": loop.cpu, "wall": loop.wall}
    return _run_report(spec, wall, samples, vars(loop), bt, plant_report, len(frames), imu)


def _run_report(spec: RunSpec, wall: float, samples: dict, loop: dict, bt: dict, plant: dict, frames: int,
                imu_stamps) -> dict[str, Any]:
    """One run's figures, the same keys whether the RCU was a thread or a process."""
    period = 1.0 / spec.rate_hz
    return {
        "load_processes": spec.load, "rate_hz": spec.rate_hz, "duration_s": spec.duration, "wall_s": round(wall, 2),
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
        "controller": {
            "wakeup_lateness_us": percentiles(samples["lateness"]), "cycle_cpu_us": percentiles(samples["cpu"]),
            "cycle_wall_us": percentiles(samples["wall"]), "deadline_misses": loop.get("deadline_misses", 0),
            "skipped_cycles": loop.get("skipped", 0), "ticks": loop.get("ticks", 0), "budget_us": round(period * 1e6, 1),
            "options": loop.get("options", {}), "error": loop.get("error", "")},
        "latency_sensor_to_brakecmd_us": bt["latency_us"],
        "jitter": bt["jitter"],
        "e2e": bt["e2e"],
        "plant": plant,
        "frames": frames,
        "_samples": {**{k: samples[k] for k in ("lateness", "cpu", "wall")},
                     "latency": [x for v in bt["latency_samples"].values() for x in v],
                     "jitter_imu": list(np.diff(np.asarray(imu_stamps, dtype=float)) - period)},
    }


# ------------------------------------------------------------------ --processes

PLANT_KEYS = ("outcome", "ticks", "overruns", "real_time_factor", "sim_time", "stopped_early")


def _node_argv(spec: RunSpec, bus_args: list[str], samples: Path, ready: Path) -> list[str]:
    from tools.bench.process_group import python_module_argv

    rt = options_to_argv(spec.opts)
    key = ["--key", spec.key_path] if spec.key_path else []
    phase = ["--phase-us", str(spec.phase_us)] if spec.phase_us is not None else []
    phase += [] if spec.phase_retune else ["--no-phase-retune"]
    return python_module_argv("tools.bench.timing_node", *bus_args, *key, "--rate", str(spec.rate_hz),
                              "--duration", str(spec.duration), "--law", spec.law, *phase,
                              "--samples", str(samples), "--ready-file", str(ready), *rt)


class RssSampler:
    """RSS and CPU time of named processes every ``RSS_EVERY`` s (from /proc)."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.series: dict[str, tuple[list[float], list[float]]] = {}
        self.cpu: dict[str, tuple[list[float], list[float]]] = {}   # name -> (t, CPU s so far)

    def sample(self, pids: dict[str, int]) -> None:
        from tools.bench.process_group import cpu_seconds, rss_bytes

        t = time.monotonic() - self.t0
        for name, pid in pids.items():
            v, c = rss_bytes(pid), cpu_seconds(pid)
            if v is not None:
                ts, vs = self.series.setdefault(name, ([], []))
                ts.append(t)
                vs.append(v / 2**20)
            if c is not None:
                ts, cs = self.cpu.setdefault(name, ([], []))
                ts.append(t)
                cs.append(c)

    def cpu_share(self, duration: float) -> dict[str, dict[str, float]]:
        """Each process's CPU time after the warm-up (a quarter of the run, at most
        ``RSS_WARMUP``: start-up and imports excluded) to its last sample, as a share of
        one core (the profile of who spends the machine's two cores)."""
        out = {}
        skip = min(RSS_WARMUP, duration / 4)
        for name, (ts, cs) in self.cpu.items():
            i = next((j for j, t in enumerate(ts) if t >= ts[0] + skip), len(ts) - 1)
            if ts[-1] > ts[i]:
                out[name] = {"cpu_s": round(cs[-1] - cs[i], 2), "over_s": round(ts[-1] - ts[i], 1),
                             "share_of_a_core": round((cs[-1] - cs[i]) / (ts[-1] - ts[i]), 3)}
        return out


def rss_summary(t, mib, duration: float) -> dict[str, Any]:
    """First, last, peak RSS and its spread after the warm-up (the first minute, or a
    quarter of a shorter run), in MiB."""
    t, v = np.asarray(t, dtype=float), np.asarray(mib, dtype=float)
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    if v.size == 0:
        return {"samples": 0}
    warm = min(RSS_WARMUP, duration / 4)
    after = v[t >= t[0] + warm] if np.any(t >= t[0] + warm) else v[-1:]
    return {"samples": int(v.size), "first_mib": round(float(v[0]), 3), "last_mib": round(float(v[-1]), 3),
            "max_mib": round(float(v.max()), 3), "warmup_s": round(warm, 1),
            "spread_after_warmup_mib": round(float(after.max() - after.min()), 3)}


def measure_processes(spec: RunSpec) -> dict[str, Any]:
    """The RCU in a real-time process, the plant in an ordinary one, ``spec.load`` hogs."""
    from tools.bench.timing_node import GRID_LISTEN_S, GRID_SKIP_S, WARMUP_S   # the RCU's time before its loop
    from dbc.bus import open_bus, resolve_bus_config

    from tools.bench.hil import bus_argv_env, private_bus, _json_of
    from tools.bench.plant_priority import PlantPriority, apply_plant_priority
    from tools.bench.process_group import ProcessGroup, python_module_argv

    period = 1.0 / spec.rate_hz
    choice = private_bus(resolve_bus_config(spec.interface, spec.channel))
    bus_args, env = bus_argv_env(choice)
    extra = {k: v for k, v in choice.config.items() if k not in ("interface", "channel")}
    store = FrameStore()   # the frames are analysed after the run: the recorder costs ~nothing meanwhile
    rss = RssSampler()
    with CpuHogs(spec.load):
        group = ProcessGroup()
        samples_path, ready = group.workdir / "rcu.npz", group.workdir / "rcu.ready"
        recorder = Recorder(open_bus(choice.interface, choice.channel, **extra), sink=store.append).start()
        t0 = time.monotonic()
        error = ""
        plant_options: dict[str, str] = {}
        witness_cpu = None
        try:
            witness_cpu = _start_witness(group, spec) if spec.witness else None
            rcu = group.start("rcu", _node_argv(spec, bus_args, samples_path, ready), env=env)
            _wait_ready(rcu, ready, timeout=120.0)
            plant = group.start("plant", python_module_argv(
                "tools.cli", "plant", *bus_args, "--maneuver", spec.maneuver, "--rate", str(spec.rate_hz),
                "--duration", str(spec.duration + GRID_SKIP_S + GRID_LISTEN_S + WARMUP_S + PLANT_MARGIN), "--clock", "real", "--json",
                *(["--key", spec.key_path] if spec.key_path else [])), env=env)
            plant_options = apply_plant_priority(plant.proc.pid, spec.plant_priority or PlantPriority())
            pids = {"rcu": rcu.proc.pid, "plant": plant.proc.pid, "recorder": os.getpid()}
            _supervise(group, pids, rss, spec.duration + 150.0)
        except RuntimeError as exc:
            error = str(exc).splitlines()[0] if str(exc) else "failed"
        finally:
            group.stop_all(grace=2.0)
            recorder.stop()
            recorder.bus.shutdown()
        wall = time.monotonic() - t0
    node = _json_of(group.children["rcu"].stdout()) if "rcu" in group.children else {}
    plant_rep = _json_of(group.children["plant"].stdout()) if "plant" in group.children else {}
    error = error or node.get("error", "") or ("" if "ticks" in node else "the RCU process printed no summary")
    bt, imu_id = BusTiming(period), contract_id("Imu")
    for m in store:
        bt.add(m)
    imu = [t for t, i in zip(store.t, store.ids) if i == imu_id]
    sync_id = contract_id("Sync")
    plant_delay = plant_sync_delays([t for t, i in zip(store.t, store.ids) if i == sync_id], period,
                                    node.get("grid_epoch"))
    data = dict(np.load(samples_path)) if samples_path.exists() else {}
    seen = _witness_seen(group, witness_cpu) if spec.witness else None
    group.close()     # its children's output is read: the work directory goes
    samples = {k: data.get(k, np.array([])) for k in ("lateness", "cpu", "wall", "starts")}
    loop = {**{k: node.get(k, 0) for k in ("deadline_misses", "skipped", "ticks")},
            "options": node.get("options", {}), "error": error}
    out = _run_report(spec, wall, samples, loop, bt.result(samples["starts"]),
                      {k: plant_rep.get(k) for k in PLANT_KEYS if k in plant_rep}, recorder.count, imu)
    series = dict(rss.series)
    if "rss" in data and data["rss"].size:   # the RCU's own samples, taken inside its loop
        series["rcu (in loop)"] = (list(data["rss_t"]), list(data["rss"] / 2**20))
    out["plant_sync_delay_us"] = percentiles(plant_delay)
    out["processes"] = {
        "bus": choice.describe(),
        "rcu": _rcu_process_report(node, store, period, seen),
        "plant": {"options": plant_options, "receive_filter": plant_rep.get("receive_filter"),
                  "brake_unit": plant_rep.get("brake_unit"), "stopped_early": plant_rep.get("stopped_early")},
        "rss": {n: rss_summary(ts, vs, spec.duration) for n, (ts, vs) in series.items()},
        "cpu": rss.cpu_share(spec.duration),   # the recorder's frame analysis comes after the run
    }
    if seen is not None:
        out["processes"]["witness"] = seen["summary"]
    out["_samples"]["rss"] = series
    return out


def _rcu_process_report(node: dict, store: FrameStore, period: float, seen: dict | None) -> dict[str, Any]:
    """The RCU process's own report: options, counters, phase, warm-up, each miss with the
    bus and the witness around it, steal, RSS after start-up."""
    return {"pid": node.get("pid"), "options": node.get("options", {}), "counters": node.get("rcu", {}),
            "receive_filter": node.get("receive_filter"), "phase": node.get("phase"), "warmup": node.get("warmup"),
            "misses": [m | witness_during(m["window_epoch"], seen) for m in
                       misses_on_the_bus(node.get("misses", []), store, period)],
            "steal": node.get("steal"),
            "rss_after_startup_mib": round(node["rss_after_startup"] / 2**20, 3) if node.get("rss_after_startup")
            else None}


def _start_witness(group, spec: RunSpec) -> int:
    """The stall witness (tools/bench/stall_witness.py) on a CPU the RCU is not pinned to; that CPU."""
    from tools.bench.process_group import python_module_argv
    from tools.bench.timing_node import GRID_LISTEN_S, GRID_SKIP_S

    cpus = sorted(os.sched_getaffinity(0))
    cpu = next((c for c in cpus if c != spec.opts.cpu), cpus[0])
    group.start("witness", python_module_argv(
        "tools.bench.stall_witness", "--cpu", str(cpu), "--out", str(group.workdir / "witness.npz"),
        "--duration", str(spec.duration + GRID_SKIP_S + GRID_LISTEN_S + 60.0)))
    return cpu


def _witness_seen(group, cpu: int | None) -> dict | None:
    """The witness's stalls (after it was stopped) and their summary."""
    path = group.workdir / "witness.npz"
    if not path.exists():
        return {"summary": {"error": group.children["witness"].describe_exit()}, "at": np.zeros(0),
                "late": np.zeros(0)}
    w = dict(np.load(path))
    late = w["lateness"]
    return {"at": w["woke_at_epoch"], "late": late, "summary": {
        "cpu": cpu, "options": dict(w["options"].tolist()),
        "wakeups": int(w["wakeups"]), "stalls_over_300us": int(late.size),
        "max_ms": round(float(late.max()) * 1e3, 2) if late.size else None}}


def witness_during(window, seen: dict | None) -> dict:
    """The witness's stalls that overlap ``window`` (epoch s): a stall the RCU's code had
    no part in, on the other CPU, at the same time."""
    if seen is None:
        return {}
    w0, w1 = float(window[0]), float(window[1])
    at, late = seen["at"], seen["late"]
    hit = (at - late <= w1) & (at >= w0)
    return {"witness_stalls": [{"ms": round(float(l_) * 1e3, 2), "ended_ms_after_window_start": round((a - w0) * 1e3, 2)}
                               for a, l_ in zip(at[hit], late[hit])]}


def plant_sync_delays(sync_times: list[float], period: float, grid: float | None = None) -> np.ndarray:
    """Each Sync's delay after the plant's tick, s, over the whole run (the recorder's
    stamps) on the grid the RCU found (``grid``, epoch s; else found here the same way):
    the plant's publish jitter the RCU's phase has to cover."""
    from tools.bench.cycle_phase import plant_grid, sync_delays

    if len(sync_times) < 2:
        return np.zeros(0)
    return sync_delays(sync_times, plant_grid(sync_times, period) if grid is None else float(grid), period)


def misses_on_the_bus(misses: list[dict], store: FrameStore, period: float) -> list[dict]:
    """The RCU's miss records (tools/bench/stall_probe.py), each with :func:`bus_during`."""
    if not misses:
        return []
    t, ids = np.frombuffer(store.t, dtype=float), np.frombuffer(store.ids, dtype=np.uint32)
    return [_guest_wide(m | bus_during(m["window_epoch"], t, ids, period)) for m in misses]


def _guest_wide(m: dict) -> dict:
    """A miss whose stall the bus shows too -- no plant frame in it and a silence of the
    whole bus at least as long -- stalled the plant's process as well: the whole guest
    stopped (the cause says so; a pause of the VM counts as the running task's CPU time)."""
    b, late = m.get("bus_in_window", {}), m.get("late_cycle", {})
    stall_ms = max(late.get("lateness_us", 0.0), late.get("wall_us", 0.0)) / 1e3
    if b.get("plant_frames") == 0 and stall_ms > 0 and b.get("longest_bus_silence_ms", 0.0) >= 0.8 * stall_ms:
        m["cause"] += f"; the whole bus was silent {b['longest_bus_silence_ms']:.1f} ms: the plant stalled too (guest-wide)"
    return m


def bus_during(window, t: np.ndarray, ids: np.ndarray, period: float) -> dict[str, Any]:
    """What the bus shows around a stall (``window``: epoch s, the late cycle's deadline to
    the wake-up after the miss): frames sent by the plant and by the RCU in it, and the
    longest silence of the whole bus from a period before to a period after it. A silence
    as long as the stall means no process of the guest sent anything: a guest-wide stall;
    plant frames on time inside it mean the stall held the RCU's CPU alone."""
    w0, w1 = float(window[0]), float(window[1])
    rcu_ids = [s_.frame_id for s_ in load_contract().by_name.values() if "RCU" in s_.senders]
    inside = (t >= w0) & (t <= w1)
    near = np.sort(t[(t >= w0 - period) & (t <= w1 + period)])
    gaps = np.diff(np.concatenate([[w0 - period], near, [w1 + period]]))
    return {"bus_in_window": {"plant_frames": int(np.sum(inside & ~np.isin(ids, rcu_ids))),
                              "rcu_frames": int(np.sum(inside & np.isin(ids, rcu_ids))),
                              "window_ms": round((w1 - w0) * 1e3, 2),
                              "longest_bus_silence_ms": round(float(gaps.max()) * 1e3, 2)}}


def _supervise(group, pids: dict[str, int], rss: "RssSampler", limit_s: float) -> None:
    """Wait for the RCU and the plant process to end, sampling every process's RSS; a child
    that fails, or a run longer than ``limit_s`` (a liveness bound), is a RuntimeError."""
    rcu, plant = group.children["rcu"], group.children["plant"]
    end = time.monotonic() + limit_s
    plant_end = None
    while rcu.returncode() is None or plant.returncode() is None:
        bad = group.unexpected_exit()
        if bad is not None and bad.returncode() != 0:
            raise RuntimeError(bad.describe_exit())
        if time.monotonic() > end:
            raise RuntimeError(f"the run did not end within {limit_s:.0f} s")
        if rcu.returncode() is not None and plant.returncode() is None:
            # the measurement is over; a plant behind real time is asked to stop (SIGINT:
            # it ends at its next tick and reports, stopped_early)
            plant_end = plant_end or time.monotonic() + PLANT_MARGIN + 2.0
            if time.monotonic() > plant_end:
                group.stop("plant", grace=10.0)
        rss.sample({n: p for n, p in pids.items() if n == "recorder" or group.children[n].returncode() is None})
        time.sleep(RSS_EVERY)

def _wait_ready(child, ready: Path, timeout: float) -> None:
    end = time.monotonic() + timeout
    while not ready.exists():
        if child.returncode() is not None:
            raise RuntimeError(child.describe_exit())
        if time.monotonic() > end:
            raise RuntimeError(f"the RCU process was not ready within {timeout:g} s")
        time.sleep(0.02)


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
        # the scheduler ran `ticks` cycles and skipped `skipped_cycles` deadlines: both are deadlines
        deadlines = c["ticks"] + c["skipped_cycles"]
        print(f"  deadline misses {c['deadline_misses']}, skipped cycles {c['skipped_cycles']} of {deadlines} "
              f"deadlines (budget {c['budget_us']:.0f} us per cycle)", file=out)
        _print_rcu_process(run.get("processes", {}).get("rcu", {}), out)
        _print_witness(run.get("processes", {}).get("witness"), out)
        print(f"  plant: {_plant_text(run['plant'])}", file=out)
        lost = run.get("e2e", {}).get("frames_lost_by_counter", {})
        print(f"  frames recorded {run['frames']}, lost by E2E counter: {lost or 'none'}; "
              f"load average after {run.get('loadavg_after')}", file=out)
        cpu = run.get("processes", {}).get("cpu", {})
        if cpu:
            print("  CPU, share of one core while the nodes ran: " + ", ".join(
                f"{n} {v['share_of_a_core']:.2f}" for n, v in cpu.items()), file=out)
        for name, r in run.get("processes", {}).get("rss", {}).items():
            if r.get("samples"):
                print(f"  RSS {name:<14} {r['first_mib']:.1f} -> {r['last_mib']:.1f} MiB (max {r['max_mib']:.1f}); "
                      f"spread after {r['warmup_s']:g} s: {r['spread_after_warmup_mib']:.3f} MiB", file=out)
        if c["error"]:
            print(f"  controller error: {c['error']}", file=out)
    print("\n  options: " + "; ".join(f"{k} {v}" for k, v in rep["runs"][0]["controller"]["options"].items()), file=out)


def _print_witness(w: dict | None, out) -> None:
    if w:
        print(f"  witness (bare 1 kHz loop, CPU {w.get('cpu')}): {w.get('stalls_over_300us')} wake-ups over 0.3 ms late "
              f"of {w.get('wakeups')}, worst {w.get('max_ms')} ms" + (f"; {w['error']}" if w.get("error") else ""),
              file=out)


def _print_rcu_process(rcu: dict, out) -> None:
    """The RCU process's phase and each missed deadline's cause (--processes)."""
    ph = rcu.get("phase")
    if ph:
        d = ph["warmup_sync_delay_us"]
        print(f"  RCU phase {ph['applied_us']:.0f} us at start ({ph['rule']}; {ph['warmup_syncs']} Syncs' delay p50 "
              f"{d['p50']} / p99 {d['p99']} / max {d['max']} us), {ph['moves']} re-estimate move(s), "
              f"final {ph['final_us']:.0f} us", file=out)
    for m in rcu.get("misses", []):
        b = m.get("bus_in_window", {})
        print(f"  miss at {m['t_s']:.2f} s: {m['cause']}; bus in the {b.get('window_ms')} ms window: "
              f"{b.get('plant_frames')} plant / {b.get('rcu_frames')} RCU frames, longest silence "
              f"{b.get('longest_bus_silence_ms')} ms; steal that second {m['steal_ms_that_second_by_cpu']} ms"
              + (f"; witness stalls {[w['ms'] for w in m['witness_stalls']]} ms" if "witness_stalls" in m else ""),
              file=out)


def _plant_text(p: dict) -> str:
    """The plant's figures as a sentence (no raw dict in human output)."""
    parts = [str(p.get("outcome", "?"))]
    if "ticks" in p:
        parts.append(f"{p['ticks']} ticks")
    if "overruns" in p:
        parts.append(f"{p['overruns']} overruns")
    if isinstance(p.get("real_time_factor"), (int, float)):
        parts.append(f"real-time factor {p['real_time_factor']:.3f}")
    if p.get("error"):
        parts.append(f"error: {p['error']}")
    return ", ".join(parts)


def plot(rep: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with_rss = any(run["_samples"].get("rss") for run in rep["runs"])
    fig, axes = plt.subplots(3 if with_rss else 2, 2, figsize=(12, 12 if with_rss else 8))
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
    if with_rss:
        for ax, run in zip(axes[2], rep["runs"][-2:]):
            for name, (ts, mib) in run["_samples"]["rss"].items():
                ax.plot(ts, mib, label=name)
            ax.set_title(f"RSS, {run['load_processes']} hog(s)")
            ax.set_xlabel("s")
            ax.set_ylabel("MiB")
            ax.legend()
        if len(rep["runs"]) == 1:
            axes[2][1].axis("off")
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
  trike timing                                  # virtual bus, 100 Hz, 5 s, RCU a thread beside the plant
  trike timing --processes --realtime --load 2 --duration 60      # RCU a real-time process, beside 2 hogs
  trike timing --processes --rate 1000 --duration 60 --realtime   # 1 kHz
  trike timing --processes --duration 600 --realtime --plot out/soak.png   # soak: RSS sampled and plotted
  trike timing --fifo 50 --pin 1 --timer-slack 1 --mlock    # single real-time options (reported when refused)
  trike vcan-vm -- trike timing --interface socketcan --channel vcan0 --rate 100

Without --processes the controller loop is a FixedRateScheduler around Rcu.cycle(now) in this
process and the plant runs on its wall clock beside it (a thread on virtual, a `trike plant`
process on socketcan). With --processes the RCU is its own OS process (tools/bench/timing_node.py;
the real-time options apply to it alone), the plant another (an ordinary process, given nice -20, a
100 us EEVDF slice and 1 ns timer slack unless --plant-priority none), and this
process records the bus (udp_multicast unless --interface says otherwise: a private port, TTL 0)
and samples each process's RSS every second. Figures: wake-up lateness, CPU and wall time per
cycle, period jitter of each message on the bus, sensor frame -> BrakeCmd latency (matched by
BrakeCmd.SyncEcho; split into the data's age when the cycle starts and cycle start -> BrakeCmd on
the bus), deadline misses, frames lost by E2E counter; p50/p99/p99.9/max. The loop starts once
the plant's first Sync is on the bus (with --processes, its phase --phase-us after it). Never a
pass/fail: the machine decides the numbers."""
    g = parser.add_argument_group("bus")
    g.add_argument("--interface", "-i", default=None,
                   help="virtual, socketcan or udp_multicast (default: python-can config, else virtual; "
                        "udp_multicast with --processes)")
    g.add_argument("--channel", "-c", default=None, help="e.g. vcan0 (default vcan0 on socketcan, private on virtual)")
    r = parser.add_argument_group("run")
    r.add_argument("--processes", action="store_true",
                   help="the RCU in its own (real-time) process beside the plant process")
    r.add_argument("--rate", type=float, default=100.0, help="loop rate in Hz, 50-1000 (default 100)")
    r.add_argument("--duration", type=float, default=5.0, help="seconds per run (default 5; 600 for a soak)")
    r.add_argument("--load", type=int, default=0, metavar="N",
                   help="also measure beside N CPU-hog processes (default 0: one run, no load)")
    r.add_argument("--law", choices=LAW_NAMES, default="paper", help="control law (default paper)")
    r.add_argument("--maneuver", "-m", default="constant",
                   help="plant manoeuvre (default constant: a steady 1 deg turn, the law busy every cycle, "
                        "no rollover to end the run early)")
    r.add_argument("--phase-us", type=float, default=None,
                   help="--processes: the RCU's cycle k starts this long after the plant's tick k (default: "
                        "measured, the p99.5 of the Syncs' delays + 250 us, re-estimated in the run; "
                        "tools/bench/cycle_phase.py)")
    r.add_argument("--witness", action="store_true",
                   help="--processes: a bare 1 kHz loop (SCHED_FIFO, no work) on the other CPU notes its own "
                        "stalls beside each RCU miss (tools/bench/stall_witness.py)")
    r.add_argument("--no-phase-retune", action="store_true",
                   help="--processes: keep the phase measured before the loop for the whole run")
    r.add_argument("--plant-priority", choices=("bench", "nice", "slice", "none"), default=DEFAULT_PLANT_PRIORITY,
                   help="--processes: how the plant process (SCHED_OTHER) competes with the hogs: bench = nice -20, "
                        "a 100 us EEVDF slice, 1 ns timer slack, each reported (tools/bench/plant_priority.py); "
                        "nice = nice -20 and the slack; slice = the slice and the slack; none = as started "
                        f"(default {DEFAULT_PLANT_PRIORITY})")
    add_realtime_arguments(parser, "the controller (its thread, or its process with --processes)")
    out = parser.add_argument_group("output")
    out.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    out.add_argument("--plot", type=Path, default=None, help="histogram PNG (and RSS over time with --processes)")
    from dbc.secoc import add_key_argument
    add_key_argument(r)


def _check(args: argparse.Namespace) -> None:
    import math

    from plant_sim.maneuvers import make_maneuver

    if not 50 <= args.rate <= 1000:
        raise ValueError(f"--rate {args.rate} Hz outside 50..1000 Hz")
    if not (args.duration > 0 and math.isfinite(args.duration)) or args.load < 0:
        raise ValueError("--duration must be > 0 and --load >= 0")
    if args.phase_us is not None and not 0 <= args.phase_us < 1e6 / args.rate:
        raise ValueError(f"--phase-us {args.phase_us}: must be in [0, one period)")
    make_maneuver(args.maneuver, duration=args.duration + PLANT_MARGIN)   # a bad name fails here, not in a child


def _plant_priority(args: argparse.Namespace):
    from tools.bench.plant_priority import PlantPriority

    return PlantPriority.named(getattr(args, "plant_priority", DEFAULT_PLANT_PRIORITY))


def run(args: argparse.Namespace) -> int:
    from dbc.bus import resolve_bus_config

    _check(args)
    if args.plot:
        from tools.cli_args import output_file
        output_file(args.plot, "--plot")
    opts = options_from_args(args)
    choice = resolve_bus_config(args.interface, args.channel)
    interface = choice.interface
    if args.processes and interface == "virtual":
        interface = "udp_multicast"      # python-can's virtual bus cannot cross processes
        choice = resolve_bus_config(interface, args.channel)
    channel = choice.channel if (args.channel or interface != "virtual") else f"trike-timing-{os.getpid()}"
    from dbc.secoc import KEY_ENV, node_key
    if interface == "virtual" and not args.processes:   # plant and RCU in this process: a random key will do
        from tools.bench.sim import sim_key
        key, key_path = sim_key(args, "trike timing"), None
    else:                                               # a plant process: both read one key file
        key, key_path = node_key(args.key, None, "for the plant and RCU processes"), args.key or os.environ.get(KEY_ENV)
    rep: dict[str, Any] = {"interface": interface, "channel": channel, "rate_hz": args.rate,
                           "duration_s": args.duration, "processes": args.processes, "machine": machine(), "runs": []}
    for load in sorted({0, args.load}):
        if not args.json:
            print(f"trike timing: measuring {args.duration:g} s at {args.rate:g} Hz with {load} CPU hog(s)"
                  f"{' (RCU and plant as processes)' if args.processes else ''}...", file=sys.stderr)
        spec = RunSpec(interface, channel, args.rate, args.duration, load, opts, maneuver=args.maneuver,
                       law=args.law, processes=args.processes, phase_us=args.phase_us,
                       phase_retune=not args.no_phase_retune, witness=args.witness, key=key, key_path=key_path,
                       plant_priority=_plant_priority(args))
        rep["runs"].append(measure_processes(spec) if args.processes else measure(spec))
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
