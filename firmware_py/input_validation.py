"""Input validation at the edge: after this, the rest of the RCU trusts its inputs.

Per frame (:meth:`InputValidator.on_frame`), in arrival order:

1. transport (``dbc.codec``): ID, DLC, E2E Profile 2 CRC and alive counter, DBC range.
   Good and bad frames feed one :class:`dbc.e2e.E2EReceiver` per message (VALID after
   ``e2e_n_valid`` good frames, INVALID when the error tally reaches ``e2e_m_invalid``).
2. content: the sensor's own status (INITIALISING -> not usable, FAULT -> fault),
   calibrated ranges, and rate of change against the last accepted value.
   A frame that fails is not used and does not refresh the message's age.

Per cycle (:meth:`InputValidator.evaluate`):

3. timeouts: a message is lost when its last accepted frame is older than
   ``timeout_cycles`` of its own cycle time. Ages are measured in the ``now`` of the
   cycle in which a frame was received, never in hardware timestamps, so a lock-step
   run is deterministic. (Lost when the age exceeds (timeout_cycles - 0.5) cycle
   times: with 3, the cycle in which the third frame in a row is missing.) Only a
   message that has been valid can be lost; until then the RCU waits in INIT
   (supervisor.py: ``init_timeout``, counted from the first input frame).
4. stuck signals: a value bit-identical for ``stuck_time`` while a witness says it
   must have moved (yaw rate vs a_y and the kinematic v delta / l; a_y vs yaw rate;
   steering angle vs the sensor's own SteerRate; a non-zero wheel speed vs |a_x|).
5. plausibility (above the minimum speed), residuals low-passed and debounced:
   psi_dot against a_y / v (steady-state kinematics; an IMU that disagrees with
   itself -> critical), and psi_dot against the steering model (bicycle model driven
   by delta and the measured brake moment, trusted only in the linear range and
   without braking; disagreement -> DEGRADED, as it may be the vehicle, e.g. low mu).

Fault bits are those of ``RcuStatus.RcuFaults`` (trike.dbc).
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple

from dbc.codec import BENCH_NODE, RCU_NODE, Contract, DecodedFrame, DecodeStatus, default_contract
from dbc.e2e import E2EReceiver, E2EState

from .calibration import Calibration


class Fault(enum.IntFlag):
    """RcuStatus.RcuFaults bits (signal comment in trike.dbc)."""

    STEER_TIMEOUT = 1 << 0
    IMU_TIMEOUT = 1 << 1
    WSS_TIMEOUT = 1 << 2
    BRAKE_STATUS_TIMEOUT = 1 << 3
    STEER_E2E = 1 << 4
    IMU_E2E = 1 << 5
    WSS_E2E = 1 << 6
    BRAKE_STATUS_E2E = 1 << 7
    YAW_PLAUSIBILITY = 1 << 8
    STUCK_SIGNAL = 1 << 9
    RANGE = 1 << 10
    RATE_OF_CHANGE = 1 << 11
    ACTUATOR_FAULT = 1 << 12
    LOW_SPEED = 1 << 13
    DEADLINE_OVERRUN = 1 << 14
    SYNC_LOST = 1 << 15


# what validation judges; SecOcSync is the SecOC signer's (rcu.py), not an input of control
CONSUMED = tuple(n for n in default_contract().consumed_by(RCU_NODE) if n != "SecOcSync")
# the sensor messages control needs (the bench's Sync tick is consumed, not a sensor)
REQUIRED = tuple(n for n in CONSUMED if BENCH_NODE not in default_contract()[n].senders)
TIMEOUT_BIT = {"Steering": int(Fault.STEER_TIMEOUT), "Imu": int(Fault.IMU_TIMEOUT),
               "WheelSpeeds": int(Fault.WSS_TIMEOUT), "BrakeStatus": int(Fault.BRAKE_STATUS_TIMEOUT)}
E2E_BIT = {"Steering": int(Fault.STEER_E2E), "Imu": int(Fault.IMU_E2E),
           "WheelSpeeds": int(Fault.WSS_E2E), "BrakeStatus": int(Fault.BRAKE_STATUS_E2E)}
# the same bits as plain ints for the hot path (IntFlag arithmetic is slow)
F_RANGE, F_RATE, F_STUCK = int(Fault.RANGE), int(Fault.RATE_OF_CHANGE), int(Fault.STUCK_SIGNAL)
F_ACTUATOR, F_YAW = int(Fault.ACTUATOR_FAULT), int(Fault.YAW_PLAUSIBILITY)
STATUS_SIGNAL = {"Steering": "SasStatus", "Imu": "ImuStatus", "WheelSpeeds": "WssStatus"}
SENSOR_OK, SENSOR_INITIALISING = 0, 1
# BrakeStatus.BrakeFaults: bit 0 command timeout, 1 command rejected, 2/3 actuator fault
BRAKE_CMD_PROBLEM, BRAKE_ACTUATOR_FAULT = 0b0011, 0b1100

# transport statuses that count against the E2E tally of a consumed message
_E2E_ERRORS = {DecodeStatus.CRC_ERROR, DecodeStatus.COUNTER_REPEATED, DecodeStatus.COUNTER_JUMP,
               DecodeStatus.WRONG_DLC, DecodeStatus.REMOTE_FRAME}
# enum members for the hot path (an attribute lookup on an Enum class is slow)
_OK, _OUT_OF_RANGE = DecodeStatus.OK, DecodeStatus.OUT_OF_RANGE
_VALID, _INVALID, _TIMEOUT, _NODATA = E2EState.VALID, E2EState.INVALID, E2EState.TIMEOUT, E2EState.NODATA
_STUCK_GROUPS = (("Imu", ("YawRate", "AccelLat")), ("Steering", ("SteerAngle",)),
                 ("WheelSpeeds", ("WheelSpeedFront", "WheelSpeedRearLeft", "WheelSpeedRearRight")))
_WHEELS = ("WheelSpeedFront", "WheelSpeedRearLeft", "WheelSpeedRearRight")


@dataclass
class _Check:
    """Range [lo, hi] and max rate of change (per s) of one signal."""

    signal: str
    lo: float
    hi: float
    rate: float


@dataclass
class MessageMonitor:
    """Everything known about one consumed message."""

    name: str
    period: float
    e2e: E2EReceiver
    checks: list[_Check]
    values: dict[str, float] = field(default_factory=dict)   # last accepted
    limits: tuple = ()                   # checks as (signal, lo, hi, rate) tuples
    accepted_at: float | None = None     # cycle time of the last accepted frame
    fresh: bool = False                  # a frame was accepted in this cycle
    ever_valid: bool = False
    status_fault: bool = False           # the sensor says FAULT (until an OK frame)
    range_error: bool = False            # last frame out of range (until accepted)
    rate_error: bool = False
    timed_out: bool = False


class _Stuck:
    """Bit-identical run of one signal and its witnesses' excursions over the run.
    ``feed`` is cheap while the value moves (the normal case: sensor noise)."""

    __slots__ = ("value", "since", "w_min", "w_max", "w_sum", "n", "k_min", "k_max")

    def __init__(self) -> None:
        self.value: float | None = None
        self.since = 0.0
        self.n = 0

    def feed(self, value: float, now: float, witness: float, kin: float = 0.0) -> bool:
        """Account for a new sample; True while the value has not changed."""
        if value != self.value:
            self.value, self.since, self.n = value, now, 0
            return False
        if self.n == 0:
            self.w_min = self.w_max = witness
            self.k_min = self.k_max = kin
            self.w_sum = abs(witness)
        else:
            if witness < self.w_min:
                self.w_min = witness
            elif witness > self.w_max:
                self.w_max = witness
            if kin < self.k_min:
                self.k_min = kin
            elif kin > self.k_max:
                self.k_max = kin
            self.w_sum += abs(witness)
        self.n += 1
        return True

    def duration(self, now: float) -> float:
        return now - self.since if self.value is not None else 0.0

    @property
    def excursion(self) -> float:
        return self.w_max - self.w_min if self.n else 0.0

    @property
    def kin_excursion(self) -> float:
        return self.k_max - self.k_min if self.n else 0.0

    @property
    def mean_abs(self) -> float:
        return self.w_sum / self.n if self.n else 0.0


@dataclass
class _Debounced:
    """Low-passed residual with band and debounce time."""

    value: float = 0.0
    out_since: float | None = None
    fault: bool = False

    def reset(self) -> None:
        self.value, self.out_since, self.fault = 0.0, None, False

    def update(self, residual: float, band: float, dt: float, tau: float, debounce: float, now: float) -> bool:
        a = min(1.0, dt / tau) if tau > 0 else 1.0
        self.value += a * (residual - self.value)
        if abs(self.value) > band:
            if self.out_since is None:
                self.out_since = now
            self.fault = now - self.out_since >= debounce - 1e-9
        else:
            self.out_since, self.fault = None, False
        return self.fault


class Inputs(NamedTuple):
    """The last accepted value of every signal the RCU uses, as of one cycle (SI units:
    rad, rad/s, m/s^2, m/s; pressures in bar). A value is only to be used when its
    message is valid (:attr:`Health.valid`); before any frame it reads 0.
    ``speed`` is :meth:`InputValidator.speed`; ``imu_fresh`` / ``steer_fresh``: a frame
    was accepted in this cycle (a new measurement)."""

    steer_angle: float
    yaw_rate: float
    accel_lat: float
    accel_long: float
    wheel_front: float
    wheel_rear_left: float
    wheel_rear_right: float
    pressure_left: float
    pressure_right: float
    speed: float
    imu_fresh: bool
    steer_rate: float = 0.0     # rad/s, the steering sensor's own rate (the predictive law)
    steer_fresh: bool = False   # a Steering frame was accepted in this cycle


@dataclass
class Health:
    """Result of :meth:`InputValidator.evaluate` for one cycle."""

    valid: dict[str, bool]         # usable this cycle (fresh enough, E2E VALID, no fault)
    faults: int                    # RcuFaults bits set by validation
    critical: bool                 # a required input is lost or wrong -> FAILSAFE
    degraded: bool                 # a warning-level problem -> DEGRADED
    all_seen: bool                 # every required message has been valid at least once
    reasons: list[str]
    inputs: Inputs                 # the validated values (use each only if its message is valid)
    new_timeouts: list[str] = field(default_factory=list)   # messages lost in this cycle
    heard: bool = True             # a frame of any consumed message has arrived (the inputs' network is up)

    @property
    def inputs_valid(self) -> bool:
        return all(self.valid[n] for n in REQUIRED)


class InputValidator:
    """Frame checks, timeouts, stuck detection and plausibility for the RCU's inputs."""

    def __init__(self, cal: Calibration, contract: Contract) -> None:
        self.cal = cal
        vc = cal.validation
        self.params = vc
        checks = {
            "Steering": [_Check("SteerAngle", -vc.steer_angle_max, vc.steer_angle_max, vc.steer_angle_rate_max),
                         _Check("SteerRate", -vc.steer_rate_max, vc.steer_rate_max, math.inf)],
            "Imu": [_Check("YawRate", -vc.yaw_rate_max, vc.yaw_rate_max, vc.yaw_rate_rate_max),
                    _Check("AccelLat", -vc.accel_lat_max, vc.accel_lat_max, vc.accel_lat_rate_max),
                    _Check("AccelLong", -vc.accel_long_max, vc.accel_long_max, math.inf)],
            "WheelSpeeds": [_Check(s, 0.0, vc.wheel_speed_max, vc.wheel_speed_rate_max)
                            for s in ("WheelSpeedFront", "WheelSpeedRearLeft", "WheelSpeedRearRight")],
            "BrakeStatus": [_Check(s, 0.0, vc.brake_pressure_max_bar, vc.brake_pressure_rate_max_bar_per_s)
                            for s in ("PressureLeft", "PressureRight")],
            "Sync": [],
        }
        self.monitors: dict[str, MessageMonitor] = {}
        for name in CONSUMED:
            period = contract[name].cycle_time
            # lost in the cycle where the timeout_cycles-th frame in a row is missing
            rx = E2EReceiver(period, n_valid=vc.e2e_n_valid, m_invalid=vc.e2e_m_invalid,
                             timeout_cycles=vc.timeout_cycles - 0.5)
            self.monitors[name] = MessageMonitor(name, period, rx, checks[name],
                                                 limits=tuple((c.signal, c.lo, c.hi, c.rate) for c in checks[name]))
        self._stuck = {k: _Stuck() for k in ("YawRate", "AccelLat", "SteerAngle",
                                             "WheelSpeedFront", "WheelSpeedRearLeft", "WheelSpeedRearRight")}
        self.stuck_signals: set[str] = set()
        self._l = cal.vehicle.l
        self._stuck_t = vc.stuck_time - 1e-9
        self.yaw_vs_steer = _Debounced()
        self._ref: tuple[float, float] | None = None     # open-loop steering model state
        self.sync_counter: int | None = None
        self.sync_jumps = 0
        self.heard = False     # any frame (good or bad) of a consumed message so far

    # --- per frame -------------------------------------------------------------------
    def start_cycle(self) -> None:
        for m in self.monitors.values():
            m.fresh = False

    def on_frame(self, res: DecodedFrame, now: float) -> str:
        """Check one decoded frame of a consumed message at cycle time ``now``.
        Returns the counter kind: ``accepted`` or why it was not used."""
        mon = self.monitors.get(res.name or "")
        status = res.status
        if mon is None:
            return status.value
        self.heard = True
        if status is not _OK:
            if status in _E2E_ERRORS:
                mon.e2e.on_frame(False, now)
            elif status is _OUT_OF_RANGE:
                mon.range_error = True
            return status.value
        sig = res.signals
        stat_name = STATUS_SIGNAL.get(mon.name)
        if stat_name is not None:
            st = int(sig.get(stat_name, 0))
            if st == SENSOR_INITIALISING:
                return "status_init"
            if st != SENSOR_OK:
                mon.status_fault = True
                return "status_fault"
        # rate of change against the last accepted value, unless there is none (start,
        # or after a timeout); NaN fails the range test
        accepted_at = mon.accepted_at
        prev = mon.values if (accepted_at is not None and not mon.timed_out) else None
        rate_bad = False
        if prev:
            dt = now - accepted_at
            period = mon.period
            if period > dt:      # max(now - accepted_at, period)
                dt = period
            for name, lo, hi, rate in mon.limits:
                x = sig[name]
                if not lo <= x <= hi:
                    mon.range_error = True
                    return "range"
                if abs(x - prev[name]) > rate * dt:
                    rate_bad = True
        else:
            for name, lo, hi, _ in mon.limits:
                x = sig[name]
                if not lo <= x <= hi:
                    mon.range_error = True
                    return "range"
        if rate_bad:
            mon.rate_error = True
            return "rate"
        # accepted
        mon.e2e.on_frame(True, now)
        kind = "superseded" if mon.fresh else "accepted"
        mon.values = sig
        mon.accepted_at = now
        mon.fresh = True
        mon.status_fault = mon.range_error = mon.rate_error = False
        if mon.name == "Sync":
            sc = int(sig["SyncCounter"])
            if self.sync_counter is not None and (sc - self.sync_counter) % 65536 != 1:
                self.sync_jumps += 1
            self.sync_counter = sc
        return kind

    # --- per cycle -------------------------------------------------------------------
    def evaluate(self, now: float) -> Health:
        """Timeouts, E2E state, content faults and stuck signals at cycle time ``now``."""
        faults = 0
        critical = degraded = False
        reasons: list[str] = []
        new_timeouts: list[str] = []
        valid: dict[str, bool] = {}
        for name, mon in self.monitors.items():
            st = mon.e2e.check(now)
            was = mon.timed_out
            # only an input that has been valid can be lost: before that (start-up, E2E not yet
            # VALID) a late frame means the sender is still starting, and INIT still waits
            timed_out = mon.timed_out = mon.ever_valid and (st is _TIMEOUT or st is _NODATA)
            status_fault = mon.status_fault
            ok = st is _VALID and not status_fault
            if ok:
                mon.ever_valid = True
            valid[name] = ok
            if name == "Sync":
                continue
            if timed_out:
                faults |= TIMEOUT_BIT[name]
                if not was:
                    reasons.append(f"{name} timeout")
                    new_timeouts.append(name)
            if st is _INVALID:
                faults |= E2E_BIT[name]
                reasons.append(f"{name} E2E invalid")
            if status_fault:
                faults |= F_RANGE
                reasons.append(f"{name} sensor reports FAULT")
            if mon.range_error:
                faults |= F_RANGE
            if mon.rate_error:
                faults |= F_RATE
            if not ok and mon.ever_valid:
                critical = True
        mons = self.monitors
        all_seen = True
        for n in REQUIRED:
            if not mons[n].ever_valid:
                all_seen = False
                break
        # stuck signals (fed once per fresh frame)
        self._feed_stuck(now)
        stuck = self.stuck_signals
        if stuck:
            faults |= F_STUCK
            critical = True
            reasons.append("stuck: " + ", ".join(sorted(stuck)))
            for n, sigs in _STUCK_GROUPS:
                if stuck.intersection(sigs):
                    valid[n] = False
        if valid["BrakeStatus"]:
            bf = int(mons["BrakeStatus"].values.get("BrakeFaults", 0))
            if bf & BRAKE_ACTUATOR_FAULT:
                faults |= F_ACTUATOR
                critical = True
                reasons.append("brake actuator fault")
            elif bf & BRAKE_CMD_PROBLEM:
                faults |= F_ACTUATOR
                degraded = True
                reasons.append("brake unit reports command timeout/rejection")
        return Health(valid, faults, critical, degraded, all_seen, reasons, self._snapshot(), new_timeouts,
                      self.heard)

    def _snapshot(self) -> Inputs:
        mons = self.monitors
        steer, imu = mons["Steering"].values, mons["Imu"].values
        wheels, brakes = mons["WheelSpeeds"].values, mons["BrakeStatus"].values
        get = dict.get
        return Inputs(get(steer, "SteerAngle", 0.0), get(imu, "YawRate", 0.0), get(imu, "AccelLat", 0.0),
                      get(imu, "AccelLong", 0.0), get(wheels, "WheelSpeedFront", 0.0),
                      get(wheels, "WheelSpeedRearLeft", 0.0), get(wheels, "WheelSpeedRearRight", 0.0),
                      get(brakes, "PressureLeft", 0.0), get(brakes, "PressureRight", 0.0),
                      self.speed(), mons["Imu"].fresh, get(steer, "SteerRate", 0.0), mons["Steering"].fresh)

    def _feed_stuck(self, now: float) -> None:
        vc = self.params
        mons = self.monitors
        imu, steer, wss = mons["Imu"], mons["Steering"], mons["WheelSpeeds"]
        v = self.speed()
        l = self._l
        delta = steer.values.get("SteerAngle", 0.0)
        stuck = self.stuck_signals
        st = self._stuck
        t_stuck = self._stuck_t     # a run must last stuck_time (judged with 1e-9 slack)
        if imu.fresh:
            iv = imu.values
            r, ay = iv["YawRate"], iv["AccelLat"]
            # witnesses: a_y, and the kinematic yaw rate v delta / l (and a_y = v^2 delta / l)
            s_r, s_a = st["YawRate"], st["AccelLat"]
            if s_r.feed(r, now, ay, v * delta / l):
                if ((s_r.excursion >= vc.stuck_witness_accel_lat or s_r.kin_excursion >= vc.stuck_witness_yaw_rate)
                        and now - s_r.since >= t_stuck):
                    stuck.add("YawRate")
            elif stuck:
                stuck.discard("YawRate")          # the value moved again
            if s_a.feed(ay, now, r, v * v * delta / l):
                if ((s_a.excursion >= vc.stuck_witness_yaw_rate or s_a.kin_excursion >= vc.stuck_witness_accel_lat)
                        and now - s_a.since >= t_stuck):
                    stuck.add("AccelLat")
            elif stuck:
                stuck.discard("AccelLat")
        if steer.fresh:
            s = st["SteerAngle"]
            sv = steer.values
            if s.feed(sv["SteerAngle"], now, sv["SteerRate"]):
                if s.mean_abs >= vc.stuck_witness_steer_rate and now - s.since >= t_stuck:
                    stuck.add("SteerAngle")
            elif stuck:
                stuck.discard("SteerAngle")
        if wss.fresh:
            ax = imu.values.get("AccelLong", 0.0)
            wv = wss.values
            for name in _WHEELS:
                s = st[name]
                w = wv[name]
                if s.feed(w, now, ax):
                    # a wheel at 0.00 is stopped or locked, which is not a stuck sensor
                    if w != 0.0 and s.mean_abs >= vc.stuck_witness_accel_long and now - s.since >= t_stuck:
                        stuck.add(name)
                elif stuck:
                    stuck.discard(name)

    def speed(self) -> float:
        """Vehicle speed from the wheel speeds: the front wheel (not driven, never braked
        by the RCU, never the lifting one; the paper takes v_wf ~ v_CoG), unless it reads
        below the median of the three (a front wheel braked by the rider or skidding).
        A braked, locked or lifted rear wheel cannot pull it down."""
        w = self.monitors["WheelSpeeds"].values
        if not w:
            return 0.0
        a, b, c = w["WheelSpeedFront"], w["WheelSpeedRearLeft"], w["WheelSpeedRearRight"]
        # median = max(min(a, b), min(max(a, b), c)), as the builtins do it (the first on ties)
        lo = b if b < a else a
        hi = b if b > a else a
        mid = c if c < hi else hi
        median = mid if mid > lo else lo
        return a if a >= median else median

    def plausibility(self, now: float, dt: float, speed_ok: bool, dm, brake_moment: float,
                     pressure_max_bar: float) -> bool:
        """Yaw-rate plausibility against the open-loop steering model (step 5): True =
        the steering model disagrees (the estimate is suspect). ``dm`` is this cycle's
        discrete model (or None below the minimum speed). The gyro against a_y / v is
        the analytic redundancy's W2 (redundancy.py), with a calibrated band."""
        vc = self.params
        imu, steer = self.monitors["Imu"], self.monitors["Steering"]
        if not (speed_ok and dm is not None and imu.values and steer.values):
            self.yaw_vs_steer.reset()
            self._ref = None
            return False
        v = self.speed()
        r, ay = imu.values["YawRate"], imu.values["AccelLat"]
        delta = steer.values["SteerAngle"]
        tau, deb = vc.plausibility_filter_time, vc.plausibility_debounce_time
        # steering model: open-loop bicycle model, trusted in the linear range only
        linear = abs(ay) <= vc.steer_check_accel_max and pressure_max_bar <= vc.steer_check_pressure_max_bar
        if not linear or self._ref is None:
            hb, hr, d = _output_row(self.cal, v)
            self._ref = ((ay - d * delta - hr * r) / hb, r)   # re-anchor on the measurement
            self.yaw_vs_steer.reset()
            return False
        b0, r0 = self._ref
        p11, p12, p21, p22, g11, g12, g21, g22 = dm.raw[:8]
        self._ref = (p11 * b0 + p12 * r0 + g11 * delta + g12 * brake_moment,
                     p21 * b0 + p22 * r0 + g21 * delta + g22 * brake_moment)
        r_ref = self._ref[1]
        band_s = vc.yaw_vs_steer_band + vc.yaw_vs_steer_band_rel * abs(r_ref)
        bad_s = self.yaw_vs_steer.update(r - r_ref, band_s, dt, tau, deb, now)
        return bad_s


def _output_row(cal: Calibration, v: float) -> tuple[float, float, float]:
    p = cal.vehicle
    return (-(p.C_alpha_f + p.C_alpha_r) / p.m, (p.l_r * p.C_alpha_r - p.l_f * p.C_alpha_f) / (p.m * v),
            p.C_alpha_f / p.m)
