"""What ``trike monitor`` knows about a trike bus, fed one frame at a time, in bounded memory.

Every frame goes through :class:`dbc.codec.FrameDecoder` (all messages consumed: a
diagnostic listener) and, for E2E-protected messages, an :class:`dbc.e2e.E2EReceiver`, so
the monitor judges frames exactly as a node does. Kept per message: frame count, arrival
times of the last :data:`RATE_WINDOW` s (the rate), the last good frame (age), the E2E
state and the rejected frames by reason. Kept for the rollover view: the last values of
``RcuStatus`` (mode, fault bits, RI used), ``RcuEstimate`` (RI model / measured),
``PlantTruthA`` (true RI), ``BrakeCmd`` (demands) and ``BrakeStatus`` (pressures), and a
short history (:data:`HISTORY` points) of the estimated and the true RI.

Authentication (``BrakeCmd`` carries a SecOC MAC, :mod:`dbc.secoc`): with a key, every
``SecOcSync`` and ``BrakeCmd`` goes through the analyser's :class:`tools.logs.secoc_check.AuthCheck`
(a following verifier, judging each command as the brake unit does); a command that fails
(MAC or freshness) is a rejected frame of ``BrakeCmd`` and its demand is not shown. Without a
key the MACs are not verified (said on screen); the brake unit's own tally
(``BrakeStatus.AuthRejected`` / ``AuthFault``) is shown either way.

Times are the frames' own timestamps (a log plays in its own time; a live bus stamps on
reception); ``now`` is given by the driver (the latest frame, or that plus the wall time
since, while the bus is silent).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import can

from dbc.codec import Contract, DecodeStatus, FrameDecoder
from dbc.e2e import E2EReceiver, E2EState

RATE_WINDOW = 1.0     # s of arrivals kept per message for its rate
HISTORY = 48          # RI points kept for the gauges' history ...
HISTORY_DT = 0.1      # ... one per this many s of bus time (about 5 s of history)
MAX_RATE_SAMPLES = 4096
AUTH_REJECTS = ("mac", "freshness")      # SecOC verdicts for which the brake unit rejects a command


@dataclass
class MessageView:
    """One DBC message as seen on the bus."""

    name: str
    cycle_time: float | None
    receiver: E2EReceiver | None
    count: int = 0
    last_good: float | None = None
    arrivals: deque = field(default_factory=lambda: deque(maxlen=MAX_RATE_SAMPLES))
    rejected: dict[str, int] = field(default_factory=dict)

    def rate(self, now: float) -> float:
        """Frames per second over the last :data:`RATE_WINDOW` s."""
        a = self.arrivals
        while a and a[0] <= now - RATE_WINDOW:
            a.popleft()
        return len(a) / RATE_WINDOW

    def e2e_state(self, now: float) -> str:
        if self.receiver is None:
            return "-"
        return self.receiver.check(now).value


class MonitorState:
    """The monitor's model of the bus; :meth:`feed` one frame, :meth:`reset` the counters."""

    def __init__(self, contract: Contract, key=None) -> None:
        """``key``: a :class:`dbc.secoc.Key` (or a key file path) to verify ``BrakeCmd``; None: not verified."""
        self.contract = contract
        self.decoder = FrameDecoder(contract, consumed=None)
        db = contract.db
        self.mode_names = self._choices(db, "RcuStatus", "RcuMode")
        from tools.logs.rollover_view import fault_names
        self.fault_names = fault_names(db)
        self.values: dict[str, dict[str, float]] = {}     # last good signals per message (kept by reset)
        from tools.logs.secoc_check import AuthCheck
        self.auth = AuthCheck.build(contract, {"key": key})   # None: no key, or no SecOC in this DBC
        self.has_key = key is not None
        self.reset()

    @staticmethod
    def _choices(db, msg: str, sig: str) -> dict[int, str]:
        try:
            s = db.get_message_by_name(msg).get_signal_by_name(sig)
        except KeyError:
            return {}
        return {int(k): str(v) for k, v in (s.choices or {}).items()}

    def reset(self) -> None:
        """Counters and histories to zero (key ``r``); the last values stay."""
        self.messages = {n: MessageView(n, s.cycle_time, E2EReceiver(s.cycle_time) if s.protected and s.cycle_time
                                        else None) for n, s in self.contract.by_name.items()}
        self.decoder.reset()
        self.frames = 0
        self.unknown = 0
        self.bus_rejects: dict[str, int] = {}     # frames with no DBC message: unknown ID, error, 29-bit
        self.ri_history: deque = deque(maxlen=HISTORY)
        self.ri_true_history: deque = deque(maxlen=HISTORY)
        self.latest: float | None = None
        self.first: float | None = None
        self.auth_last: tuple[float, str] | None = None    # (time, verdict) of the last BrakeCmd verified
        if self.auth is not None:
            self.auth.clear_counts()

    def _authenticate(self, msg: can.Message, t: float) -> str | None:
        """The SecOC verdict of a ``BrakeCmd`` (None: not verified, or not a command)."""
        a = self.auth
        if (a is None or msg.arbitration_id not in (a.cmd_id, a.sync_id) or msg.is_extended_id
                or msg.is_error_frame or msg.is_remote_frame or len(msg.data) != 8):
            return None
        verdict = a.check(msg.arbitration_id, bytes(msg.data), self.frames, int(round(t * 1e9)))
        if verdict is not None:
            self.auth_last = (t, verdict)
        return verdict

    def feed(self, msg: can.Message) -> None:
        fr = self.decoder.decode(msg)
        t = fr.timestamp
        verdict = self._authenticate(msg, t)
        self.frames += 1
        self.latest = t if self.latest is None else max(self.latest, t)
        if self.first is None:
            self.first = t
        mv = self.messages.get(fr.name) if fr.name is not None else None
        if mv is None:
            key = fr.status.value
            self.bus_rejects[key] = self.bus_rejects.get(key, 0) + 1
            return
        mv.count += 1
        mv.arrivals.append(t)
        good = fr.status in (DecodeStatus.OK, DecodeStatus.NOT_CONSUMED)
        if mv.receiver is not None:
            mv.receiver.on_frame(good, t)
        if good and verdict in AUTH_REJECTS:
            good, key = False, f"auth_{verdict}"      # the brake unit would not apply it
        elif not good:
            key = fr.status.value
        if not good:
            mv.rejected[key] = mv.rejected.get(key, 0) + 1
            return
        mv.last_good = t
        self.values[fr.name] = fr.signals
        if fr.name == "RcuEstimate" and "RiModel" in fr.signals:
            self._history(self.ri_history, t, fr.signals["RiModel"])
        elif fr.name == "PlantTruthA" and "RiTrue" in fr.signals:
            self._history(self.ri_true_history, t, fr.signals["RiTrue"])

    @staticmethod
    def _history(h: deque, t: float, v: float) -> None:
        """One point per :data:`HISTORY_DT`: the largest |RI| in it (a peak is never lost)."""
        if h and t - h[-1][0] < HISTORY_DT:
            if abs(v) > abs(h[-1][1]):
                h[-1] = (h[-1][0], v)
        else:
            h.append((t, v))

    # -- what the view shows ---------------------------------------------------------------------
    def rejected_total(self) -> int:
        return sum(sum(m.rejected.values()) for m in self.messages.values()) + sum(self.bus_rejects.values())

    def mode(self) -> str | None:
        v = self.values.get("RcuStatus", {}).get("RcuMode")
        return None if v is None else self.mode_names.get(int(v), str(int(v)))

    def faults(self) -> list[str]:
        v = self.values.get("RcuStatus", {}).get("RcuFaults")
        if v is None:
            return []
        bits = int(v)
        return [self.fault_names.get(b, f"bit{b}") for b in range(16) if bits >> b & 1]

    def value(self, message: str, signal: str) -> float | None:
        return self.values.get(message, {}).get(signal)

    def auth_summary(self) -> dict | None:
        """BrakeCmd authentication as counted here: ``{verified, mac, freshness, no_sync,
        syncs: {...}, last: (t, verdict) | None}``; None when not verified (no key)."""
        if self.auth is None:
            return None
        return {**self.auth.counts, "syncs": dict(self.auth.syncs), "last": self.auth_last}

    def e2e_summary(self, now: float) -> dict[str, int]:
        out: dict[str, int] = {}
        for m in self.messages.values():
            if m.receiver is not None and m.count:
                s = m.e2e_state(now)
                out[s] = out.get(s, 0) + 1
        return out


E2E_STATES = tuple(s.value for s in E2EState)
