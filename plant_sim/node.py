"""The plant as a CAN node: sensors, brake unit and simulation truth on a python-can bus.

Protocol, once per control period k (the lead's closed-loop runner and HIL rely on it)::

    publish()   SecOcSync (every 100 ms: the brake unit starts a new SecOC epoch),
                Steering, Imu, WheelSpeeds, BrakeStatus, PlantTruthA, PlantTruthB,
                PlantTruthC, each on the ticks its DBC cycle time puts it on
                (:func:`ticks_per_frame`: every tick at 100 Hz, every 10th at 1 kHz),
                then Sync LAST, every tick (SyncCounter = k mod 2^16, SimTime = t_k);
                every frame is timestamped with the simulated time t_k
    receive()   drain the bus without blocking; every frame goes to the brake unit;
                True once an authentic BrakeCmd with SyncEcho == this tick's SyncCounter
                mod 256 has been seen in this tick
    advance()   integrate one control period: physics_dt RK4 steps, each with the
                brake unit's demand and the hydraulics stepped; then k += 1

:func:`run_plant` drives that loop on a wall clock (``real``) or in lock-step with
the RCU (``lockstep``: advance only once the BrakeCmd for this Sync is in; no answer
within a generous wall-clock liveness bound ends the run with :class:`LockstepStalled`,
never with a step taken without the command, so a slow machine gives the same frames
as a fast one or an error, never a different run).
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

import can

from .brake_unit import BRAKE_CMD, BrakeUnit
from .maneuvers import Maneuver, make_maneuver
from .params import VehicleConfig, load_vehicle
from .simulation import Plant, Truth

PUBLISH_ORDER = ("SecOcSync", "Steering", "Imu", "WheelSpeeds", "BrakeStatus", "PlantTruthA", "PlantTruthB",
                 "PlantTruthC", "Sync")


EVERY_TICK = ("Sync",)   # the bench's time base: one per control period, whatever its DBC cycle time


def ticks_per_frame(contract, control_period: float) -> dict[str, int]:
    """Every how many ticks each published message goes out: its DBC cycle time in whole
    control periods, rounded down (never less often than the DBC says; at least 1: no
    message goes out twice in a tick), Sync every tick
    (trike.dbc: "one frame per control period"). A sensor whose cycle time is 10 ms
    samples and sends at 100 Hz whatever the bench's rate, as the DBC says and as its
    noise figures (per sample) assume; the RCU holds its last value between frames."""
    out = {}
    for name in PUBLISH_ORDER:
        ct = contract[name].cycle_time
        out[name] = 1 if name in EVERY_TICK or not ct else max(1, int(ct / control_period + 1e-9))
    return out


LOCKSTEP_TIMEOUT_S = 60.0   # wall seconds without the RCU's answer: the controller is gone, not slow


class LockstepStalled(RuntimeError):
    """Lock-step: the RCU did not answer a Sync within the liveness bound."""


class PlantNode:
    """Plant + sensors + brake unit on ``bus``. See the module docstring."""

    def __init__(self, bus: can.BusABC | None, vehicle: VehicleConfig | str | Path | None = None,
                 maneuver: Maneuver | str = "dlc", seed: int = 0, control_period: float = 0.01,
                 physics_dt: float = 0.001, duration: float | None = None, contract=None,
                 key=None, trip: int = 1) -> None:
        from dbc.codec import FrameDecoder, FrameEncoder, load_contract

        self.bus = bus
        self.contract = contract or load_contract()
        cfg = vehicle if isinstance(vehicle, VehicleConfig) else load_vehicle(vehicle)
        man = make_maneuver(maneuver) if isinstance(maneuver, str) else maneuver
        n = int(round(control_period / physics_dt))
        if n < 1 or abs(n * physics_dt - control_period) > 1e-9:
            raise ValueError(f"control period {control_period} s is not a multiple of physics_dt {physics_dt} s")
        self.control_period = control_period
        self.n_sub = n
        self.duration = float(duration if duration is not None else man.duration)
        self._end_tick = int(round(self.duration / control_period))
        self.plant = Plant(cfg, man, seed=seed, physics_dt=physics_dt)
        self.encoder = FrameEncoder(self.contract)
        self.brake_unit = BrakeUnit(cfg.brake, self.plant.brakes,
                                    FrameDecoder(self.contract, consumed={BRAKE_CMD}), key=key, trip=trip)
        self._secoc_sync_id = self.contract["SecOcSync"].frame_id
        self.every = ticks_per_frame(self.contract, control_period)
        self.tick = 0
        self._cmd_for_tick = False
        self.truth: Truth = self.plant.truth()
        self.frames_sent = 0
        self._warm = False

    def warm_up(self) -> None:
        """Pay the compiled plant's first-call cost (numba loads each entry point on its
        first call: ~30 ms) now, on a throwaway plant, so that the first tick of a
        real-clock run is not late. Leaves this node untouched; idempotent."""
        if self._warm:
            return
        from .maneuvers import make_maneuver
        Plant(self.plant.config, make_maneuver("step-steer"), physics_dt=self.plant.dt, fast=self.plant.fast).step()
        self._warm = True

    # --------------------------------------------------------------- properties
    @property
    def t(self) -> float:
        return self.tick * self.control_period

    @property
    def sync_counter(self) -> int:
        return self.tick & 0xFFFF

    @property
    def done(self) -> bool:
        return self.tick >= self._end_tick or self.plant.rolled_over

    @property
    def outcome(self) -> str:
        return self.plant.outcome

    @property
    def stats(self) -> dict[str, Any]:
        return self.plant.stats

    # ------------------------------------------------------------------ frames
    def due(self, name: str) -> bool:
        """Whether ``name`` goes out on this tick (:func:`ticks_per_frame`)."""
        return self.tick % self.every[name] == 0

    def frames(self) -> list[can.Message]:
        """This tick's frames, in publish order (Sync last), timestamped t."""
        t = self.t
        pl = self.plant
        tr = pl.truth()
        self.truth = tr
        enc = self.encoder.encode
        due = self.due
        out = []
        if due("SecOcSync") or self.brake_unit.sync_pending:
            payload = self.brake_unit.sync_payload()
            if payload is not None:
                out.append(can.Message(arbitration_id=self._secoc_sync_id, data=payload, dlc=len(payload),
                                       is_extended_id=False, timestamp=t))
        if due("Steering") or due("Imu") or due("WheelSpeeds"):
            s = pl.sample_sensors(tr)      # one sample of every sensor (sensors.SensorModel)
            if due("Steering"):
                out.append(enc("Steering", {"SteerAngle": s["SteerAngle"], "SteerRate": s["SteerRate"],
                                            "SasStatus": 0}, timestamp=t))
            if due("Imu"):
                out.append(enc("Imu", {"YawRate": s["YawRate"], "AccelLat": s["AccelLat"],
                                       "AccelLong": s["AccelLong"], "ImuStatus": 0}, timestamp=t))
            if due("WheelSpeeds"):
                out.append(enc("WheelSpeeds", {"WheelSpeedFront": s["WheelSpeedFront"],
                                               "WheelSpeedRearLeft": s["WheelSpeedRearLeft"],
                                               "WheelSpeedRearRight": s["WheelSpeedRearRight"], "WssStatus": 0},
                               timestamp=t))
        if due("BrakeStatus"):
            out.append(enc("BrakeStatus", self.brake_unit.status_signals(t), timestamp=t))
        if due("PlantTruthA"):
            out.append(enc("PlantTruthA", {"RiTrue": tr.ri, "BetaTrue": tr.beta, "FzRearLeftNorm": tr.fz_rl_norm,
                                           "FzRearRightNorm": tr.fz_rr_norm}, timestamp=t))
        if due("PlantTruthB"):
            out.append(enc("PlantTruthB", {"WheelLiftLeft": int(tr.lift_left), "WheelLiftRight": int(tr.lift_right),
                                           "RolledOver": int(tr.rolled_over), "RollAngle": tr.roll,
                                           "SpeedTrue": tr.speed, "YawRateTrue": tr.yaw_rate,
                                           "FzFrontNorm": tr.fz_f_norm}, timestamp=t))
        if due("PlantTruthC"):
            out.append(enc("PlantTruthC", {"PosX": tr.x, "PosY": tr.y, "AccelLatTrue": tr.ay}, timestamp=t))
        out.append(enc("Sync", {"SyncCounter": self.sync_counter, "SimTime": t}, timestamp=t))
        return out

    def publish(self) -> list[can.Message]:
        """Send this tick's frames (Sync last); returns them."""
        return self.send(self.frames())

    def send(self, msgs: list[can.Message]) -> list[can.Message]:
        """Put ``msgs`` (a tick's :meth:`frames`, in their order) on the bus; returns them."""
        if self.bus is not None:
            send = self.bus.send
            for m in msgs:
                send(m)
        self.frames_sent += len(msgs)
        return msgs

    def handle(self, msg: can.Message) -> bool:
        """Give one received frame to the brake unit; True if it is the authentic BrakeCmd
        answering this tick's Sync."""
        bu = self.brake_unit
        res = bu.handle_frame(msg, self.t)
        if bu.accepted_last and int(res.signals["SyncEcho"]) == self.sync_counter & 0xFF:
            self._cmd_for_tick = True
        return self._cmd_for_tick

    def receive(self, timeout: float = 0.0) -> bool:
        """Drain the bus (non-blocking by default; ``timeout`` > 0 waits that long for the
        first frame). True once this tick's BrakeCmd has been seen."""
        if self.bus is None:
            return self._cmd_for_tick
        msg = self.bus.recv(timeout=timeout) if timeout > 0 else self.bus.recv(timeout=0)
        while msg is not None:
            self.handle(msg)
            msg = self.bus.recv(timeout=0)
        return self._cmd_for_tick

    def advance(self) -> None:
        """Integrate one control period (brake unit + hydraulics every physics step)."""
        pl = self.plant
        bu = self.brake_unit
        dt = pl.dt
        t0 = self.t
        for j in range(self.n_sub):
            bu.update(t0 + j * dt)
            pl._substep()
        self.tick += 1
        self._cmd_for_tick = False

    def summary(self) -> dict[str, Any]:
        st = dict(self.plant.stats)
        bu = self.brake_unit.counters
        return {
            "outcome": self.outcome,
            "sim_time": self.t,
            "ticks": self.tick,
            "vehicle": self.plant.config.name,
            "maneuver": self.plant.maneuver.name,
            "amplitude_deg": self.plant.maneuver.amplitude_deg,
            "speed": self.plant.speed0,
            "seed": self.plant.seed,
            "stats": st,
            "brake_unit": {"accepted": bu.accepted, "rejected": bu.rejected,
                           "rejected_by_status": dict(bu.rejected_by_status), "timeouts": bu.timeouts,
                           "auth_rejected": bu.auth_rejected, "auth_by_reason": dict(bu.auth_by_reason),
                           "secoc_key": self.brake_unit.secoc.has_key},
            "frames_sent": self.frames_sent,
        }


def run_plant(bus: can.BusABC, vehicle: VehicleConfig | str | Path | None = None,
              maneuver: Maneuver | str = "dlc", seed: int = 0, clock: str = "real",
              duration: float | None = None, lockstep_timeout: float = LOCKSTEP_TIMEOUT_S,
              stop: Callable[[], bool] | Any | None = None, control_period: float = 0.01,
              physics_dt: float = 0.001,
              on_wait: Callable[[float], None] | None = None, key=None, trip: int = 1) -> dict[str, Any]:
    """Run a :class:`PlantNode` on ``bus`` to the end (duration or rollover).

    ``clock="real"``: publish / receive / advance on the wall clock every control
    period. Simulated time always advances by exactly one period per tick; if a tick
    overruns its deadline it is counted (``overruns``) and the next tick takes the next
    slot of the wall-clock grid still ahead, rather than bursting to catch up (the grid's
    phase stays put), so the achieved ``real_time_factor`` (simulated / wall time) is
    reported honestly - never silently stretched.

    ``clock="lockstep"``: after publish(), wait (blocking recv in small slices) until the
    RCU's BrakeCmd for this Sync arrives; simulated time does not move meanwhile, however
    long the machine takes. ``lockstep_timeout`` wall seconds without it is a liveness
    failure (the RCU is not there or died): :class:`LockstepStalled`, not a step taken
    without the command. ``on_wait(s)``, if given, is called while waiting with the wall
    seconds waited (for hints to a human; it must not touch the node).

    ``stop``: a callable returning True, or an object with ``is_set()`` (threading.Event),
    ends the run early. Returns :meth:`PlantNode.summary` plus timing figures.
    """
    if clock not in ("real", "lockstep"):
        raise ValueError(f"clock must be 'real' or 'lockstep', got {clock!r}")
    node = PlantNode(bus, vehicle, maneuver, seed=seed, control_period=control_period,
                     physics_dt=physics_dt, duration=duration, key=key, trip=trip)
    return run_node(node, clock, lockstep_timeout, stop, on_wait)


def run_node(node: PlantNode, clock: str = "real", lockstep_timeout: float = LOCKSTEP_TIMEOUT_S,
             stop: Callable[[], bool] | Any | None = None,
             on_wait: Callable[[float], None] | None = None) -> dict[str, Any]:
    """:func:`run_plant` on a node built beforehand: its start-up (imports, the compiled
    plant, the vehicle) is then paid before the run, not at the start of a real-clock run
    where a controller on the same bus is already counting time."""
    if clock not in ("real", "lockstep"):
        raise ValueError(f"clock must be 'real' or 'lockstep', got {clock!r}")
    control_period = node.control_period

    def stopped() -> bool:
        if stop is None:
            return False
        if hasattr(stop, "is_set"):
            return bool(stop.is_set())
        return bool(stop())

    waits: list[float] = []
    if clock == "real":
        node.warm_up()
    wall0 = time.monotonic()
    if clock == "real":
        overruns = _run_real_clock(node, control_period, stopped)
    else:
        overruns = 0
        _run_lockstep(node, lockstep_timeout, stopped, on_wait, waits)
    node.publish()  # final state, so a log ends with the truth at the end time
    wall = time.monotonic() - wall0
    out = node.summary()
    out.update({
        "clock": clock,
        "wall_time": wall,
        "real_time_factor": node.t / wall if wall > 0 else math.inf,
        "overruns": overruns,
        "lockstep_wait_mean_ms": 1e3 * sum(waits) / len(waits) if waits else 0.0,
        "lockstep_wait_max_ms": 1e3 * max(waits) if waits else 0.0,
        "stopped_early": not node.done,
    })
    return out


SPIN_SHARE = 0.05   # of a period: the most a tick spins before its start (dbc.clock.WallClock)


def _run_real_clock(node: PlantNode, period: float, stopped: Callable[[], bool]) -> int:
    """Ticks on the wall-clock grid ``base + k * period``; returns the overrun count.

    One wake-up a tick, at its start t_{k+1}: take the RCU's answer to Sync k off the
    bus, integrate period k with it, then send tick k+1's frames (Sync last) -- the same
    order as lock-step (publish k, command k, advance k, publish k+1), so the command
    answering a Sync acts on the period after it if it arrives within that period. A
    wake-up is what an ordinary process pays most for beside CPU hogs (it waits for the
    CPU), so the tick has one. The wait spins at most ``SPIN_SHARE`` of the period (the
    default 200 us would be a fifth of a core at 1 kHz)."""
    from dbc.clock import WallClock

    wc = WallClock(spin=min(WallClock().spin, SPIN_SHARE * period))
    base = wc.now()
    k = 0                                    # wall-clock grid slot of this tick: base + k * period
    overruns = 0
    if node.done or stopped():
        return 0
    node.publish()
    while True:
        k += 1
        wc.sleep_until(base + k * period)
        node.receive()
        node.advance()
        if node.done or stopped():
            return overruns
        node.publish()
        now = wc.now()
        if now > base + (k + 1) * period:
            overruns += 1
            # no catch-up burst: the next tick takes the next slot still ahead, so the
            # phase of the grid (which a free-running RCU is aligned to) stays put
            k = int((now - base) // period)


def _run_lockstep(node: PlantNode, lockstep_timeout: float, stopped: Callable[[], bool],
                  on_wait: Callable[[float], None] | None, waits: list[float]) -> None:
    """One period per answered Sync; the wall seconds each answer took go to ``waits``."""
    while not node.done and not stopped():
        node.publish()
        t_wait = time.monotonic()
        got = node.receive()
        while not got:
            waited = time.monotonic() - t_wait
            if waited > lockstep_timeout:
                raise LockstepStalled(
                    f"lock-step: no BrakeCmd answering Sync {node.sync_counter} (t = {node.t:.3f} s) "
                    f"within {lockstep_timeout:g} s: is a controller with --clock sync on this bus?")
            if on_wait is not None:
                on_wait(waited)
            got = node.receive(timeout=min(0.005, lockstep_timeout - waited))
        waits.append(time.monotonic() - t_wait)
        node.advance()
