"""The fault campaign's catalogue: which faults, on which manoeuvres, when.

Every :class:`~tools.safety.fault_injection.FaultKind` has one default scenario here (its
name is the kind's), and a few kinds have variants that hit another message or the
brake unit's side (``corrupt_crc@BrakeCmd``, ``spoofed_frame@BrakeCmd`` ...). Onsets
are placed where the manoeuvre makes the controller matter; the fault's duration
and the run length are short, so the whole campaign runs in about a minute.

Manoeuvres: ``straight`` (``constant`` with 0 deg), ``dlc`` (the paper's, 3.5 deg:
a wheel lifts without control) and ``fishhook`` (NHTSA shape at 3 deg: it rolls over
without control; 11.7 deg rolls Table I over with any law). Seeds are fixed
per case (a hash of its name), so every run of the campaign is the same.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

from tools.safety.fault_injection import FaultKind, FaultScenario


@dataclass(frozen=True)
class ManeuverCase:
    """A manoeuvre as the campaign runs it: sim name, amplitude, run length, fault onset."""

    name: str
    sim_name: str
    amplitude_deg: float | None
    duration: float       # s of simulated time
    onset: float          # s: when the faults start
    sim_seed: int = 0     # sensor noise: the same in every case, so each case can be compared with its baseline

    def short(self, duration: float) -> "ManeuverCase":
        return replace(self, duration=min(self.duration, duration))


MANEUVERS: dict[str, ManeuverCase] = {
    # straight: inputs quiet, any brake pressure is unintended
    "straight": ManeuverCase("straight", "constant", 0.0, 2.5, 1.0),
    # dlc: steering starts at 1 s; without control the left rear wheel lifts at 1.45 s
    "dlc": ManeuverCase("dlc", "dlc", None, 3.0, 1.2),
    # fishhook at 3 deg (the NHTSA default 11.7 deg rolls Table I over whatever the law);
    # without control it rolls over, the threshold law
    # prevents it. Steer 0.5-0.57 s, dwell, counter-steer 0.82-0.95 s, hold: faults from 0.9 s
    "fishhook": ManeuverCase("fishhook", "fishhook", 3.0, 3.0, 0.9),
}


@dataclass(frozen=True)
class FaultTemplate:
    """A scenario without its onset (the manoeuvre decides it) plus what the campaign
    expects of it."""

    name: str
    kind: FaultKind
    target: str = ""
    duration: float = 0.5
    params: Mapping[str, Any] = field(default_factory=dict)
    twin: bool = False         # SG1's differential twin applies: the fault's frames must act as lost
    note: str = ""
    onset: float | None = None  # fixed onset (a scenario file's); None: the manoeuvre's

    @property
    def value_fault(self) -> bool:
        """A wrong value with a valid CRC on a signal the analytic redundancy checks (SG7)."""
        return (self.kind in (FaultKind.BIAS_STEP, FaultKind.DRIFT, FaultKind.STUCK_SIGNAL)
                and self.target in VALUE_FAULT_TARGETS)

    def scenario(self, onset: float, seed: int) -> FaultScenario:
        at = self.onset if self.onset is not None else onset
        return FaultScenario(self.kind, self.target, at, self.duration, dict(self.params), seed, self.name)

    @classmethod
    def from_scenario(cls, s: FaultScenario) -> "FaultTemplate":
        """A scenario from a file, run as given (onset included) on each manoeuvre."""
        twin = s.kind in TWIN_KINDS
        return cls(s.name, s.kind, s.target, s.duration, dict(s.params), twin, "from file", s.onset)


VALUE_FAULT_TARGETS = ("Imu.YawRate", "Imu.AccelLat", "Steering.SteerAngle")
K = FaultKind
CATALOGUE: tuple[FaultTemplate, ...] = (
    FaultTemplate("drop_message", K.DROP_MESSAGE, "Imu", note="yaw-rate sensor frames lost"),
    FaultTemplate("drop_node", K.DROP_NODE, "WSS", note="wheel-speed node dead"),
    FaultTemplate("drop_all", K.DROP_ALL, note="everything lost both ways (harness cut); brake unit must release"),
    FaultTemplate("burst_loss", K.BURST_LOSS, "Steering", params={"count": 5}, note="5 frames: beyond the 3-cycle timeout"),
    FaultTemplate("burst_loss_2", K.BURST_LOSS, "Steering", params={"count": 2},
                  note="2 frames: within tolerance, must not trip"),
    FaultTemplate("delay", K.DELAY, "Imu", params={"delay": 0.05},
                  note="50 ms gateway delay: the gap trips the timeout; steady latency is invisible to E2E"),
    FaultTemplate("duplicate", K.DUPLICATE, "Imu", twin=True, note="every frame twice: repeats rejected"),
    FaultTemplate("reorder", K.REORDER, "Imu", twin=True, note="pairs swapped: the late one rejected"),
    FaultTemplate("corrupt_crc", K.CORRUPT_CRC, "Imu", twin=True),
    FaultTemplate("corrupt_crc@BrakeCmd", K.CORRUPT_CRC, "BrakeCmd", twin=True,
                  note="the brake unit rejects the commands and releases after 100 ms"),
    FaultTemplate("bit_flip", K.BIT_FLIP, "Steering", params={"bits": 1}, twin=True),
    FaultTemplate("counter_frozen", K.COUNTER_FROZEN, "WheelSpeeds", twin=True),
    FaultTemplate("counter_jump", K.COUNTER_JUMP, "BrakeStatus", params={"step": 4}, twin=True),
    FaultTemplate("wrong_dlc", K.WRONG_DLC, "Imu", params={"dlc": 6}, twin=True),
    FaultTemplate("stuck_signal", K.STUCK_SIGNAL, "Imu.YawRate", duration=1.5,
                  note="gyro output frozen, CRC valid: only the stuck/plausibility checks can see it"),
    FaultTemplate("out_of_range", K.OUT_OF_RANGE, "Imu.AccelLat", twin=True,
                  note="valid CRC over a value beyond the DBC range"),
    FaultTemplate("bias_step", K.BIAS_STEP, "Imu.YawRate", duration=1.0, params={"bias": 0.25},
                  note="gyro offset jump of 0.25 rad/s (14 deg/s), CRC valid"),
    FaultTemplate("drift", K.DRIFT, "Imu.YawRate", duration=1.5, params={"rate": 0.2},
                  note="gyro drifting at 0.2 rad/s^2, CRC valid"),
    # SG7, analytic redundancy: value faults of the gyro, a_y and the steering angle
    FaultTemplate("gyro_bias_0.1", K.BIAS_STEP, "Imu.YawRate", duration=1.0, params={"bias": 0.1},
                  note="gyro offset of 0.1 rad/s (5.7 deg/s), CRC valid"),
    FaultTemplate("gyro_drift_0.05", K.DRIFT, "Imu.YawRate", duration=1.5, params={"rate": 0.05},
                  note="gyro drifting at 0.05 rad/s^2, CRC valid"),
    FaultTemplate("steer_bias_2deg", K.BIAS_STEP, "Steering.SteerAngle", duration=1.0,
                  params={"bias": math.radians(2.0)}, note="steering-angle offset of 2 deg, CRC valid"),
    FaultTemplate("accel_lat_bias_1", K.BIAS_STEP, "Imu.AccelLat", duration=1.0, params={"bias": 1.0},
                  note="lateral-accelerometer offset of 1 m/s^2, CRC valid"),
    FaultTemplate("noise_spike", K.NOISE_SPIKE, "Imu.AccelLat", params={"amplitude": 15.0, "frames": 2}, twin=True,
                  note="two frames with a 15 m/s^2 spike, CRC valid"),
    FaultTemplate("babbling_node", K.BABBLING_NODE, duration=0.3, params={"id": 0x000, "rate": 3700.0}, twin=True,
                  note="ID 0x000 at bus saturation: every other frame loses arbitration, both ways"),
    FaultTemplate("spoofed_frame", K.SPOOFED_FRAME, "Imu.YawRate", params={"value": 0.0},
                  note="a third node forges 'no yaw' with a valid CRC and counter"),
    FaultTemplate("spoofed_frame@BrakeCmd", K.SPOOFED_FRAME, "BrakeCmd.PressureDemandLeft", params={"value": 80.0},
                  twin=True, note="a third node commands 80 bar left (the old finding: it rolled the trike over); "
                                  "the MAC no longer matches: rejected"),
    FaultTemplate("brake_stuck", K.BRAKE_STUCK, "right", duration=1.0, params={"pressure": 30.0},
                  note="right modulator stuck at 30 bar"),
    FaultTemplate("controller_overrun", K.CONTROLLER_OVERRUN, duration=0.15,
                  note="15 RCU cycles not run: the brake unit must release, status must resume"),
    FaultTemplate("error_frames", K.ERROR_FRAMES, "rcu", params={"rate": 100.0, "loss": 0.2}, twin=True,
                  note="noisy bus at the RCU: error frames, 20 % of frames destroyed"),
    FaultTemplate("bus_off", K.BUS_OFF, "rcu", duration=0.3, params={"tx": "raise"}, twin=True,
                  note="RCU controller bus-off for 300 ms: sends fail (ENETDOWN), nothing received"),
    # SecOC (SG6): every attack frame must act as lost (twin)
    FaultTemplate("forged_cmd", K.FORGED_CMD, "BrakeCmd", twin=True,
                  note="150 bar left with the expected freshness byte and a random MAC"),
    FaultTemplate("wrong_key_cmd", K.WRONG_KEY_CMD, "BrakeCmd", twin=True,
                  note="150 bar left, a real CMAC over the full freshness value, under a wrong key"),
    FaultTemplate("replay_immediate", K.REPLAY, "BrakeCmd", twin=True, note="every authentic frame again, at once"),
    FaultTemplate("replay_1s", K.REPLAY, "BrakeCmd", params={"after": 1.0}, twin=True,
                  note="the authentic frames of 1 s before, each before a genuine one"),
    FaultTemplate("replay_new_trip", K.REPLAY, "BrakeCmd", duration=1.0, params={"new_trip": True}, twin=True,
                  note="the brake unit starts a new trip; the old trip's frames replayed from its start"),
    FaultTemplate("freshness_rollback", K.FRESHNESS_ROLLBACK, "SecOcSync", params={"age": 0.5}, twin=True,
                  note="an authentic SecOcSync of 0.5 s before after each genuine one: the RCU must not go back"),
    FaultTemplate("tampered_sync", K.TAMPERED_SYNC, "SecOcSync", params={"jump": 1000}, twin=True,
                  note="ResetCounter +1000, MAC as sent: the RCU rejects it, misses epochs, stops commanding"),
    FaultTemplate("wrong_key_unit", K.WRONG_KEY_UNIT, note="brake unit with a wrong key: accepts nothing, releases"),
)
assert {t.kind for t in CATALOGUE} == set(FaultKind), "every fault kind needs a campaign scenario"
assert len({t.name for t in CATALOGUE}) == len(CATALOGUE)


# kinds whose frames must act exactly like lost ones (the SG1 twin applies)
TWIN_KINDS = frozenset(t.kind for t in CATALOGUE if t.twin)


@dataclass(frozen=True)
class Case:
    """One campaign case: a fault (or none, the baseline) on a manoeuvre."""

    maneuver: ManeuverCase
    fault: FaultTemplate | None

    @property
    def name(self) -> str:
        return f"{self.fault.name if self.fault else 'no_fault'}/{self.maneuver.name}"

    @property
    def seed(self) -> int:
        """The injector's seed (the plant's sensor seed is the manoeuvre's)."""
        return zlib.crc32(self.name.encode()) & 0x7FFFFFFF

    @property
    def onset(self) -> float:
        if self.fault is None:
            return math.inf
        return self.fault.onset if self.fault.onset is not None else self.maneuver.onset

    def scenario(self) -> FaultScenario | None:
        if self.fault is None:
            return None
        return self.fault.scenario(self.maneuver.onset, self.seed)


def templates(names: list[str] | None = None) -> list[FaultTemplate]:
    """Catalogue entries by scenario name or fault kind (all when ``names`` is None)."""
    if not names:
        return list(CATALOGUE)
    out: list[FaultTemplate] = []
    for n in names:
        hit = [t for t in CATALOGUE if t.name == n or t.kind.value == n]
        if not hit:
            raise ValueError(f"unknown fault {n!r}; choose from: {', '.join(t.name for t in CATALOGUE)}")
        out.extend(t for t in hit if t not in out)
    return out


def maneuvers(names: list[str] | None = None, duration: float | None = None) -> list[ManeuverCase]:
    if not names:
        names = list(MANEUVERS)
    out = []
    for n in names:
        if n not in MANEUVERS:
            raise ValueError(f"unknown campaign manoeuvre {n!r}; choose from: {', '.join(MANEUVERS)}")
        m = MANEUVERS[n]
        out.append(m.short(duration) if duration is not None else m)
    return out


def cases(faults: list[FaultTemplate], mans: list[ManeuverCase], baseline: bool = True) -> list[Case]:
    """The baseline of each manoeuvre (no fault; SG5) first, then every fault x manoeuvre."""
    out = [Case(m, None) for m in mans] if baseline else []
    out += [Case(m, f) for f in faults for m in mans]
    return out


