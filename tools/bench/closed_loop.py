"""One closed-loop run in one process: plant + brake unit, RCU and a logger on a
:class:`dbc.lockstep_bus.LockstepBus` channel (a python-can bus that hands every node the
same frame, without the deep copies of ``virtual``), stepped in lock-step simulated time.

Every frame goes through the real encode → bus → decode path. The order of events
per control period is the lock-step protocol that ``trike hil --clock lockstep``
runs across processes, so both give the same frames::

    plant.publish()      sensors, BrakeStatus, PlantTruth*, then Sync(k)
    rcu.service_sync()   one RCU cycle at Sync(k).SimTime → BrakeCmd(SyncEcho=k), RcuStatus, RcuEstimate
    plant.receive()      the brake unit takes the BrakeCmd
    plant.advance()      integrate one period
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import can

from dbc.codec import PLANT_NODES, RCU_NODE, default_contract, load_contract
from dbc.lockstep_bus import LockstepBus, LockstepChannel

from tools.bench.run_summary import RunSeries, summarize

_channel_ids = itertools.count()

PLANT_CONSUMES = default_contract().consumed_by(*PLANT_NODES)
RCU_CONSUMES = default_contract().consumed_by(RCU_NODE)


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a run; same config (and seed) → same frames, bit for bit."""

    maneuver: str = "dlc"
    speed: float = 13.9
    amplitude_deg: float | None = None     # None: the manoeuvre's default
    duration: float | None = None          # None: the manoeuvre's default
    vehicle: Path | None = None            # None: plant_sim/vehicles/paper_table1.toml
    calibration: Path | None = None        # None: firmware_py/calibration/paper_table1.toml
    law: str = "paper"
    rate_hz: float = 100.0
    seed: int = 0
    physics_dt: float = 0.001              # s, the plant's RK4 step (the control rate is rate_hz)
    mu: float | None = None                # None: the vehicle file's [tire] mu; else road friction override
    key: object = None                     # dbc.secoc.Key shared by RCU and brake unit; None: $TRIKE_SECOC_KEY, else random
    trip: int = 1                          # the brake unit's SecOC trip counter (its power-up count)


@dataclass
class SimResult:
    config: SimConfig
    metrics: dict
    series: RunSeries
    frames: list[can.Message] = field(repr=False)
    rcu_counters: dict = field(default_factory=dict)
    outcome: str = ""


def run_key_of(cfg: SimConfig):
    """The run's SecOC key: ``cfg.key``, else ``$TRIKE_SECOC_KEY``, else a random one
    (then the MAC bytes differ from run to run; the CLIs say so)."""
    from dbc.secoc import run_key

    return cfg.key if cfg.key is not None else run_key(None)[0]


def build_nodes(cfg: SimConfig, plant_bus: can.BusABC, rcu_bus: can.BusABC):
    """The plant node and the RCU for ``cfg`` on the given buses (one key for both)."""
    from firmware_py.calibration import load_calibration
    from firmware_py.rcu import Rcu
    from plant_sim.maneuvers import make_maneuver
    from plant_sim.node import PlantNode
    from plant_sim.params import load_vehicle

    vehicle = load_vehicle(cfg.vehicle, cfg.mu)
    maneuver = make_maneuver(cfg.maneuver, amplitude_deg=cfg.amplitude_deg, speed=cfg.speed,
                             duration=cfg.duration)
    calibration = load_calibration(cfg.calibration) if cfg.calibration else load_calibration()
    key = run_key_of(cfg)
    plant = PlantNode(plant_bus, vehicle, maneuver, seed=cfg.seed, control_period=1.0 / cfg.rate_hz,
                      physics_dt=cfg.physics_dt, duration=maneuver.duration, key=key, trip=cfg.trip)
    rcu = Rcu(rcu_bus, calibration, law=cfg.law, rate_hz=cfg.rate_hz, key=key)
    return plant, rcu


def _drain(bus: can.BusABC, into: list[can.Message]) -> None:
    while (m := bus.recv(timeout=0)) is not None:
        m.channel = None  # the virtual channel's name is per-run; logs name the interface they replay on
        into.append(m)


BusWrapper = Callable[[can.BusABC], can.BusABC]


def run_closed_loop(cfg: SimConfig, reference_path=None,
                    progress: Callable[[float, float], None] | None = None,
                    rcu_bus_wrapper: BusWrapper | None = None,
                    plant_bus_wrapper: BusWrapper | None = None,
                    on_tick: Callable[[object, object, int], None] | None = None) -> SimResult:
    """Run ``cfg`` to the end (duration or rollover) and summarise it.

    Fault injection hooks: ``rcu_bus_wrapper`` / ``plant_bus_wrapper`` wrap the bus
    each node sees (a wrapper is a ``can.BusABC`` that alters what passes through);
    ``on_tick(plant, rcu, tick)`` runs after ``publish()`` each period, before the RCU
    cycle (actuator faults, CPU hogs). The logger always sees the bus itself.
    """
    contract = load_contract()
    wire = LockstepChannel(f"trike-sim-{next(_channel_ids)}")
    plant_bus, rcu_bus, log_bus = LockstepBus(wire), LockstepBus(wire), LockstepBus(wire)
    frames: list[can.Message] = []
    plant_side = plant_bus_wrapper(plant_bus) if plant_bus_wrapper else plant_bus
    rcu_side = rcu_bus_wrapper(rcu_bus) if rcu_bus_wrapper else rcu_bus
    try:
        plant, rcu = build_nodes(cfg, plant_side, rcu_side)
        total = plant.duration if hasattr(plant, "duration") else (cfg.duration or 0.0)
        while not plant.done:
            plant.publish()
            if on_tick is not None:
                on_tick(plant, rcu, plant.tick)
            rcu.service_sync()
            plant.receive()
            _drain(log_bus, frames)
            plant.advance()
            if progress is not None and plant.tick % 50 == 0:
                progress(plant.t, total)
        plant.publish()  # the final state, so the log ends with the truth at the end time
        rcu.service_sync()
        _drain(log_bus, frames)
        metrics, series = summarize(frames, reference_path, contract)
        counters = dict(rcu.counters)
        metrics["frames_rejected"] = rcu.frames_rejected   # its one definition: firmware_py.rcu.frames_rejected
        outcome = str(getattr(plant, "outcome", ""))
        metrics["outcome"] = outcome
        return SimResult(cfg, metrics, series, frames, counters, outcome)
    finally:
        for b in (plant_bus, rcu_bus, log_bus):
            b.shutdown()


def run_with_reference(cfg: SimConfig, progress=None) -> tuple[SimResult, SimResult | None]:
    """Run ``cfg``; unless it is the uncontrolled run itself, also run law=off for the
    reference path that ``max_lateral_deviation_m`` is measured against."""
    ref = None
    if cfg.law != "off":
        ref = run_closed_loop(replace(cfg, law="off"))
        path = (ref.series.x, ref.series.y)
    else:
        path = None
    res = run_closed_loop(cfg, reference_path=path, progress=progress)
    return res, ref
