"""The fault campaign's attacks on SecOC: forged, wrong-key and replayed ``BrakeCmd``
frames, a rolled-back or tampered ``SecOcSync``, a brake unit with the wrong key.

Each is a :class:`~tools.safety.fault_injection.Fault` (registered in its
``FAULT_CLASSES``): the attacker is a third node that sees every frame both nodes
receive (``rx`` on either side) and injects its own; it knows the DBC and everything on
the bus, never the key. Every injected frame is the fault's, so the twin run (mask)
drops exactly them and SG6 can compare.

Determinism: random MACs and the attacker's key come from the scenario's seed.
"""
from __future__ import annotations

import collections

import can

from dbc.secoc import SECURED, SYNC, Key, SecuredMessage, freshness_value

from tools.safety.fault_injection import Fault, FaultKind, _copy, brake_unit_of


def _attacker_key(rng) -> Key:
    return Key(bytes(rng.getrandbits(8) for _ in range(16)))


class _CmdAttack(Fault):
    """Base: a forged BrakeCmd just before each genuine one, with the attacker's pressures."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.cmd = SecuredMessage.of(contract, SECURED)
        self.sync = SecuredMessage.of(contract, SYNC)
        self.epoch: tuple[int, int] | None = None      # (trip, reset) read off the bus

    def _payload(self, msg: can.Message) -> bytearray:
        vals = self.editor.values(msg)
        vals["PressureDemandLeft"] = float(self.s.param("left"))
        vals["PressureDemandRight"] = float(self.s.param("right"))
        return bytearray(self.editor.reencode(msg, vals).data)

    def _forge(self, msg: can.Message) -> bytes:
        raise NotImplementedError

    def rx(self, msg, t, side):
        if side == "rcu" and not msg.is_error_frame and msg.arbitration_id == self.sync.frame_id and len(msg.data) == 8:
            d = bytes(msg.data)   # the attacker reads the epoch the brake unit announces (no MAC check: it cannot)
            self.epoch = (int.from_bytes(d[:2], "little"), self.sync.tx_freshness(d))
        if side != "plant" or not self.s.active(t) or not self.targets(msg) or len(msg.data) != 8:
            return [msg]
        self._effect(t)
        return [_copy(msg, data=self._forge(msg)), msg]


class ForgedCmd(_CmdAttack):
    """The genuine frame's freshness byte, a random 24-bit MAC."""

    def _forge(self, msg):
        p = self._payload(msg)
        p[5:8] = bytes(self.rng.getrandbits(8) for _ in range(3))
        return bytes(p)


class WrongKeyCmd(_CmdAttack):
    """A real CMAC over the full freshness value the brake unit expects, under the attacker's key."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.cmac = _attacker_key(self.rng).cmac()

    def _forge(self, msg):
        p = self._payload(msg)
        m = self.cmd.tx_freshness(bytes(msg.data))
        trip, reset = self.epoch if self.epoch is not None else (0, 0)
        return bytes(self.cmd.apply(self.cmac, p, freshness_value(trip, reset, m)))


class Replay(Fault):
    """Authentic BrakeCmd frames recorded from the start of the run, sent again."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.after = float(scenario.param("after"))
        self.new_trip = bool(scenario.param("new_trip"))
        if self.after < 0:
            raise ValueError("replay: 'after' must be >= 0 s")
        self.tape: list[tuple[float, can.Message]] = []
        self.played = 0
        self.tripped = False

    def on_tick(self, plant, rcu, t):
        if self.new_trip and not self.tripped and self.s.active(t):
            brake_unit_of(plant).new_trip()   # a power cycle of the brake unit: a new trip counter
            self.tripped = True

    def rx(self, msg, t, side):
        if side != "plant" or not self.targets(msg) or msg.is_error_frame:
            return [msg]
        active = self.s.active(t)
        if not active:
            if t < self.s.onset:
                self.tape.append((t, msg))
            return [msg]
        if self.after == 0 and not self.new_trip:
            self._effect(t)
            return [msg, _copy(msg)]      # right after the original: the same bytes again
        # the tape from its start (new trip) or from `after` s ago, one frame per genuine one
        due = (t - self.s.onset) if self.new_trip else (t - self.after)
        out = []
        while self.played < len(self.tape) and self.tape[self.played][0] <= due + 1e-9:
            out.append(_copy(self.tape[self.played][1]))
            self.played += 1
        if not self.new_trip:
            self.tape.append((t, msg))
        if out:
            self._effect(t, len(out))
        return out + [msg]


class FreshnessRollback(Fault):
    """After each genuine SecOcSync at the RCU, an authentic one from `age` s before."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.age = float(scenario.param("age"))
        self.tape: collections.deque[tuple[float, can.Message]] = collections.deque()

    def rx(self, msg, t, side):
        if side != "rcu" or not self.targets(msg) or msg.is_error_frame:
            return [msg]
        self.tape.append((t, msg))
        if not self.s.active(t):
            return [msg]
        old = None
        while self.tape and self.tape[0][0] <= t - self.age + 1e-9:
            old = self.tape.popleft()[1]
        if old is None:
            return [msg]
        self._effect(t)
        return [msg, _copy(old)]


class TamperedSync(Fault):
    """SecOcSync with its ResetCounter moved by `jump`, the MAC left as sent."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.jump = int(scenario.param("jump"))

    def rx(self, msg, t, side):
        if side != "rcu" or not self.s.active(t) or not self.targets(msg) or len(msg.data) != 8:
            return [msg]
        d = bytearray(msg.data)
        reset = (int.from_bytes(d[2:5], "big") + self.jump) % (1 << 24)
        d[2:5] = reset.to_bytes(3, "big")
        self._effect(t)
        return [_copy(msg, data=bytes(d))]


class WrongKeyUnit(Fault):
    """The brake unit's key is replaced by another for the duration (brake unit hook)."""

    def __init__(self, scenario, contract):
        super().__init__(scenario, contract)
        self.wrong = _attacker_key(self.rng)
        self.right = None
        self.done = False

    def on_tick(self, plant, rcu, t):
        unit = brake_unit_of(plant)
        if self.s.active(t) and self.right is None and not self.done:
            self.right = unit.secoc.rekey(self.wrong)
            self._effect(t)
        elif self.right is not None and not self.s.active(t):
            unit.secoc.rekey(self.right)      # the right key back
            self.right, self.done = None, True


SECOC_FAULT_CLASSES: dict[FaultKind, type[Fault]] = {
    FaultKind.FORGED_CMD: ForgedCmd, FaultKind.WRONG_KEY_CMD: WrongKeyCmd, FaultKind.REPLAY: Replay,
    FaultKind.FRESHNESS_ROLLBACK: FreshnessRollback, FaultKind.TAMPERED_SYNC: TamperedSync,
    FaultKind.WRONG_KEY_UNIT: WrongKeyUnit,
}
