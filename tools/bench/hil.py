"""``trike hil``: plant (with its brake unit) and controller as separate nodes on a
real bus, every frame recorded, the same summary as ``trike sim``.

On ``udp_multicast`` (python-can's CAN between processes, no kernel module) and on
``socketcan`` the nodes are separate OS processes (``trike plant``, ``trike
controller``) and this process records the bus. On ``virtual`` they are threads of
this process, because python-can's virtual bus cannot cross processes. The bus is
chosen by the one rule of :func:`dbc.bus.resolve_bus_config` (options, else
python-can's configuration, else virtual), and the children are handed exactly the
bus this process opened (options and ``CAN_*`` environment alike).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

from dbc.bus import BusChoice, free_udp_port, open_bus, resolve_bus_config

from tools.bench.closed_loop import SimConfig, run_closed_loop
from tools.bench.process_group import ProcessGroup, child_env, python_module_argv
from tools.bench.recorder import Recorder
from tools.bench.run_summary import summarize
from tools.bench.sim import METRIC_ROWS, add_sim_arguments, config_from_args, format_value
from tools.cli_args import atomic_output, output_file, positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = """examples:
  trike hil --interface udp_multicast --clock lockstep --json   # processes, no kernel module
  trike hil --interface udp_multicast --clock real --duration 10   # timing, overruns, real-time factor
  trike hil --interface socketcan --channel vcan0 --clock lockstep --log hil.log --json
  trike hil --interface virtual --clock lockstep        # nodes as threads of this process
  trike vcan-vm -- trike hil --interface socketcan --channel vcan0 --clock lockstep --json

--clock lockstep: the plant advances one period only after the RCU's BrakeCmd answered
its Sync, so the result does not depend on machine speed and equals `trike sim` for
the same seed. --clock real: both run free on wall clocks, like a bench; the summary
adds timing (deadline misses, sensor-to-command latency, plant overruns).
On --interface virtual the nodes are threads of this one process (python-can's
virtual bus cannot cross processes); on udp_multicast and socketcan they are separate
OS processes. Without --interface, python-can's configuration (CAN_INTERFACE,
CAN_CHANNEL, CAN_CONFIG, ~/.canrc) decides, as for `trike controller` and `trike plant`;
without that, virtual. On udp_multicast without a configured port the run gets a
private port (and TTL 0: the frames stay on this host), so runs side by side do not mix."""
    g = parser.add_argument_group("bus")
    g.add_argument("--interface", "-i", default=None,
                   help="udp_multicast, socketcan or virtual (default: python-can config, else virtual)")
    g.add_argument("--channel", "-c", default=None,
                   help="vcan0, a multicast group (default 239.74.163.2), or a virtual name "
                        "(default: python-can config, else a private one)")
    add_sim_arguments(parser)
    h = parser.add_argument_group("hil")
    h.add_argument("--clock", choices=("lockstep", "real"), default="lockstep", help="default lockstep")
    h.add_argument("--log", type=Path, default=None, help="candump -L log of every frame on the bus")
    h.add_argument("--timeout", type=positive("s"), default=600.0,
                   help="give up after this many wall seconds (default 600)")
    h.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def latency_stats(frames: list[can.Message], sensor_id: int = 0x110, cmd_id: int = 0x0A0) -> dict:
    """Wall time from the newest sensor frame to the BrakeCmd that followed it."""
    last = None
    lat = []
    for m in frames:
        if m.arbitration_id == sensor_id:
            last = m.timestamp
        elif m.arbitration_id == cmd_id and last is not None:
            lat.append(m.timestamp - last)
            last = None
    if not lat:
        return {"samples": 0}
    a = np.asarray(lat) * 1e3
    return {"samples": len(lat), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max())}


def _node_args(cfg: SimConfig, key_path: str | None = None) -> tuple[list[str], list[str]]:
    key = ["--key", key_path] if key_path else []     # both nodes read the same key file
    plant = key + ["--maneuver", cfg.maneuver, "--speed", str(cfg.speed), "--seed", str(cfg.seed),
             "--rate", str(cfg.rate_hz)]
    if cfg.amplitude_deg is not None:
        plant += ["--amplitude", str(cfg.amplitude_deg)]
    if cfg.duration is not None:
        plant += ["--duration", str(cfg.duration)]
    if cfg.vehicle is not None:
        plant += ["--vehicle", str(cfg.vehicle)]
    if cfg.mu is not None:
        plant += ["--mu", str(cfg.mu)]
    ctrl = key + ["--law", cfg.law, "--rate", str(cfg.rate_hz)]
    if cfg.calibration is not None:
        ctrl += ["--calibration", str(cfg.calibration)]
    return plant, ctrl


def private_bus(choice: BusChoice) -> BusChoice:
    """On udp_multicast without a configured port: a free port of this host and TTL 0
    (frames stay on the host), so that two runs at once do not hear each other."""
    if choice.interface != "udp_multicast" or "port" in choice.config:
        return choice
    return BusChoice({**choice.config, "port": free_udp_port(), "hop_limit": 0},
                     choice.source + " + a private port", choice.from_config)


def bus_argv_env(choice: BusChoice) -> tuple[list[str], dict[str, str]]:
    """Options and ``CAN_*`` environment that make a child open exactly ``choice``."""
    extra = {k: v for k, v in choice.config.items() if k not in ("interface", "channel")}
    env = child_env(CAN_INTERFACE=choice.interface, CAN_CHANNEL=choice.channel,
                    CAN_CONFIG=json.dumps(extra, default=str))
    return ["--interface", choice.interface, "--channel", choice.channel], env


def run_processes(cfg: SimConfig, choice: BusChoice, clock: str, timeout: float,
                  say=lambda s: print(s, file=sys.stderr), key_path: str | None = None) -> dict:
    """Plant and controller as OS processes; returns frames and both nodes' reports.
    Both read the SecOC key file ``key_path`` (else ``$TRIKE_SECOC_KEY``, inherited)."""
    plant_args, ctrl_args = _node_args(cfg, key_path)
    bus_args, env = bus_argv_env(choice)
    group = ProcessGroup()
    ready = Path(group.workdir) / "controller.ready"
    extra = {k: v for k, v in choice.config.items() if k not in ("interface", "channel")}
    recorder = Recorder(open_bus(choice.interface, choice.channel, **extra)).start()
    result: dict = {}
    old = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        ctrl = group.start("controller", python_module_argv(
            "tools.cli", "controller", *bus_args, *ctrl_args, "--clock", "sync" if clock == "lockstep" else "real",
            "--json", "--ready-file", str(ready)), env=env)
        end = time.monotonic() + timeout
        while not ready.exists():
            if ctrl.returncode() is not None:
                raise ChildFailed(ctrl.describe_exit())
            if time.monotonic() > end:
                raise TimeoutError("controller did not become ready")
            time.sleep(0.05)
        plant = group.start("plant", python_module_argv(
            "tools.cli", "plant", *bus_args, *plant_args, "--clock", clock, "--json"), env=env)
        bad = group.wait("plant", timeout=max(1.0, end - time.monotonic()))
        if bad is not None:
            raise ChildFailed(bad.describe_exit())
        if plant.returncode() != 0:
            raise ChildFailed(plant.describe_exit())
        if clock == "lockstep":   # the RCU's answer to the plant's last Sync is part of the run
            wait_rcu_answered_last_sync(recorder, lambda: ctrl.returncode() is None, end)
        group.stop("controller")
        result["plant"] = _summary_of(plant)
        result["controller"] = _summary_of(ctrl)
        if ctrl.returncode() not in (0, -signal.SIGINT, 130):
            result["controller_exit"] = ctrl.describe_exit()
    finally:
        group.close()    # every child stopped, their output read: the work directory goes
        signal.signal(signal.SIGTERM, old)
        result["frames"] = recorder.stop()
        recorder.bus.shutdown()
    return result


def _summary_of(child) -> dict:
    """The child's JSON summary; a child that printed none failed, whatever its exit."""
    rep = _json_of(child.stdout())
    if "unparsed_output" in rep:
        raise ChildFailed(f"{child.name} printed no summary ({child.describe_exit()})")
    return rep


def wait_rcu_answered_last_sync(recorder: Recorder, rcu_alive, end: float) -> None:
    """Lock-step: block until every frame the RCU sends per cycle has been recorded after
    the last Sync. Stopping the controller on a wall-clock grace instead made the frame
    count depend on the machine's speed. ``end`` (monotonic) bounds the wait: liveness."""
    from dbc.codec import load_contract
    contract = load_contract()
    sync_id = contract["Sync"].frame_id
    rcu_ids = {s.frame_id for s in contract.by_name.values() if "RCU" in s.senders}
    while True:
        frames = list(recorder.frames)
        last = max((i for i, m in enumerate(frames) if m.arbitration_id == sync_id), default=None)
        if last is None or rcu_ids <= {m.arbitration_id for m in frames[last + 1:]}:
            return
        if not rcu_alive():
            raise ChildFailed("the controller ended before answering the plant's last Sync")
        if time.monotonic() > end:
            raise ChildFailed("the controller did not answer the plant's last Sync before --timeout")
        time.sleep(0.02)


def run_threads(cfg: SimConfig, channel: str, clock: str, timeout: float) -> dict:
    """Plant and controller as threads of this process on the virtual bus."""
    from firmware_py.rcu import run_controller
    from plant_sim.node import run_node

    from tools.bench.closed_loop import PLANT_CONSUMES, RCU_CONSUMES, load_contract
    contract = load_contract()
    kw = dict(interface="virtual", channel=channel, receive_own_messages=False)
    recorder = Recorder(open_bus(**kw)).start()
    plant_bus = open_bus(consumed_ids=contract.ids(PLANT_CONSUMES), **kw)
    rcu_bus = open_bus(consumed_ids=contract.ids(RCU_CONSUMES), **kw)
    stop = threading.Event()
    out: dict = {}
    errors: list[str] = []

    def controller() -> None:
        from firmware_py.calibration import load_calibration
        try:
            cal = load_calibration(cfg.calibration) if cfg.calibration else load_calibration()
            out["controller"] = run_controller(rcu_bus, cal, cfg.law, cfg.rate_hz,
                                               clock="sync" if clock == "lockstep" else "real", stop_event=stop,
                                               key=cfg.key)
        except Exception as exc:  # reported, and the plant is stopped
            errors.append(f"controller thread failed: {type(exc).__name__}: {exc}")
            stop.set()

    ct = threading.Thread(target=controller, name="controller", daemon=True)
    try:
        # the plant's start-up (imports, compiled plant, vehicle) before the RCU's loop starts:
        # in one process it would hold the GIL in the RCU's first real-clock cycles
        node = _plant_node(plant_bus, cfg)
        ct.start()
        time.sleep(0.05)
        out["plant"] = run_node(node, clock=clock, stop=stop)
        if clock == "lockstep" and not errors:
            wait_rcu_answered_last_sync(recorder, ct.is_alive, time.monotonic() + timeout)
    finally:
        stop.set()
        if ct.ident is not None:
            ct.join(timeout=5)
        out["frames"] = recorder.stop()
        for b in (recorder.bus, plant_bus, rcu_bus):
            b.shutdown()
    if errors:
        raise ChildFailed("; ".join(errors))
    return out


def _plant_node(bus: can.BusABC, cfg: SimConfig):
    """The plant node of ``cfg`` on ``bus``, built (and its plant compiled) but not run."""
    from plant_sim.maneuvers import make_maneuver
    from plant_sim.node import PlantNode
    from plant_sim.params import load_vehicle
    vehicle = load_vehicle(cfg.vehicle, cfg.mu)
    man = make_maneuver(cfg.maneuver, amplitude_deg=cfg.amplitude_deg, speed=cfg.speed, duration=cfg.duration)
    node = PlantNode(bus, vehicle, man, seed=cfg.seed, control_period=1.0 / cfg.rate_hz, duration=man.duration,
                     key=cfg.key, trip=cfg.trip)
    node.warm_up()
    return node


class ChildFailed(RuntimeError):
    pass


def _json_of(text: str) -> dict:
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                break
    return {"unparsed_output": text[-2000:]}


def choose_bus(interface: str | None, channel: str | None) -> BusChoice:
    """The one rule (dbc.bus), then a private channel on virtual and a private port on
    udp_multicast unless one was configured."""
    choice = resolve_bus_config(interface, channel)
    if choice.interface == "virtual" and channel is None and "channel" not in choice.from_config:
        choice = BusChoice({**choice.config, "channel": f"trike-hil-{os.getpid()}"}, choice.source,
                           choice.from_config)
    return private_bus(choice)


def run(args: argparse.Namespace) -> int:
    if not args.timeout > 0:
        raise ValueError(f"--timeout {args.timeout}: must be > 0 s")
    choice = choose_bus(args.interface, args.channel)
    interface, channel = choice.interface, choice.channel
    if interface != "virtual":   # two processes must share a key file: no random key for them
        from dbc.secoc import KEY_ENV, node_key
        node_key(args.key, None, "for the plant and controller processes")
        args.key = args.key or os.environ.get(KEY_ENV)
    cfg = config_from_args(args, prog="trike hil")
    if args.log:
        output_file(args.log, "--log")
    t0 = time.monotonic()
    try:
        if interface == "virtual":
            rep = run_threads(cfg, channel, args.clock, args.timeout)
        else:
            rep = run_processes(cfg, choice, args.clock, args.timeout, key_path=args.key)
    except ChildFailed as exc:
        print(f"trike hil: a node failed, the others were stopped: {exc}", file=sys.stderr)
        return 3
    except TimeoutError as exc:
        print(f"trike hil: {exc} (--timeout {args.timeout:g} s); all nodes stopped", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("trike hil: interrupted; all nodes stopped", file=sys.stderr)
        return 130
    wall = time.monotonic() - t0
    frames = rep.pop("frames")
    if args.log:
        from tools.logs.logio import write_candump
        with atomic_output(args.log) as tmp:
            write_candump(tmp, frames, channel=channel)
    ref = run_closed_loop(SimConfig(**{**vars(cfg), "law": "off"})) if cfg.law != "off" else None
    metrics, _ = summarize(frames, (ref.series.x, ref.series.y) if ref else None)
    ctrl = rep.get("controller") or {}
    if isinstance(ctrl.get("counters"), dict):
        from firmware_py.rcu import frames_rejected
        metrics["frames_rejected"] = frames_rejected(ctrl["counters"])
    if isinstance(ctrl.get("deadline_misses"), int):
        metrics["deadline_misses"] = ctrl["deadline_misses"]
    out = dict(metrics)
    out["hil"] = {"interface": interface, "channel": channel, "bus": choice.describe(), "clock": args.clock,
                  "nodes": "threads" if interface == "virtual" else "processes", "wall_s": round(wall, 3),
                  "emulated": os.environ.get("TRIKE_IN_VCAN_VM") == "1",
                  "plant": rep.get("plant"), "controller": ctrl}
    if args.clock == "real":
        out["hil"]["latency_sensor_to_cmd"] = latency_stats(frames)
    if args.json:
        json.dump(out, sys.stdout, default=str)
        print()
    else:
        kind = "emulated (QEMU TCG)" if out["hil"]["emulated"] else "native"
        print(f"trike hil: {interface}/{channel}, {args.clock} clock, nodes as {out['hil']['nodes']}, {kind}, "
              f"{wall:.1f} s wall")
        for key, label, fmt in METRIC_ROWS:
            print(f"  {label:<30} {format_value(metrics.get(key), fmt)}")
        if args.clock == "real":
            lat = out["hil"]["latency_sensor_to_cmd"]
            text = ("no samples" if not lat.get("samples") else
                    f"p50 {lat['p50_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms, max {lat['max_ms']:.2f} ms "
                    f"({lat['samples']} samples)")
            print(f"  {'latency sensor->BrakeCmd':<30} {text}")
    return 0
