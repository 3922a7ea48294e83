"""``trike analyze LOG --key PATH``: verify every ``BrakeCmd`` of a log (SecOC freshness and MAC).

One accumulator (``build`` / ``feed`` / ``report``, the analyser's shape): the frames of
``SecOcSync`` and ``BrakeCmd`` are taken in file order by a *following*
:class:`dbc.secoc.CommandVerifier` -- it takes the epochs from the authentic syncs the
brake unit sent (a sync that fails its MAC is counted and ignored) and checks each
command exactly as the brake unit does (window, epochs, MAC). Report key
``auth_errors``: ``{"checked": true, "verified": n, "mac": n, "freshness": n, "no_sync": n,
"syncs": {...}, "first": [{line, t_s, reason}, ...]}``; without a key
``{"checked": false, "reason": "..."}``: the MACs were not verified. The key itself is never
reported.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from tools.logs.accumulator import Accumulator

if TYPE_CHECKING:
    from dbc.secoc import Key

FIRST = 10              # failures listed with their line numbers (all are counted)
FLAG_EXT_ERR_RTR = 0x7  # logio flags: extended, error and remote frames are not these messages

NOT_CHECKED = {"checked": False, "reason": "no --key given: BrakeCmd MACs and freshness were not verified"}


class AuthCheck(Accumulator):
    """Follows the log's SecOcSync epochs and verifies every BrakeCmd (without a key: says so)."""

    def __init__(self, contract, key: Key | None, window: int) -> None:
        from dbc.secoc import SECURED, SYNC, CommandVerifier, Verdict
        self.verdict_ok = Verdict.OK
        self.verifier = CommandVerifier(key, contract, trip=0, window=window) if key is not None else None
        self.cmd_id = contract[SECURED].frame_id
        self.sync_id = contract[SYNC].frame_id
        self.counts = {"verified": 0, "mac": 0, "freshness": 0, "no_sync": 0}
        self.syncs = {"accepted": 0, "repeated": 0, "mac": 0, "freshness": 0}
        self.first: list[tuple[int, int, str]] = []    # (line, ts_ns, reason)
        self.t0: int | None = None

    @classmethod
    def build(cls, contract, options: dict) -> "AuthCheck | None":
        """``options["key"]``: a :class:`Key` or a key file path (``--key``), or None. Without
        a key there is nothing to verify: None, and the analyser reports ``NOT_CHECKED``
        (so a log analysis without ``--key`` imports neither SecOC nor cantools)."""
        key = options.get("key")
        if key is None:
            return None
        from dbc.secoc import SECURED, SYNC, Key
        if SECURED not in contract.by_name or SYNC not in contract.by_name:
            return None
        if not isinstance(key, Key):
            key = Key.load(key)
        from plant_sim.params import BrakeParams   # the brake unit's acceptance window
        return cls(contract.with_cantools(), key, int(options.get("freshness_window") or BrakeParams().freshness_window))

    def feed(self, batch) -> None:
        self.feed_frames(getattr(batch, "frames", batch))

    def feed_frames(self, fa) -> None:
        if self.verifier is None or not len(fa):
            return
        if self.t0 is None:
            self.t0 = int(fa.ts_ns.min())
        std = (fa.flags & FLAG_EXT_ERR_RTR) == 0
        rows = np.flatnonzero(std & np.isin(fa.can_id, (self.cmd_id, self.sync_id)) & (fa.dlc == 8))
        for r in rows.tolist():
            self.check(int(fa.can_id[r]), fa.data[r, :8].tobytes(), int(fa.line[r]), int(fa.ts_ns[r]))

    def check(self, can_id: int, data: bytes, line: int = 0, ts_ns: int = 0) -> str | None:
        """One 8-byte standard data frame at the sync's or the command's ID, in bus order:
        a ``SecOcSync`` moves the epoch (None returned), a ``BrakeCmd`` is verified and its
        verdict returned and counted: ``verified``, ``mac``, ``freshness`` or ``no_sync``."""
        if can_id == self.sync_id:
            v = self.verifier.follow(data)
            self.syncs[{"ok": "accepted", "repeat": "repeated"}.get(v.value, v.value)] += 1
            return None
        if self.verifier.reset < 0:
            reason = "no_sync"
        else:
            v = self.verifier.verify(data)
            reason = "verified" if v is self.verdict_ok else v.value
        self.counts[reason] += 1
        if reason != "verified" and len(self.first) < FIRST:
            self.first.append((line, ts_ns, reason))
        return reason

    def clear_counts(self) -> None:
        """Counters to zero; the epochs followed so far stay (the next command still verifies)."""
        self.counts = dict.fromkeys(self.counts, 0)
        self.syncs = dict.fromkeys(self.syncs, 0)
        self.first.clear()

    def report(self, time=None) -> dict:
        if self.verifier is None:
            return {"auth_errors": dict(NOT_CHECKED)}
        t0 = getattr(time, "t_min", None) or self.t0 or 0
        return {"auth_errors": {"checked": True, **self.counts, "syncs": dict(self.syncs),
                                "first": [{"line": ln, "t_s": round((ts - t0) / 1e9, 6), "reason": why}
                                          for ln, ts, why in self.first]}}
