"""The brake unit (rear modulator) as its own node logic.

- consumes ``BrakeCmd`` through a :class:`dbc.codec.FrameDecoder`: a frame that has the
  wrong DLC or a value out of range is rejected, counted (``CmdRejected``) and flagged
  (``BrakeFaults`` bit 1) - its demand is never used;
- authenticates every ``BrakeCmd`` (SecOC, :class:`dbc.secoc.CommandVerifier`) before it
  holds its demand: a MAC or freshness failure is rejected, counted (``AuthRejected``)
  and flagged (bit 1); when the tally of failures (+1 each, -1 per authentic command)
  reaches ``auth_fail_limit`` it releases and sets ``AuthFault`` until the tally is back
  to 0. Without a key it applies nothing. It is the freshness master: every
  ``SecOcSync`` it sends (:meth:`sync_payload`) starts a new epoch;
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

from dbc.secoc import CommandVerifier, Key, Verdict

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
    auth_rejected: int = 0                  # BrakeCmd frames that failed SecOC (MAC, freshness, no key)
    auth_by_reason: dict[str, int] = field(default_factory=dict)


class BrakeUnit:
    """Brake-unit node logic between the bus and the plant's hydraulics."""

    def __init__(self, params: BrakeParams, hydraulics: BrakeHydraulics, decoder=None,
                 key: Key | None = None, trip: int = 1) -> None:
        from dbc.codec import FrameDecoder, load_contract

        if decoder is None:
            decoder = FrameDecoder(load_contract(), consumed={BRAKE_CMD})
        self.secoc = CommandVerifier(key, getattr(decoder, "contract", None) or load_contract(), trip=trip,
                                     window=int(params.freshness_window))
        self.auth_tally = 0
        self.auth_fault = False
        self.accepted_last = False          # the last frame handled was an authentic BrakeCmd
        self.sync_pending = False           # a new trip: send SecOcSync with the next frames
        self.last_cmd_data: bytes | None = None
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
        """Decode and authenticate one received frame at plant time ``t``; returns the
        DecodedFrame (``accepted_last`` says whether its demand is now held)."""
        res = self.decoder.decode(msg)
        self.accepted_last = False
        if res.name != BRAKE_CMD:
            self.counters.ignored += 1
            return res
        if not res.ok:
            self._reject(res.status.value, t)
            return res
        verdict = self.secoc.verify(bytes(msg.data))
        if verdict is not Verdict.OK:   # never hold a demand that failed authentication
            self.counters.auth_rejected += 1
            by = self.counters.auth_by_reason
            by[verdict.value] = by.get(verdict.value, 0) + 1
            self.auth_tally += 1
            if self.auth_tally >= self.params.auth_fail_limit:
                self.auth_fault = True
                self.auth_tally = int(self.params.auth_fail_limit)   # recovery needs that many authentic ones
            self.last_reject_t = t
            return res
        if self.auth_tally > 0:
            self.auth_tally -= 1
            if self.auth_tally == 0:
                self.auth_fault = False
        s = res.signals
        self.counters.accepted += 1
        self.accepted_last = True
        self.last_cmd_data = bytes(msg.data)
        self.cmd_left = float(s["PressureDemandLeft"])
        self.cmd_right = float(s["PressureDemandRight"])
        self.last_sync_echo = int(s["SyncEcho"])
        self.last_valid_t = t
        if self.timed_out:
            self.timed_out = False
        return res

    def _reject(self, kind: str, t: float) -> None:
        self.counters.rejected += 1
        self.counters.rejected_by_status[kind] = self.counters.rejected_by_status.get(kind, 0) + 1
        self.last_reject_t = t

    def sync_payload(self) -> bytearray | None:
        """Start a new freshness epoch: the ``SecOcSync`` payload to send (None without a key)."""
        self.sync_pending = False
        return self.secoc.new_epoch()

    def new_trip(self) -> None:
        """As after a power cycle: the next SecOC trip counter, announced by the next frames
        (every command of the earlier trip is stale from now on)."""
        self.secoc.new_trip()
        self.sync_pending = True

    # ------------------------------------------------------------ actuator side
    def update(self, t: float) -> tuple[float, float]:
        """Demand for the hydraulics at time ``t`` (call every physics step)."""
        if t - self.last_valid_t >= self.params.cmd_timeout - 1e-9:
            if not self.timed_out:
                self.timed_out = True
                self.counters.timeouts += 1
            dl, dr = 0.0, 0.0
        elif self.auth_fault:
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
            "CmdRejected": self.counters.rejected % 256,
            "AuthRejected": self.counters.auth_rejected % 128,
            "AuthFault": int(self.auth_fault),
        }
