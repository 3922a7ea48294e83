"""Synthetic trike bus logs with the structure of a ``trike sim`` run, for tests and benchmarks.

Every 10 ms tick carries, in this order: ``Sync``; the sensor frames ``Steering``, ``Imu``,
``WheelSpeeds``, ``BrakeStatus`` (a few hundred µs later); the RCU's ``RcuStatus``,
``RcuEstimate``, ``BrakeCmd`` (≈ 1.5 ms after the Sync); and the plant truth
``PlantTruthA/B/C``. The signals follow a sine-steer manoeuvre whose rollover index peaks
above 1, so the log has brake interventions, threshold crossings and a wheel lift.
All frames are encoded by :class:`dbc.codec.FrameEncoder` (valid CRC and alive counters;
``BrakeCmd`` without its SecOC freshness and MAC, which need a key).

:func:`synth_messages` builds a list of ``can.Message``; :func:`write_synth_candump` writes a
big log fast by repeating a 16 s tile (1600 ticks: counters, a multiple of 16, continue
seamlessly) with shifted timestamps.
"""
from __future__ import annotations

import math
import os

import can
import numpy as np

from dbc.codec import FrameEncoder, load_contract

TICK = 0.010
ORDER = ("Sync", "Steering", "Imu", "WheelSpeeds", "BrakeStatus", "RcuStatus", "RcuEstimate",
         "BrakeCmd", "PlantTruthA", "PlantTruthB", "PlantTruthC")
OFFSETS = {"Sync": 0.0, "Steering": 0.00012, "Imu": 0.00021, "WheelSpeeds": 0.00030,
           "BrakeStatus": 0.00040, "RcuStatus": 0.00150, "RcuEstimate": 0.00160,
           "BrakeCmd": 0.00170, "PlantTruthA": 0.00020, "PlantTruthB": 0.00025, "PlantTruthC": 0.00028}


def synth_ticks(n_ticks: int, seed: int = 0, period_s: float = 4.0, ri_amp: float = 1.15):
    """Per-tick physical values ``{message: {signal: value}}`` for ``n_ticks`` ticks."""
    rng = np.random.default_rng(seed)
    ticks = []
    mode = 1
    for k in range(n_ticks):
        t = k * TICK
        ph = 2 * math.pi * t / period_s
        env = min(1.0, t / 2.0)                       # steer ramps in over 2 s
        ri = ri_amp * env * math.sin(ph)
        ay = ri * 5.2
        steer = 0.08 * env * math.sin(ph - 0.3)
        v = 12.0
        yaw = ay / v
        mode = 2 if t > 0.5 else 1
        pl = max(0.0, min(200.0, (ri - 0.6) * 250.0)) if ri > 0.6 else 0.0
        pr = max(0.0, min(200.0, (-ri - 0.6) * 250.0)) if ri < -0.6 else 0.0
        lift_l = ri < -1.0
        lift_r = ri > 1.0
        fzl = max(0.0, 0.35 * (1 - ri))
        fzr = max(0.0, 0.35 * (1 + ri))
        ticks.append({
            "Sync": {"SyncCounter": k & 0xFFFF, "SimTime": round(t, 3)},
            "Steering": {"SteerAngle": steer + rng.normal(0, 2e-4), "SteerRate": 0.2 * math.cos(ph)},
            "Imu": {"YawRate": yaw + rng.normal(0, 3e-3), "AccelLat": ay + rng.normal(0, 0.05),
                    "AccelLong": rng.normal(0, 0.05)},
            "WheelSpeeds": {"WheelSpeedFront": v, "WheelSpeedRearLeft": v - 0.3 * ri,
                            "WheelSpeedRearRight": v + 0.3 * ri},
            "BrakeStatus": {"PressureLeft": pl * 0.9, "PressureRight": pr * 0.9},
            "RcuStatus": {"RcuMode": mode, "RiControl": ri, "RcuFaults": 0, "ControlLaw": 2},
            "RcuEstimate": {"BetaEst": 0.01 * ri, "YawRateEst": yaw, "RiModel": ri, "RiMeasured": ri},
            "BrakeCmd": {"PressureDemandLeft": pl, "PressureDemandRight": pr,
                         "SyncEcho": k & 0xFF},      # (not SecOC-signed: these logs carry no MAC)
            "PlantTruthA": {"RiTrue": ri, "BetaTrue": 0.01 * ri, "FzRearLeftNorm": fzl, "FzRearRightNorm": fzr},
            "PlantTruthB": {"WheelLiftLeft": int(lift_l), "WheelLiftRight": int(lift_r), "RolledOver": 0,
                            "RollAngle": 0.02 * ri, "SpeedTrue": v, "YawRateTrue": yaw, "FzFrontNorm": 0.3},
            "PlantTruthC": {"PosX": v * t, "PosY": 0.0, "AccelLatTrue": ay},
        })
    return ticks


def synth_messages(duration_s: float = 10.0, t0: float = 1_700_000_000.0, seed: int = 0,
                   jitter_s: float = 20e-6, names=ORDER, contract=None) -> list[can.Message]:
    """Frames of a ``duration_s`` run starting at epoch time ``t0``, in bus order."""
    contract = contract or load_contract()
    enc = FrameEncoder(contract)
    rng = np.random.default_rng(seed + 1)
    n = int(round(duration_s / TICK))
    out = []
    for k, vals in enumerate(synth_ticks(n, seed)):
        base = t0 + k * TICK
        for name in names:
            jit = float(rng.uniform(0, jitter_s)) if name != "Sync" else 0.0
            ts = round(base + OFFSETS[name] + jit, 6)
            out.append(enc.encode(name, vals[name], timestamp=ts))
    return out


def write_synth_candump(path: str | os.PathLike, n_frames: int, t0: float = 1_700_000_000.0,
                        channel: str = "vcan0", seed: int = 0) -> int:
    """Write about ``n_frames`` frames (whole ticks) as candump -L; returns the count."""
    tile_ticks = 1600
    tile = synth_messages(tile_ticks * TICK, t0=0.0, seed=seed)
    per_tick = len(ORDER)
    rel_us = [int(round(m.timestamp * 1e6)) for m in tile]
    rest = [f" {channel} {m.arbitration_id:03X}#{bytes(m.data).hex().upper()}\n" for m in tile]
    t0_us = int(round(t0 * 1e6))
    n_ticks = (n_frames + per_tick - 1) // per_tick
    written = 0
    with open(path, "w", encoding="ascii", newline="\n") as f:
        tile_no = 0
        while written < n_ticks * per_tick:
            base = t0_us + tile_no * tile_ticks * 10_000
            take = min(len(tile), n_ticks * per_tick - written)
            lines = []
            for i in range(take):
                us = base + rel_us[i]
                lines.append(f"({us // 1_000_000:010d}.{us % 1_000_000:06d}){rest[i]}")
            f.write("".join(lines))
            written += take
            tile_no += 1
    return written


SENSOR_ORDER = ("Steering", "Imu", "WheelSpeeds", "BrakeStatus", "PlantTruthA", "PlantTruthB", "PlantTruthC")


def record_open_loop(duration_s: float = 6.0, law: str = "paper", calibration=None, seed: int = 0,
                     rate_hz: float = 100.0, key=None) -> list[can.Message]:
    """An open-loop lock-step recording: the synthetic sensor frames of each tick, then
    ``Sync(k)``, then what the real firmware (:class:`firmware_py.rcu.Rcu`) sends in
    answer, in the closed-loop runner's order (for replay tests until a plant is at hand:
    the brake pressures do not react to the commands). Log time = SimTime. The brake unit's
    ``SecOcSync`` comes every 100 ms under ``key`` (default ``$TRIKE_SECOC_KEY``, else a
    random one), so the RCU signs its commands."""
    from dbc.secoc import SYNC, CommandVerifier, run_key
    from firmware_py.calibration import load_calibration
    from firmware_py.rcu import Rcu
    from tools.logs.replay import ReplayBus

    contract = load_contract()
    enc = FrameEncoder(contract)
    cal = calibration if calibration is not None and not isinstance(calibration, (str, os.PathLike)) \
        else load_calibration(calibration)
    bus = ReplayBus()
    key = key if key is not None else run_key(None)[0]
    unit = CommandVerifier(key, contract)
    every = max(1, round(contract[SYNC].cycle_time / TICK))
    rcu = Rcu(bus, cal, law=law, rate_hz=rate_hz, contract=contract, key=key)
    n = int(round(duration_s / TICK))
    out: list[can.Message] = []
    for k, vals in enumerate(synth_ticks(n, seed)):
        t = round(k * TICK, 6)
        if k % every == 0:
            m = can.Message(arbitration_id=contract[SYNC].frame_id, data=unit.new_epoch(), is_extended_id=False,
                            timestamp=t)
            out.append(m)
            bus.rx.append(m)
        for name in SENSOR_ORDER:
            m = enc.encode(name, vals[name], timestamp=t)
            out.append(m)
            if name not in ("PlantTruthA", "PlantTruthB", "PlantTruthC"):
                bus.rx.append(m)
        s = enc.encode("Sync", vals["Sync"], timestamp=t)
        out.append(s)
        bus.rx.append(s)
        rcu.service_sync()
        out.extend(bus.tx)
        bus.tx = []
    bus.shutdown()
    return out
