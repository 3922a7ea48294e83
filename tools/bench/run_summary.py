"""What one closed-loop run did, computed from its frames alone.

The same function summarises an in-process ``trike sim`` run and a ``trike hil``
run recorded by candump, so the two can be compared key by key. It uses the
frames' content and order, never their timestamps: durations are counted in
message cycles (from ``GenMsgCycleTime``), and each RCU sample is paired with the
plant's truth by tick: a plant frame belongs to the tick of the next ``Sync`` (the
plant sends ``Sync`` last), an RCU cycle's ``RcuStatus``/``RcuEstimate`` to the tick
its ``BrakeCmd.SyncEcho`` names. So the pairing holds at any loop rate (truth at its
DBC cycle time, RCU status every cycle) and does not depend on how the recorder
interleaved the two nodes' frames.

Keys (all SI, pressures in bar)::

    peak_abs_ri_true         max |RI| from the plant's vertical forces (PlantTruthA.RiTrue), eq. (19)
    peak_abs_ri_est          max |RI| the RCU controlled on (RcuStatus.RiControl)
    ri_rmse                  RMS of RiControl - RiTrue, while all three wheels are on the ground
    beta_rmse_rad            RMS of BetaEst - BetaTrue, same samples
    wheel_lift_s             time with a rear wheel lifted
    lift_ay_mps2             true lateral acceleration at the first wheel lift (None if none)
    rolled_over              the CoG passed over the tipping axis
    min_speed_mps            lowest true speed
    max_brake_bar            highest actual rear brake pressure (BrakeStatus), either side
    max_brake_demand_bar     highest demanded pressure (BrakeCmd), either side
    brake_work_bar_s         integral of actual left + right pressure over time
    max_lateral_deviation_m  largest |y - y_ref(x)| from the reference (uncontrolled) path
    deadline_misses          RcuStatus.DeadlineMisses at the end
    frames_rejected          frames the RCU rejected (filled in by the runner, not on the wire)
    frames                   frames in the log
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import can
import numpy as np

from dbc.codec import Contract, DecodeStatus, FrameDecoder, load_contract


@dataclass
class RunSeries:
    """Time series of a run for plots; ``t`` in s of simulated time."""

    t: list[float] = field(default_factory=list)              # per PlantTruth tick
    ri_true: list[float] = field(default_factory=list)
    fz_rl: list[float] = field(default_factory=list)          # F_zrl / (m g)
    fz_rr: list[float] = field(default_factory=list)
    lifted: list[bool] = field(default_factory=list)
    rolled: list[bool] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    ay_true: list[float] = field(default_factory=list)
    beta_true: list[float] = field(default_factory=list)
    truth_tick: list[int] = field(default_factory=list)      # per PlantTruthA: its plant tick (Syncs before it)
    t_rcu: list[float] = field(default_factory=list)          # per RcuStatus: simulated time of the tick it answered
    rcu_tick: list[int | None] = field(default_factory=list)  # per RcuStatus: that tick (None: no BrakeCmd named it)
    est_tick: list[int | None] = field(default_factory=list)  # per RcuEstimate: the same
    ri_control: list[float] = field(default_factory=list)
    ri_model: list[float] = field(default_factory=list)
    ri_measured: list[float] = field(default_factory=list)
    beta_est: list[float] = field(default_factory=list)
    mode: list[int] = field(default_factory=list)
    t_steer: list[float] = field(default_factory=list)
    steer: list[float] = field(default_factory=list)
    t_brake: list[float] = field(default_factory=list)
    p_left: list[float] = field(default_factory=list)         # actual (BrakeStatus)
    p_right: list[float] = field(default_factory=list)
    t_cmd: list[float] = field(default_factory=list)
    p_left_demand: list[float] = field(default_factory=list)
    p_right_demand: list[float] = field(default_factory=list)


def collect_series(frames: Iterable[can.Message], contract: Contract | None = None) -> tuple[RunSeries, dict]:
    """Decode a run's frames into series; also return end-of-run counters."""
    contract = contract or load_contract()
    dec = FrameDecoder(contract, consumed=None, max_counter_jump=15)
    period = contract["PlantTruthA"].cycle_time
    s = RunSeries()
    extra = {"deadline_misses": 0, "frames": 0, "decode_errors": 0}
    t_now = 0.0
    n_truth = 0
    syncs = 0                      # Syncs so far = the tick of the plant frames now arriving (Sync is sent last)
    last_sync: tuple[int, int] | None = None   # (its tick, SyncCounter mod 256)
    sync_time: dict[int, float] = {}           # tick -> SimTime, the last 256 ticks (SyncEcho's range)
    rcu_tick: int | None = None    # the tick the current RCU cycle answered (its BrakeCmd's SyncEcho)
    for msg in frames:
        extra["frames"] += 1
        r = dec.decode(msg)
        if r.status not in (DecodeStatus.OK, DecodeStatus.COUNTER_REPEATED, DecodeStatus.COUNTER_JUMP):
            extra["decode_errors"] += 1
            continue
        g = r.signals
        n = r.name
        if n == "PlantTruthA":
            t_now = n_truth * period
            n_truth += 1
            s.t.append(t_now)
            s.truth_tick.append(syncs)
            s.ri_true.append(g["RiTrue"])
            s.beta_true.append(g["BetaTrue"])
            s.fz_rl.append(g["FzRearLeftNorm"])
            s.fz_rr.append(g["FzRearRightNorm"])
        elif n == "PlantTruthB":
            s.lifted.append(bool(g["WheelLiftLeft"]) or bool(g["WheelLiftRight"]))
            s.speed.append(g["SpeedTrue"])
            s.rolled.append(bool(g["RolledOver"]))
        elif n == "PlantTruthC":
            s.x.append(g["PosX"])
            s.y.append(g["PosY"])
            s.ay_true.append(g["AccelLatTrue"])
        elif n == "Steering":
            s.t_steer.append(n_truth * period)  # sampled for the tick whose truth comes next
            s.steer.append(g["SteerAngle"])
        elif n == "BrakeStatus":
            s.t_brake.append(n_truth * period)
            s.p_left.append(g["PressureLeft"])
            s.p_right.append(g["PressureRight"])
        elif n == "Sync":
            last_sync = (syncs, int(g["SyncCounter"]) & 0xFF)
            sync_time[syncs] = float(g["SimTime"])
            sync_time.pop(syncs - 256, None)
            syncs += 1
        elif n == "BrakeCmd":
            rcu_tick = echoed_tick(last_sync, int(g["SyncEcho"]))
            s.t_cmd.append(t_now)
            s.p_left_demand.append(g["PressureDemandLeft"])
            s.p_right_demand.append(g["PressureDemandRight"])
        elif n == "RcuStatus":
            s.t_rcu.append(sync_time.get(rcu_tick, t_now) if rcu_tick is not None else t_now)
            s.rcu_tick.append(rcu_tick)
            s.ri_control.append(g["RiControl"])
            s.mode.append(int(g["RcuMode"]))
            extra["deadline_misses"] = int(g["DeadlineMisses"])
        elif n == "RcuEstimate":
            s.ri_model.append(g["RiModel"])
            s.ri_measured.append(g["RiMeasured"])
            s.beta_est.append(g["BetaEst"])
            s.est_tick.append(rcu_tick)
            rcu_tick = None   # the cycle's last frame: the next cycle names its own tick
    return s, extra


def echoed_tick(last_sync: tuple[int, int] | None, echo: int) -> int | None:
    """The plant tick a ``SyncEcho`` (SyncCounter mod 256) names: the latest tick at or
    before the last Sync seen with that value (an RCU answers a Sync it has seen)."""
    if last_sync is None:
        return None
    tick, counter = last_sync
    k = tick - ((counter - echo) % 256)
    return k if k >= 0 else None


def tick_pairs(rcu_ticks: Sequence[int | None], truth_ticks: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Indices (RCU sample, truth sample) of the RCU samples whose tick has a truth frame."""
    truth_at = {k: i for i, k in enumerate(truth_ticks)}
    pairs = [(j, truth_at[k]) for j, k in enumerate(rcu_ticks) if k is not None and k in truth_at]
    if not pairs:
        return np.zeros(0, int), np.zeros(0, int)
    a = np.asarray(pairs, dtype=int)
    return a[:, 0], a[:, 1]


def lateral_deviation(x: Sequence[float], y: Sequence[float],
                      x_ref: Sequence[float] | None, y_ref: Sequence[float] | None) -> float:
    """Largest |y − y_ref(x)| over the x range both paths cover (0 without a reference)."""
    if x_ref is None or y_ref is None or len(x_ref) < 2 or len(x) == 0:
        return 0.0
    xr, yr = np.asarray(x_ref), np.asarray(y_ref)
    order = np.argsort(xr, kind="stable")
    xr, yr = xr[order], yr[order]
    xa, ya = np.asarray(x), np.asarray(y)
    inside = (xa >= xr[0]) & (xa <= xr[-1])
    if not inside.any():
        return 0.0
    return float(np.max(np.abs(ya[inside] - np.interp(xa[inside], xr, yr))))


def _rms(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else None


def summarize(frames: Sequence[can.Message], reference_path: tuple[Sequence[float], Sequence[float]] | None = None,
              contract: Contract | None = None) -> tuple[dict, RunSeries]:
    """Metrics of one run (keys in the module docstring) and its series."""
    contract = contract or load_contract()
    s, extra = collect_series(frames, contract)
    period = contract["PlantTruthA"].cycle_time
    brake_period = contract["BrakeStatus"].cycle_time
    ri_true = np.asarray(s.ri_true)
    lifted = np.asarray(s.lifted[: len(ri_true)], dtype=bool)
    # each RCU sample against the truth of the tick it answered (PlantTruthB shares PlantTruthA's ticks)
    ground = np.concatenate([~lifted, np.ones(max(0, len(ri_true) - lifted.size), bool)])
    j, i = tick_pairs(s.rcu_tick, s.truth_tick)
    ri_err = (np.asarray(s.ri_control, dtype=float)[j] - ri_true[i])[ground[i]] if j.size else np.zeros(0)
    j, i = tick_pairs(s.est_tick, s.truth_tick)
    beta_err = ((np.asarray(s.beta_est, dtype=float)[j] - np.asarray(s.beta_true, dtype=float)[i])[ground[i]]
                if j.size else np.zeros(0))
    first_lift = int(np.argmax(lifted)) if lifted.any() else None
    p_l, p_r = np.asarray(s.p_left), np.asarray(s.p_right)
    metrics = {
        "peak_abs_ri_true": float(np.max(np.abs(ri_true))) if ri_true.size else None,
        "peak_abs_ri_est": float(np.max(np.abs(s.ri_control))) if s.ri_control else None,
        "ri_rmse": _rms(ri_err),
        "beta_rmse_rad": _rms(beta_err),
        "wheel_lift_s": round(float(lifted.sum()) * period, 9),
        "lift_ay_mps2": (float(s.ay_true[first_lift]) if first_lift is not None and first_lift < len(s.ay_true)
                         else None),
        "rolled_over": any(s.rolled),
        "min_speed_mps": float(min(s.speed)) if s.speed else None,
        "max_brake_bar": float(max(p_l.max(initial=0.0), p_r.max(initial=0.0))),
        "max_brake_demand_bar": float(max(max(s.p_left_demand, default=0.0), max(s.p_right_demand, default=0.0))),
        "brake_work_bar_s": float((p_l.sum() + p_r.sum()) * brake_period),
        "max_lateral_deviation_m": lateral_deviation(s.x, s.y, *(reference_path or (None, None))),
        "deadline_misses": extra["deadline_misses"],
        "frames_rejected": 0,
        "frames": extra["frames"],
    }
    return metrics, s
