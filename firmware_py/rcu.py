"""The RCU: one fixed-rate control cycle over CAN, openpilot style.

Each :meth:`Rcu.cycle` (or each valid ``Sync`` in lock-step, :meth:`Rcu.service_sync`):

1. RX: drain the bus without blocking; every frame is decoded once
   (``dbc.codec.FrameDecoder``); the newest accepted frame of each message is kept,
   everything else is counted per message and per kind (``counters``).
2. validate (:meth:`Rcu._validate`, input_validation.py): timeouts, E2E state, content,
   stuck, plausibility. Validity is decided here, once; ``InputValidator.evaluate``
   returns the validated values (:class:`~.input_validation.Inputs`) and the rest of
   the cycle uses only those.
3. estimate (:meth:`Rcu._estimate_state`, state_estimator.py): LPV Kalman filter on
   [beta, psi_dot]; rollover index (rollover_index.py): eq. (29), eq. (26), and their fusion.
4. command (:meth:`Rcu._command`): supervise (supervisor.py, which also holds the
   loop's warnings), then control (control_laws.py, wheel slips included) and
   allocation (brake_allocation.py) -- or, without valid inputs, a ramp of the demand to zero.
5. TX: ``BrakeCmd`` (SyncEcho = the last Sync's SyncCounter mod 256), SecOC-signed
   (``dbc.secoc``); ``RcuStatus``, ``RcuEstimate``, E2E-protected; every cycle, whatever
   arrived. Without a key, or without a recent authentic ``SecOcSync`` from the brake
   unit, no ``BrakeCmd`` goes out (it could not be verified) and the RCU is held out of
   ACTIVE/DEGRADED (FAILSAFE).

Nothing raises out of a cycle: an internal error is counted, forces FAILSAFE (the
demand ramps to zero), and the status frames still go out.

The firmware knows the vehicle only through its calibration and the bus: it never
imports ``plant_sim``.
"""
from __future__ import annotations

import gc
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import can

from dbc.clock import CONTROL_RATE_MAX_HZ as RATE_MAX_HZ, CONTROL_RATE_MIN_HZ as RATE_MIN_HZ
from dbc.codec import Contract, DecodedFrame, DecodeStatus, FrameDecoder, FrameEncoder, load_contract
from dbc.secoc import SYNC as SECOC_SYNC, CommandSigner, Key, Verdict

from .bicycle_model import BicycleModel
from .brake_allocation import BrakeAllocator
from .calibration import Calibration
from .control_laws import LAW_CODES, LawInput, make_law, rear_wheel_slips
from .input_validation import CONSUMED, F_STUCK, F_YAW, Fault, Health, InputValidator
from .redundancy import NO_VALUE_FAULTS, AnalyticRedundancy, ValueFaults
from .rollover_index import RolloverIndex, fuse
from .state_estimator import FilterState, StateEstimator
from .supervisor import CycleWarnings, Mode, SpeedGate, Supervisor, WarningHold

F_LOW_SPEED, F_DEADLINE, F_SYNC = int(Fault.LOW_SPEED), int(Fault.DEADLINE_OVERRUN), int(Fault.SYNC_LOST)

# Sync statuses whose CRC was good: each new SyncCounter among them is a control tick
_SYNC_TICKS = (DecodeStatus.OK, DecodeStatus.COUNTER_JUMP, DecodeStatus.COUNTER_REPEATED)
# enum members for the hot path (an attribute lookup on an Enum class is slow)
_NOT_CONSUMED, _BUS_STATUSES = DecodeStatus.NOT_CONSUMED, (DecodeStatus.ERROR_FRAME, DecodeStatus.EXTENDED_ID)
_RUNNING, _DIVERGED = FilterState.RUNNING, FilterState.DIVERGED

MAX_FRAMES_PER_DRAIN = 2000  # a flooding bus cannot starve the cycle (the rest waits)
MAX_PENDING = 4096
_SYNC_KIND = {Verdict.OK: "accepted", Verdict.REPEAT: "superseded"}   # counter kinds; mac/freshness are rejections
SECOC_MAX_AGE_SYNCS = 3      # sign only within this many SecOcSync periods of the last authentic one


class EstimateValues(NamedTuple):
    """Telemetry: beta_hat (rad), psi_dot_hat (rad/s), RI eq. (29), RI eq. (26), RI used."""

    beta: float
    yaw_rate: float
    ri_model: float
    ri_measured: float
    ri_control: float


_NAN_ESTIMATE = EstimateValues(math.nan, math.nan, math.nan, math.nan, math.nan)


class _Cycle:
    """What one cycle has established so far, handed from validate to estimate to
    command: the validator's health and inputs, the speed gate, this cycle's model, and
    the verdict (fault bits, critical/degraded, reasons) that each step may add to."""

    __slots__ = ("now", "dt", "health", "speed", "speed_ok", "sensors_ok", "brakes_ok", "brake_moment", "dm",
                 "faults", "critical", "degraded", "use_measured", "reasons", "values", "ri_measured", "slips")

    def __init__(self, now: float, dt: float, health: Health) -> None:
        self.now, self.dt, self.health = now, dt, health
        self.faults = health.faults
        self.critical, self.degraded = health.critical, health.degraded
        self.use_measured = False            # the law should use the measurements, not the estimate
        self.reasons = list(health.reasons)
        self.values = NO_VALUE_FAULTS        # analytic redundancy's verdict (redundancy.py)


def frames_rejected(counters: dict[str, dict[str, int]]) -> int:
    """THE count of rejected frames, from :attr:`Rcu.counters` (or a summary's
    ``counters``): frames of the messages the RCU consumes that it received and did not
    use, because they failed a transport check (CRC, alive counter, DLC, range) or a
    content check (range, rate, sensor status) -- ``received - accepted - superseded``
    per consumed message. Not rejections, and counted apart: ``superseded`` frames (valid,
    but a newer one came in the same cycle), frames of messages the RCU does not consume
    (``not_consumed``, e.g. the bench's PlantTruth), unknown IDs (``unknown``), error
    frames (``bus``) and frames dropped from a full queue (``rcu.pending_overflow``)."""
    total = 0
    for name in CONSUMED + (SECOC_SYNC,):    # SecOcSync: received - accepted (newer) - superseded (repeats)
        per = counters.get(name)
        if per:
            total += per.get("received", 0) - per.get("accepted", 0) - per.get("superseded", 0)
    return total


def _without_faulty(inp: LawInput, vf: ValueFaults) -> LawInput:
    """``inp`` with the signals that have a value fault (and what is computed from them:
    eq. (26) from a_y) replaced by nan."""
    nan = math.nan
    out = inp
    if vf.gyro:
        out = out._replace(yaw_rate=nan)
    if vf.accel_lat:
        out = out._replace(ri=nan, accel_lat=nan)
    if vf.steer:
        out = out._replace(steer_angle=nan, steer_rate=nan)
    return out


def _resolutions(contract: Contract) -> dict[str, float]:
    """DBC resolution (scale) of the signals the redundancy monitor checks for repeats."""
    out = {}
    for msg, sig in (("Imu", "YawRate"), ("Imu", "AccelLat"), ("Steering", "SteerAngle")):
        out[sig] = float(contract[msg].cantools_message.get_signal_by_name(sig).scale)
    return out


def value_fault_monitor(calibration: Calibration, period: float, contract: Contract | None = None) -> AnalyticRedundancy:
    """The RCU's analytic-redundancy monitor for ``calibration`` at ``period`` s."""
    return AnalyticRedundancy(calibration, period, _resolutions(contract or load_contract()))


class Rcu:
    """Rollover control unit on ``bus`` (a python-can ``Bus``).

    ``law`` is ``paper`` | ``threshold`` | ``off``; ``rate_hz`` 50..1000 (the cycle
    period the filter and the rate limits assume when no cycle time is known yet).
    """

    def __init__(self, bus: can.BusABC, calibration: Calibration, law: str = "paper",
                 rate_hz: float = 100.0, contract: Contract | None = None, key: Key | None = None) -> None:
        if not (RATE_MIN_HZ <= float(rate_hz) <= RATE_MAX_HZ):
            raise ValueError(f"rate_hz = {rate_hz!r}: must be in [{RATE_MIN_HZ:g}, {RATE_MAX_HZ:g}] Hz")
        self._bus = bus
        self.cal = calibration
        self.law_name = law
        self._law = make_law(law, calibration)  # raises ValueError for an unknown law
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.contract = contract or load_contract()
        self._encoder = FrameEncoder(self.contract)
        self._decoder = FrameDecoder(self.contract, consumed=CONSUMED)
        # SecOC: no key -> no signer: no BrakeCmd, never ACTIVE (checked at start-up by the CLI)
        self._signer = CommandSigner(key, self.contract) if key is not None else None
        self._secoc_sync_id = self.contract[SECOC_SYNC].frame_id
        self._secoc_max_age = SECOC_MAX_AGE_SYNCS * self.contract[SECOC_SYNC].cycle_time * self.rate_hz
        self._secoc_cycle: int | None = None     # cycle count when the epoch in use was adopted
        self._val = InputValidator(calibration, self.contract)
        self._redundancy = value_fault_monitor(calibration, self.period, self.contract)
        self._model = BicycleModel(calibration.vehicle)
        self._est = StateEstimator(calibration)
        self._ri = RolloverIndex.from_vehicle(calibration.vehicle)
        self._ri_ax = calibration.control.ri_with_accel_long
        self._alloc = BrakeAllocator(calibration.vehicle, calibration.actuator)
        p = calibration.vehicle
        self._rear_load = p.m * p.g * p.l_f / p.l   # static rear axle load (N), from eq. (21)
        self._sup = Supervisor(calibration)
        self._gate = SpeedGate(calibration.control.min_speed, calibration.control.min_speed_hysteresis)
        self._pending: list[DecodedFrame] = []
        self._counters: dict[str, dict[str, int]] = {}
        self._last_now: float | None = None
        self._deadline_misses = 0
        self._sync_lost_pending = False
        self._last_sync_tick: int | None = None
        self._ran = 0
        self._warnings = CycleWarnings()
        self._diverged = WarningHold(calibration.supervisor.recovery_time)
        self._tyre_friction = calibration.estimator.tyre_friction
        self._fault_bits = 0
        self._demand = (0.0, 0.0)
        self._estimate = _NAN_ESTIMATE
        self._filter_state = FilterState.HOLD_LOW_SPEED
        self._speed = 0.0
        self._sim_time: float | None = None
        self.cycles = 0
        self.reasons: list[str] = []
        self.last_error: str = ""

    # --- read-only telemetry ---------------------------------------------------------
    @property
    def mode(self) -> Mode:
        return self._sup.mode

    @property
    def fault_bits(self) -> int:
        return self._fault_bits

    @property
    def counters(self) -> dict[str, dict[str, int]]:
        """Per message (or ``unknown``, ``bus``, ``rcu``, ``tx``) per kind. Frame kinds:
        ``received``, ``accepted``, ``superseded`` (a newer accepted frame came in the same
        cycle) and the rejections (decode statuses such as ``crc_error``,
        ``counter_repeated``, ``wrong_dlc``; content: ``range``, ``rate``,
        ``status_init``, ``status_fault``). Event kinds: ``timeout`` (onsets)."""
        return {k: dict(v) for k, v in self._counters.items()}

    @property
    def frames_rejected(self) -> int:
        """:func:`frames_rejected` of this RCU's counters."""
        return frames_rejected(self._counters)

    @property
    def deadline_misses(self) -> int:
        return self._deadline_misses

    @property
    def last_demand(self) -> tuple[float, float]:
        """(left, right) pressure demand in bar, as last sent."""
        return self._demand

    @property
    def estimate(self) -> EstimateValues:
        return self._estimate

    @property
    def filter_state(self) -> FilterState:
        return self._filter_state

    @property
    def speed(self) -> float:
        """Vehicle speed the RCU uses (m/s), from the wheel speeds."""
        return self._speed

    @property
    def nis(self) -> tuple[float, float]:
        """(last NIS, its moving average) of the Kalman filter (chi-square, 2 dof, mean 2)."""
        return self._est.nis, self._est.nis_mean

    @property
    def sim_time(self) -> float | None:
        """SimTime of the last valid Sync (None before the first)."""
        return self._sim_time

    @property
    def transitions(self) -> list[tuple[float, str, str, str]]:
        return list(self._sup.transitions)

    # --- inputs from the runner -----------------------------------------------------
    def report_deadline_misses(self, total: int) -> None:
        """The scheduler's running total of missed deadlines (published in RcuStatus)."""
        self._deadline_misses = int(total)

    def note_sync_lost(self) -> None:
        """The lock-step runner saw no Sync for too long (RcuFaults bit 15)."""
        self._sync_lost_pending = True

    # --- the cycle ------------------------------------------------------------------
    def cycle(self, now: float) -> None:
        """One full cycle at time ``now`` (s): RX drain, ..., TX. Never raises."""
        try:
            self._drain(sync=False)
        except Exception as exc:  # a broken bus must not stop the status
            self._count("rcu", "exception")
            self.last_error = f"rx: {type(exc).__name__}: {exc}"
        self._run(now)

    def service_sync(self, first: can.Message | None = None, max_cycles: int | None = None) -> int:
        """Lock-step: drain the bus; each valid ``Sync`` runs one cycle at its SimTime
        with the frames that arrived before it. ``first`` is a frame already taken off
        the bus by the caller; ``max_cycles`` stops draining after that many cycles (the
        rest stays queued). Returns the number of cycles run."""
        self._ran = 0
        try:
            if first is not None:
                self._ingest(first, sync=True)
            if max_cycles is None or self._ran < max_cycles:
                self._drain(sync=True, max_cycles=max_cycles)
        except Exception as exc:
            self._count("rcu", "exception")
            self.last_error = f"rx: {type(exc).__name__}: {exc}"
        return self._ran

    def _drain(self, sync: bool, max_cycles: int | None = None) -> None:
        recv = self._bus.recv
        ingest = self._ingest
        for _ in range(MAX_FRAMES_PER_DRAIN):
            msg = recv(timeout=0)
            if msg is None:
                return
            ingest(msg, sync)
            if max_cycles is not None and self._ran >= max_cycles:
                return

    def _ingest(self, msg: can.Message, sync: bool) -> None:
        res = self._decoder.decode(msg)
        name = res.name
        status = res.status
        if res.frame_id == self._secoc_sync_id and not msg.is_extended_id and not msg.is_error_frame:
            self._on_secoc_sync(msg)
            return
        if name is None or status is _NOT_CONSUMED:
            key = "bus" if status in _BUS_STATUSES else ("unknown" if name is None else name)
            self._count(key, status.value)
            return
        pending = self._pending
        if len(pending) >= MAX_PENDING:
            pending.pop(0)
            self._count("rcu", "pending_overflow")
        pending.append(res)
        if sync and name == "Sync" and status in _SYNC_TICKS:
            # A Sync with a good CRC is a tick even after lost Syncs (its alive counter
            # then jumps): skipping it would stop the status (SG4). A repeated
            # SyncCounter (a duplicated frame) is not a new tick.
            tick = int(res.signals["SyncCounter"])
            if tick == self._last_sync_tick:
                return
            if not res.ok:
                self._sync_lost_pending = True
            self._last_sync_tick = tick
            self._sim_time = res.signals["SimTime"]
            self._run(self._sim_time)
            self._ran += 1

    def _on_secoc_sync(self, msg: can.Message) -> None:
        """The brake unit's freshness sync: adopted only when authentic and newer."""
        if self._signer is None:
            self._count(SECOC_SYNC, "received")
            self._count(SECOC_SYNC, Verdict.NO_KEY.value)
            return
        verdict = self._signer.on_sync(bytes(msg.data))
        self._count(SECOC_SYNC, "received")
        self._count(SECOC_SYNC, _SYNC_KIND.get(verdict, verdict.value))
        if verdict is Verdict.OK:
            self._secoc_cycle = self.cycles

    @property
    def secoc_ready(self) -> bool:
        """A key and an epoch adopted recently enough that the brake unit still accepts it."""
        return (self._signer is not None and self._secoc_cycle is not None
                and self.cycles - self._secoc_cycle <= self._secoc_max_age)

    def _count(self, key: str, kind: str, n: int = 1) -> None:
        per = self._counters.get(key)
        if per is None:
            per = self._counters[key] = {}
        per[kind] = per.get(kind, 0) + n

    def _run(self, now: float) -> None:
        try:
            self._process(now)
        except Exception as exc:  # internal error: count it, fail safe, keep sending
            self._count("rcu", "exception")
            self.last_error = f"{type(exc).__name__}: {exc}"
            try:
                self._sup.force_failsafe(now, f"internal error: {type(exc).__name__}")
                self._law.reset()
                self._demand = self._alloc.ramp_to_zero(self.period)
            except Exception:
                self._demand = (0.0, 0.0)
        self.cycles += 1
        if not self.secoc_ready and self._sup.mode in (Mode.ACTIVE, Mode.DEGRADED):
            # its commands could not be authenticated: do not pretend to control
            self._sup.force_failsafe(now, "SecOC: no key" if self._signer is None else "SecOC: no recent SecOcSync")
            self._law.reset()
            self._demand = self._alloc.ramp_to_zero(self.period)
        self._transmit(now)

    def _process(self, now: float) -> None:
        """One cycle's decisions: validate, estimate, command (module docstring)."""
        c = self._validate(now, self._step_time(now))
        self._estimate_state(c)
        self._command(c)

    def _step_time(self, now: float) -> float:
        """Time since the last cycle (s): the nominal period at the first one, 0 for a
        non-finite or backwards clock, at most 100 ms (after a long gap the rate limits
        and the filter see no more)."""
        last = self._last_now
        dt = self.period if last is None else now - last
        if not math.isfinite(dt) or dt < 0:
            dt = 0.0
        if dt > 0.1:
            dt = 0.1
        self._last_now = now
        return dt

    # --- 1-2. validate ---------------------------------------------------------------
    def _validate(self, now: float, dt: float) -> _Cycle:
        """Frames in arrival order, the cycle-level checks, the speed gate, this cycle's
        model (ZOH at v, brake moment) and the yaw-rate plausibility."""
        val = self._val
        val.start_cycle()
        self._take_frames(now)
        health = val.evaluate(now)
        for n in health.new_timeouts:
            self._count(n, "timeout")
        c = _Cycle(now, dt, health)
        valid, inp = health.valid, health.inputs
        wss_ok = valid["WheelSpeeds"]
        c.brakes_ok = brakes_ok = valid["BrakeStatus"]
        c.sensors_ok = sensors_ok = valid["Steering"] and valid["Imu"] and wss_ok
        c.speed = v = self._speed = inp.speed if wss_ok else 0.0
        c.speed_ok = speed_ok = self._gate.update(v)
        if wss_ok and not speed_ok:
            c.faults |= F_LOW_SPEED
        # yaw moment the brakes actually produce (eq. 10), from BrakeStatus; without it
        # the last demand (it only feeds the filter: FAILSAFE anyway)
        p_l, p_r = (inp.pressure_left, inp.pressure_right) if brakes_ok else self._demand
        # 380 P per wheel, but no more than the tyre can transmit
        c.brake_moment = self._alloc.tyre_limited_moment(p_l, p_r, self._ri.from_accel(inp.accel_lat),
                                                         self._rear_load, self._tyre_friction)
        c.dm = self._model.zoh(v, dt) if (sensors_ok and speed_ok and dt > 0) else None
        # eq. (26) from the measured accelerations and the rear wheel slips, once: for the
        # redundancy check, the estimate and the law
        c.ri_measured = self._ri.from_accel(inp.accel_lat, inp.accel_long if self._ri_ax else 0.0)
        c.slips = rear_wheel_slips(inp.wheel_front, inp.wheel_rear_left, inp.wheel_rear_right)
        p_max = p_l if p_l >= p_r else p_r   # max(p_l, p_r)
        self._check_plausibility(c, p_max)
        self._check_values(c, p_max)
        return c

    def _take_frames(self, now: float) -> None:
        """Every pending frame through the validator, counted per message and kind."""
        on_frame = self._val.on_frame
        counters = self._counters
        for res in self._pending:
            kind = on_frame(res, now)
            per = counters.get(res.name)
            if per is None:
                per = counters[res.name] = {}
            per["received"] = per.get("received", 0) + 1
            per[kind] = per.get(kind, 0) + 1
        self._pending.clear()

    def _check_plausibility(self, c: _Cycle, pressure_max_bar: float) -> None:
        """Yaw rate against the open-loop steering model (DEGRADED, and the law uses the
        measurements). The gyro against a_y / v is the redundancy's W2 (_check_values)."""
        if not c.sensors_ok:
            self._val.plausibility(c.now, c.dt, False, None, 0.0, 0.0)   # resets the residuals
            return
        if self._val.plausibility(c.now, c.dt, c.speed_ok, c.dm, c.brake_moment, pressure_max_bar):
            c.faults |= F_YAW
            c.degraded = c.use_measured = True
            c.reasons.append("yaw rate disagrees with the steering model")

    def _check_values(self, c: _Cycle, pressure_max_bar: float) -> None:
        """Analytic redundancy (redundancy.py): a gyro, a_y or steering value that
        disagrees with the physics is invalid (DEGRADED, the law does without it); a
        gyro/a_y disagreement nothing can attribute is critical."""
        inp = c.health.inputs
        # the larger rear slip (braked: either wheel behind the front; spinning: the rear
        # axle's mean ahead of or behind it, where the yaw terms +-r b/2 cancel); 1 when the
        # measured pressure asks more of a tyre than its friction (the brake moment was
        # tyre-limited): that tyre is past its peak
        front = inp.wheel_front
        # a rear wheel faster than the front one spins (in a turn the inner is slower, the
        # outer faster only by r b/2: well below the slip limit)
        ahead = max(abs(0.5 * (inp.wheel_rear_left + inp.wheel_rear_right) - front),
                    inp.wheel_rear_left - front, inp.wheel_rear_right - front)
        spin = ahead / (front if front > 1.0 else 1.0)
        slip = max(*c.slips, spin)
        unlimited = self._alloc.yaw_moment_of(inp.pressure_left, inp.pressure_right)
        if c.brakes_ok and abs(unlimited) > abs(c.brake_moment) + 1.0:
            slip = 1.0
        vf = c.values = self._redundancy.update(
            c.now, c.dt, c.sensors_ok and c.speed_ok, inp.imu_fresh, inp.steer_fresh, inp.yaw_rate, inp.accel_lat,
            inp.steer_angle, inp.wheel_rear_left, inp.wheel_rear_right, c.speed, pressure_max_bar, c.brake_moment,
            c.ri_measured, slip, inp.accel_long, inp.wheel_front)
        if not (vf.gyro or vf.accel_lat or vf.steer or vf.imu_inconsistent):
            return
        c.faults |= F_YAW
        if vf.reasons:
            c.reasons.extend(vf.reasons)
        if vf.imu_inconsistent:
            c.critical = True
        else:
            c.degraded = c.use_measured = True
        if self._redundancy.frozen():
            c.faults |= F_STUCK

    # --- 3-4. estimate ---------------------------------------------------------------
    def _estimate_state(self, c: _Cycle) -> None:
        """Kalman filter step (or hold/invalidate), its divergence hold, and the
        rollover indices eq. (29), eq. (26) and their fusion."""
        inp = c.health.inputs
        if c.sensors_ok and c.dt > 0:
            z = (inp.yaw_rate, inp.accel_lat) if inp.imu_fresh else None
            est = self._est.step(c.dt, c.speed, inp.steer_angle, c.brake_moment, z, active=c.speed_ok, dm=c.dm)
        elif c.sensors_ok:
            est = self._est.current()
        else:
            est = self._est.invalidate()
        state = self._filter_state = est.state
        diverged = state is _DIVERGED
        if diverged:
            c.reasons.append("filter diverged (reset)")
        if self._diverged.update(c.now, diverged):   # the estimate is suspect for recovery_time
            c.degraded = c.use_measured = True
        if not c.sensors_ok:
            self._estimate = _NAN_ESTIMATE
            return
        ri = self._ri
        ax = inp.accel_long if self._ri_ax else 0.0
        ri_meas = c.ri_measured
        if state is _RUNNING:
            ri_mod = ri.from_accel(self._model.lateral_accel(est.beta, est.yaw_rate, inp.steer_angle, c.speed), ax)
        else:
            ri_mod = ri_meas
        self._estimate = EstimateValues(est.beta, est.yaw_rate, ri_mod, ri_meas, fuse(ri_mod, ri_meas))

    # --- 5. supervise, control, allocate ---------------------------------------------
    def _command(self, c: _Cycle) -> None:
        """The loop's own warnings, the supervisor's decision, then the law and the
        allocation -- or, without control, the demand ramped to zero."""
        deadline, sync_lost = self._warnings.update(c.now, self._deadline_misses, self._val.sync_jumps,
                                                    self._sync_lost_pending)
        self._sync_lost_pending = False
        if deadline:
            c.faults |= F_DEADLINE
            c.degraded = True
        if sync_lost:
            c.faults |= F_SYNC
            c.degraded = True
        reasons = c.reasons
        decision = self._sup.step(c.now, c.dt, critical=c.critical, all_seen=c.health.all_seen,
                                  degraded=c.degraded, use_measured=c.use_measured, speed_ok=c.speed_ok,
                                  reason="; ".join(reasons) if reasons else "", heard=c.health.heard)
        if decision.control and c.sensors_ok and c.brakes_ok:
            request = self._law.step(self._law_input(c, decision.use_measured), c.dt)
            self._demand = self._alloc.step(request, c.dt, decision.pressure_scale)
        else:
            self._law.reset()
            self._demand = self._alloc.ramp_to_zero(c.dt)
        self._fault_bits = int(c.faults) & 0xFFFF
        self.reasons = reasons

    def _law_input(self, c: _Cycle, use_measured: bool) -> LawInput:
        """The law's view: the estimate, or the measurements when the supervisor says
        the estimate is suspect; the rear wheel slips for its slip limiter."""
        inp, e = c.health.inputs, self._estimate
        slip_l, slip_r = c.slips
        meas = (inp.steer_angle, inp.steer_rate, inp.accel_lat, inp.accel_long, inp.pressure_left,
                inp.pressure_right)
        if use_measured:
            vf = c.values   # a signal with a value fault is not there (nan): no law can brake on it
            if vf.gyro or vf.accel_lat or vf.steer:
                return _without_faulty(LawInput(inp.yaw_rate, e.ri_measured, c.speed, slip_l, slip_r, *meas), vf)
            return LawInput(inp.yaw_rate, e.ri_measured, c.speed, slip_l, slip_r, *meas)
        return LawInput(e.yaw_rate, e.ri_control, c.speed, slip_l, slip_r, *meas)

    def _transmit(self, now: float) -> None:
        mode = int(self._sup.mode)
        left, right = self._demand
        e = self._estimate
        sync_echo = self._val.sync_counter or 0
        if self.secoc_ready:
            self._send_brake_cmd(now, left, right, sync_echo & 0xFF)
        else:
            self._count("tx", "secoc_not_ready")
        frames = (
            ("RcuStatus", {"RcuMode": mode, "RiControl": e.ri_control, "RcuFaults": self._fault_bits,
                           "DeadlineMisses": self._deadline_misses % 4096,
                           "FilterState": int(self._filter_state), "ControlLaw": LAW_CODES[self.law_name]}),
            ("RcuEstimate", {"BetaEst": e.beta, "YawRateEst": e.yaw_rate, "RiModel": e.ri_model,
                             "RiMeasured": e.ri_measured}),
        )
        send, encode = self._bus.send, self._encoder.encode
        for name, values in frames:
            try:
                send(encode(name, values, timestamp=now))
            except Exception as exc:  # e.g. can.CanOperationError on a full TX queue
                self._count("tx", "send_error")
                self.last_error = f"tx {name}: {type(exc).__name__}: {exc}"

    def _send_brake_cmd(self, now: float, left: float, right: float, sync_echo: int) -> None:
        """Encode, sign (SecOC: freshness byte and MAC), send."""
        try:
            msg = self._encoder.encode("BrakeCmd", {"PressureDemandLeft": left, "PressureDemandRight": right,
                                                "SyncEcho": sync_echo}, timestamp=now)
            signed = self._signer.sign(msg.data)
            if signed is None:   # the epoch's 256 message counts are used up: wait for a sync
                self._count("tx", "secoc_exhausted")
                return
            msg.data = signed
            self._bus.send(msg)
        except Exception as exc:  # e.g. can.CanOperationError on a full TX queue
            self._count("tx", "send_error")
            self.last_error = f"tx BrakeCmd: {type(exc).__name__}: {exc}"

    # --- summary --------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        e = self._estimate
        return {
            "law": self.law_name,
            "rate_hz": self.rate_hz,
            "cycles": self.cycles,
            "mode": self.mode.name,
            "fault_bits": self._fault_bits,
            "faults": [f.name for f in Fault if self._fault_bits & f],
            "filter_state": self._filter_state.name,
            "nis_mean": self._est.nis_mean if math.isfinite(self._est.nis_mean) else None,
            "deadline_misses": self._deadline_misses,
            "last_demand_bar": list(self._demand),
            "estimate": {k: (None if not math.isfinite(x) else x) for k, x in e._asdict().items()},
            "frames_rejected": self.frames_rejected,
            "counters": self.counters,
            "transitions": [list(t) for t in self._sup.transitions[-20:]],
            "last_error": self.last_error,
        }


def run_controller(bus: can.BusABC, calibration: Calibration, law: str = "paper", rate_hz: float = 100.0,
                   clock: str = "real", duration: float | None = None,
                   stop_event: threading.Event | None = None,
                   contract: Contract | None = None,
                   on_idle: Callable[[float], None] | None = None, key: Key | None = None) -> dict[str, Any]:
    """Run an :class:`Rcu` on ``bus`` until ``duration`` or ``stop_event``.

    - ``clock="real"``: a :class:`dbc.clock.FixedRateScheduler` on the wall clock at
      ``rate_hz`` (absolute deadlines, missed ones skipped and counted, reported in
      RcuStatus.DeadlineMisses); ``duration`` in wall-clock seconds. The garbage
      collector is disabled meanwhile (openpilot practice: no GC pauses in the loop).
    - ``clock="sync"``: lock-step; a blocking receive loop, one cycle per valid
      ``Sync``; ``duration`` in simulated seconds (SimTime since the first Sync). Time
      is the Sync's SimTime and nothing else: no wall-clock decision, so a slow
      machine gives the same frames as a fast one. Lost Syncs show as SyncCounter
      jumps (Sync lost, from simulated evidence); while none comes, simulated time
      stands still and the RCU waits. ``on_idle(s)`` is called with the wall seconds
      since the last Sync (or the start) on every empty receive: for hints to a
      human only, it must not touch the RCU.

    Returns the RCU summary plus the loop's timing figures.
    """
    if clock not in ("real", "sync"):
        raise ValueError(f"clock = {clock!r}: choose real or sync")
    rcu = Rcu(bus, calibration, law=law, rate_hz=rate_hz, contract=contract, key=key)
    stop = stop_event or threading.Event()
    cycle_cpu: list[float] = []
    extra: dict[str, Any] = {"clock": clock}
    try:
        if clock == "real":
            extra.update(_run_real(rcu, rate_hz, duration, stop, cycle_cpu))
        else:
            _run_sync(rcu, bus, duration, stop, cycle_cpu, on_idle)
    except KeyboardInterrupt:
        extra["interrupted"] = True
    out = rcu.summary()
    out.update(extra)
    out["cycle_cpu_us"] = _percentiles(sorted(cycle_cpu))
    return out


def _percentiles(xs: list[float]) -> dict[str, float | None]:
    if not xs:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    def q(p: float) -> float:
        return xs[min(len(xs) - 1, int(p * (len(xs) - 1) + 0.5))] * 1e6
    return {"p50": q(0.5), "p99": q(0.99), "max": xs[-1] * 1e6, "n": len(xs)}


def _run_real(rcu: Rcu, rate_hz: float, duration: float | None, stop: threading.Event,
              cycle_cpu: list[float]) -> dict[str, Any]:
    from dbc.clock import FixedRateScheduler, WallClock

    wall = WallClock()
    sched = FixedRateScheduler(wall, 1.0 / rate_hz)
    t_end = None if duration is None else wall.now() + duration
    gc_was = gc.isenabled()
    gc.disable()
    try:
        while not stop.is_set():
            t = sched.wait_next()
            if t_end is not None and t >= t_end:
                break
            rcu.report_deadline_misses(sched.deadline_misses)
            c0 = time.perf_counter()
            rcu.cycle(t)
            cycle_cpu.append(time.perf_counter() - c0)
            if len(cycle_cpu) > 200_000:
                del cycle_cpu[:100_000]
    finally:
        if gc_was:
            gc.enable()
    lat = sorted(sched.lateness)
    return {"deadline_misses": sched.deadline_misses, "skipped": sched.skipped, "ticks": sched.ticks,
            "lateness_us": _percentiles(lat)}


def _run_sync(rcu: Rcu, bus: can.BusABC, duration: float | None, stop: threading.Event,
              cycle_cpu: list[float], on_idle: Callable[[float], None] | None) -> None:
    first_sim: float | None = None
    idle_since = time.monotonic()
    while not stop.is_set():
        msg = bus.recv(timeout=0.05)
        if msg is None:
            if on_idle is not None:
                on_idle(time.monotonic() - idle_since)
            continue
        c0 = time.perf_counter()
        n = rcu.service_sync(first=msg, max_cycles=1)   # one Sync at a time: exact duration
        if n:
            cycle_cpu.append((time.perf_counter() - c0) / n)
            idle_since = time.monotonic()
            if first_sim is None:
                first_sim = rcu.sim_time
            if (duration is not None and first_sim is not None and rcu.sim_time is not None
                    and rcu.sim_time - first_sim >= duration - 1e-9):
                return
