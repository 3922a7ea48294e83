"""The brake unit (rear modulator) as its own node logic.

- consumes ``BrakeCmd`` through a :class:`dbc.codec.FrameDecoder`: a frame that fails
  E2E (CRC, counter), has the wrong DLC or a value out of range is rejected, counted
  (``CmdRejected``) and flagged (``BrakeFaults`` bit 1) - its demand is never used;
- holds the last valid demand; if no valid command arrives for ``cmd_timeout`` (100 ms)
  it releases both circuits (demand 0) and sets bit 0 until a valid command returns;
- reports the actual pressures (``BrakeStatus``) and actuator faults: bit 2 (left) /
  bit 3 (right) when the measured pressure does not follow the demand by more than
  ``fault_threshold`` for ``fault_time`` (e.g. a stuck valve, :meth:`inject_stuck`).

Time is the plant's simulated time, so the 100 ms timeout means the same in real
time and in lock-step runs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import can

from .brakes import BrakeHydraulics
from .params import BrakeParams

FAULT_CMD_TIMEOUT = 0x1
FAULT_CMD_REJECTED = 0x2
FAULT_ACTUATOR_LEFT = 0x4
FAULT_ACTUATOR_RIGHT = 0x8

BRAKE_CMD = "BrakeCmd"


@dataclass
class BrakeUnitCounters:
    accepted: int = 0
    rejected: int = 0                       # BrakeCmd frames rejected (E2E, DLC, range)
    rejected_by_status: dict[str, int] = field(default_factory=dict)
    ignored: int = 0                        # frames that are not BrakeCmd at all
    timeouts: int = 0                       # times the 100 ms timeout released the brakes


class BrakeUnit:
    """Brake-unit node logic between the bus and the plant's hydraulics."""

    def __init__(self, params: BrakeParams, hydraulics: BrakeHydraulics, decoder=None) -> None:
        if decoder is None:
            from dbc.codec import FrameDecoder, load_contract

            decoder = FrameDecoder(load_contract(), consumed={BRAKE_CMD})
        self.params = params
        self.hydraulics = hydraulics
        self.decoder = decoder
        self.counters = BrakeUnitCounters()
        self.cmd_left = 0.0                 # last valid demand (bar)
        self.cmd_right = 0.0
        self.rcu_mode = 0
        self.last_sync_echo: int | None = None
        self.last_valid_t: float = 0.0      # start counts as "last heard": released anyway
        self.last_reject_t: float | None = None
        self.timed_out = False
        self._track_err_since = {"left": None, "right": None}
        self.actuator_fault = {"left": False, "right": False}

    # ---------------------------------------------------------------- bus side
    def handle_frame(self, msg: can.Message, t: float):
        """Decode one received frame at plant time ``t``; returns the DecodedFrame."""
        res = self.decoder.decode(msg)
        if res.name != BRAKE_CMD:
            self.counters.ignored += 1
            return res
        if not res.ok:
            self.counters.rejected += 1
            key = res.status.value
            self.counters.rejected_by_status[key] = self.counters.rejected_by_status.get(key, 0) + 1
            self.last_reject_t = t
            return res
        s = res.signals
        self.counters.accepted += 1
        self.cmd_left = float(s["PressureDemandLeft"])
        self.cmd_right = float(s["PressureDemandRight"])
        self.rcu_mode = int(s.get("RcuMode", 0))
        self.last_sync_echo = int(s["SyncEcho"])
        self.last_valid_t = t
        if self.timed_out:
            self.timed_out = False
        return res

    # ------------------------------------------------------------ actuator side
    def update(self, t: float) -> tuple[float, float]:
        """Demand for the hydraulics at time ``t`` (call every physics step)."""
        if t - self.last_valid_t >= self.params.cmd_timeout - 1e-9:
            if not self.timed_out:
                self.timed_out = True
                self.counters.timeouts += 1
            dl, dr = 0.0, 0.0
        else:
            dl, dr = self.cmd_left, self.cmd_right
        self.hydraulics.demand(dl, dr)
        self._monitor(t, dl, dr)
        return dl, dr

    def _monitor(self, t: float, dl: float, dr: float) -> None:
        p = self.params
        for side, d, actual in (("left", dl, self.hydraulics.left), ("right", dr, self.hydraulics.right)):
            target = min(max(d, 0.0), p.p_max)
            if abs(target - actual) > p.fault_threshold:
                since = self._track_err_since[side]
                if since is None:
                    self._track_err_since[side] = t
                elif t - since >= p.fault_time:
                    self.actuator_fault[side] = True
            else:
                self._track_err_since[side] = None

    def inject_stuck(self, side: str | None, pressure: float | None = None) -> None:
        """Fault hook: the ``side`` actuator sticks at its pressure (None: clear)."""
        self.hydraulics.stick(side, pressure)
        if side is None:
            self.actuator_fault = {"left": False, "right": False}

    # ----------------------------------------------------------------- status
    def faults(self, t: float) -> int:
        bits = 0
        if self.timed_out:
            bits |= FAULT_CMD_TIMEOUT
        if self.last_reject_t is not None and t - self.last_reject_t < self.params.cmd_timeout:
            bits |= FAULT_CMD_REJECTED
        if self.actuator_fault["left"]:
            bits |= FAULT_ACTUATOR_LEFT
        if self.actuator_fault["right"]:
            bits |= FAULT_ACTUATOR_RIGHT
        return bits

    def status_signals(self, t: float) -> dict[str, Any]:
        """BrakeStatus signal values."""
        return {
            "BrakeFaults": self.faults(t),
            "PressureLeft": self.hydraulics.left,
            "PressureRight": self.hydraulics.right,
            "CmdRejected": self.counters.rejected % 65536,
        }
