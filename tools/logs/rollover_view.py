"""Trike-specific accumulators of the log analysis: the rollover index, brake
interventions, wheel lift, RCU modes and faults, and sensor-to-command latency. Each is
built only when the contract has its messages (a foreign DBC gets none of them).
"""
from __future__ import annotations

import math
import re

import numpy as np

from dbc.contract import BENCH_NODE, RCU_NODE
from tools.logs.accumulator import Accumulator, FrameBatch, Timebase, rounded
from tools.logs.streaming import MAX_INTERVALS, SAMPLE_CAP, IntervalTracker, Sample, Series, percentile

RI_THRESHOLDS = (0.6, 0.8, 1.0)
BRAKE_ACTIVE_BAR = 0.05
MAX_CHANGES = 1000


def _has(contract, message: str, *signals: str) -> bool:
    spec = contract.by_name.get(message)
    if spec is None:
        return False
    have = {s.name for s in spec.cantools_message.signals}
    return all(s in have for s in signals)


def _peak(prev, t: np.ndarray, v: np.ndarray):
    """(|v|, v, t) of the largest |v| so far."""
    i = int(np.argmax(np.abs(v)))
    return prev if prev is not None and abs(v[i]) <= prev[0] else (abs(float(v[i])), float(v[i]), int(t[i]))


class RolloverIndex(Accumulator):
    """|RI| from ``RcuStatus.RiControl`` (peak, intervals above thresholds) and the true RI
    from ``PlantTruthA.RiTrue`` when present."""

    def __init__(self, with_true: bool) -> None:
        self.peak = self.true_peak = None        # (abs, signed, t)
        self.series, self.true_series = Series(1), Series(1)
        self.trackers = {thr: IntervalTracker(("ri",)) for thr in RI_THRESHOLDS}
        self.with_true = with_true

    @classmethod
    def build(cls, contract, options: dict):
        if not _has(contract, "RcuStatus", "RiControl"):
            return None
        return cls(_has(contract, "PlantTruthA", "RiTrue"))

    def feed(self, batch: FrameBatch) -> None:
        ts = batch.frames.ts_ns
        r, s = batch.signals("RcuStatus", ("RiControl",))
        if r is not None:
            t, ri = ts[r], s["RiControl"]
            self.peak = _peak(self.peak, t, ri)
            self.series.add(t.astype(np.float64), ri)
            for thr, tr in self.trackers.items():
                tr.feed(t, np.abs(ri) > thr, {"ri": ri})
        r, s = batch.signals("PlantTruthA", ("RiTrue",)) if self.with_true else (None, None)
        if r is not None:
            self.true_peak = _peak(self.true_peak, ts[r], s["RiTrue"])
            self.true_series.add(ts[r].astype(np.float64), s["RiTrue"])

    def report(self, time: Timebase) -> dict:
        ri_int = {}
        for thr, tr in self.trackers.items():
            lst = []
            for d in tr.intervals(time.t_max):
                mx, mn = d["ri"]
                lst.append({"start_s": time.rel(d["start"]), "end_s": time.rel(d["end"]),
                            "duration_s": rounded((d["end"] - d["start"]) / 1e9),
                            "peak": rounded(mx if abs(mx) >= abs(mn) else mn, 4), "open": bool(d.get("open", False))})
            ri_int[f"{thr:.1f}"] = lst
        return {"ri_peak_abs": rounded(self.peak[0], 4) if self.peak else None,
                "ri_peak_at_s": time.rel(self.peak[2]) if self.peak else None,
                "ri_true_peak_abs": rounded(self.true_peak[0], 4) if self.true_peak else None,
                "ri_intervals": ri_int,
                "truncated_ri_intervals": any(t.count > MAX_INTERVALS for t in self.trackers.values())}


class BrakeInterventions(Accumulator):
    """Intervals with a ``BrakeCmd`` demand above :data:`BRAKE_ACTIVE_BAR` on either side,
    with the pressures ``BrakeStatus`` measured meanwhile."""

    def __init__(self, with_measured: bool) -> None:
        self.tracker = IntervalTracker(("pl", "pr"))
        self.demand, self.measured = Series(2), Series(2)
        self.with_measured = with_measured
        self.meas_carry = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        self.recent: list[dict] = []

    @classmethod
    def build(cls, contract, options: dict):
        if not _has(contract, "BrakeCmd", "PressureDemandLeft", "PressureDemandRight"):
            return None
        return cls(_has(contract, "BrakeStatus", "PressureLeft", "PressureRight"))

    def feed(self, batch: FrameBatch) -> None:
        ts = batch.frames.ts_ns
        rm, sm = batch.signals("BrakeStatus", ("PressureLeft", "PressureRight")) if self.with_measured else (None, None)
        tm, ml, mr = self.meas_carry
        if rm is not None:
            self.measured.add(ts[rm].astype(np.float64), sm["PressureLeft"], sm["PressureRight"])
            tm, ml, mr = (np.concatenate((tm, ts[rm])), np.concatenate((ml, sm["PressureLeft"])),
                          np.concatenate((mr, sm["PressureRight"])))
        r, s = batch.signals("BrakeCmd", ("PressureDemandLeft", "PressureDemandRight"))
        touched = list(self.recent)
        if r is not None:
            t, pl, pr = ts[r], s["PressureDemandLeft"], s["PressureDemandRight"]
            self.demand.add(t.astype(np.float64), pl, pr)
            before = len(self.tracker.closed)
            if self.tracker.open is not None:
                touched.append(self.tracker.open)
            self.tracker.feed(t, (pl > BRAKE_ACTIVE_BAR) | (pr > BRAKE_ACTIVE_BAR), {"pl": pl, "pr": pr})
            self.recent = list(self.tracker.closed[before:])
            touched.extend(self.recent)
        if self.tracker.open is not None:
            touched.append(self.tracker.open)
            self.recent.append(self.tracker.open)
        if tm.size and touched:
            self._measured(list({id(d): d for d in touched}.values()), tm, ml, mr)
        # BrakeStatus frames at the end of this chunk may belong to an interval whose
        # BrakeCmd is in the next chunk (same timestamps): keep the last ones
        self.meas_carry = (tm[-256:], ml[-256:], mr[-256:])

    @staticmethod
    def _measured(intervals, tm, ml, mr) -> None:
        order = np.argsort(tm, kind="stable")
        tm, ml, mr = tm[order], ml[order], mr[order]
        for d in intervals:
            end = d["end"] if d["end"] is not None else d.get("last", d["start"]) + 1
            a, b = np.searchsorted(tm, [d["start"], end], side="left")
            if b > a:
                d["ml"] = max(d.get("ml", -math.inf), float(ml[a:b].max()))
                d["mr"] = max(d.get("mr", -math.inf), float(mr[a:b].max()))

    def report(self, time: Timebase) -> dict:
        out = []
        on = BRAKE_ACTIVE_BAR
        for d in self.tracker.intervals(time.t_max):
            pl, pr = d["pl"][0], d["pr"][0]
            side = "both" if pl > on and pr > on else ("left" if pl > on else "right")
            out.append({"start_s": time.rel(d["start"]), "end_s": time.rel(d["end"]),
                        "duration_s": rounded((d["end"] - d["start"]) / 1e9), "side": side,
                        "peak_demand_left_bar": rounded(pl, 3), "peak_demand_right_bar": rounded(pr, 3),
                        "peak_measured_left_bar": rounded(d.get("ml"), 3),
                        "peak_measured_right_bar": rounded(d.get("mr"), 3), "open": bool(d.get("open", False))})
        return {"interventions": out, "truncated_interventions": self.tracker.count > MAX_INTERVALS}


class WheelLift(Accumulator):
    """Wheel-lift intervals and the roll-over instant from ``PlantTruthB``."""

    SIGNALS = ("WheelLiftLeft", "WheelLiftRight", "RolledOver")

    def __init__(self) -> None:
        self.trackers = {"left": IntervalTracker(), "right": IntervalTracker()}
        self.rolled_over_at: int | None = None

    @classmethod
    def build(cls, contract, options: dict):
        return cls() if _has(contract, "PlantTruthB", *cls.SIGNALS) else None

    def feed(self, batch: FrameBatch) -> None:
        r, s = batch.signals("PlantTruthB", self.SIGNALS)
        if r is None:
            return
        t = batch.frames.ts_ns[r]
        self.trackers["left"].feed(t, s["WheelLiftLeft"] != 0)
        self.trackers["right"].feed(t, s["WheelLiftRight"] != 0)
        ro = np.flatnonzero(s["RolledOver"] != 0)
        if ro.size and self.rolled_over_at is None:
            self.rolled_over_at = int(t[ro[0]])

    def report(self, time: Timebase) -> dict:
        lifts = [{"wheel": wheel, "start_s": time.rel(d["start"]), "end_s": time.rel(d["end"]),
                  "duration_s": rounded((d["end"] - d["start"]) / 1e9), "open": bool(d.get("open", False))}
                 for wheel, tr in self.trackers.items() for d in tr.intervals(time.t_max)]
        lifts.sort(key=lambda d: d["start_s"])
        return {"lift_intervals": lifts, "rolled_over_at_s": time.rel(self.rolled_over_at)}


def fault_names(db, msg: str = "RcuStatus", sig: str = "RcuFaults") -> dict[int, str]:
    """Bit -> name of ``RcuStatus.RcuFaults``, parsed from the signal's DBC comment."""
    try:
        s = db.get_message_by_name(msg).get_signal_by_name(sig)
    except KeyError:
        return {}
    text = s.comment or ""
    if isinstance(text, dict):
        text = next(iter(text.values()), "")
    text = text.split(":", 1)[-1]
    return {int(m.group(1)): m.group(2).strip().replace(" ", "_") for m in re.finditer(r"(\d+)\s+([^,;]+)", text)}


class ModesAndFaults(Accumulator):
    """Changes of ``RcuStatus.RcuMode`` (names from the DBC) and ``RcuFaults`` (bit names)."""

    def __init__(self, db) -> None:
        self.fault_names = fault_names(db)
        sig = db.get_message_by_name("RcuStatus").get_signal_by_name("RcuMode")
        self.mode_names = {int(k): str(v) for k, v in (sig.choices or {}).items()}
        self.mode_last: int | None = None
        self.fault_last: int | None = None
        self.mode_changes: list[dict] = []
        self.fault_changes: list[dict] = []
        self.fault_first: dict[int, tuple[int, int]] = {}    # bit -> (first ts, frames)

    @classmethod
    def build(cls, contract, options: dict):
        return cls(contract.db) if _has(contract, "RcuStatus", "RcuMode", "RcuFaults") else None

    def _bits(self, v: int) -> list[str]:
        return [self.fault_names.get(b, f"bit{b}") for b in range(16) if v >> b & 1]

    def feed(self, batch: FrameBatch) -> None:
        r, s = batch.signals("RcuStatus", ("RcuMode", "RcuFaults"))
        if r is None:
            return
        t, line = batch.frames.ts_ns[r], batch.frames.line[r]
        mode, faults = s["RcuMode"].astype(np.int64), s["RcuFaults"].astype(np.int64)
        mm = np.concatenate(([self.mode_last if self.mode_last is not None else int(mode[0])], mode))
        for j in np.flatnonzero(np.diff(mm) != 0)[: max(0, MAX_CHANGES - len(self.mode_changes))].tolist():
            a, b = int(mm[j]), int(mm[j + 1])
            self.mode_changes.append({"t_s": int(t[j]), "line": int(line[j]),
                                      "from": self.mode_names.get(a, a), "to": self.mode_names.get(b, b)})
        self.mode_last = int(mode[-1])
        ff = np.concatenate(([self.fault_last if self.fault_last is not None else 0], faults))
        for j in np.flatnonzero(np.diff(ff) != 0)[: max(0, MAX_CHANGES - len(self.fault_changes))].tolist():
            a, b = int(ff[j]), int(ff[j + 1])
            self.fault_changes.append({"t_s": int(t[j]), "line": int(line[j]), "from": a, "to": b,
                                       "set": self._bits(b & ~a), "cleared": self._bits(a & ~b)})
        self.fault_last = int(faults[-1])
        for bit in range(16) if (faults != 0).any() else ():
            on = np.flatnonzero(faults & (1 << bit))
            if on.size:
                first, cnt = self.fault_first.get(bit, (int(t[on[0]]), 0))
                self.fault_first[bit] = (first, cnt + on.size)

    def report(self, time: Timebase) -> dict:
        return {"mode_changes": [dict(m, t_s=time.rel(m["t_s"])) for m in self.mode_changes],
                "faults": {"ever_set": {self.fault_names.get(b, f"bit{b}"): {"bit": b, "first_s": time.rel(f), "frames": c}
                                        for b, (f, c) in sorted(self.fault_first.items())},
                           "changes": [dict(c, t_s=time.rel(c["t_s"])) for c in self.fault_changes]}}


class CommandLatency(Accumulator):
    """Sensor frame to the ``BrakeCmd`` that used it (the latest frame of that sensor
    before the command), and ``Sync`` matched through ``BrakeCmd.SyncEcho``."""

    def __init__(self, sources: tuple[str, ...], with_sync: bool) -> None:
        self.sources = sources
        self.with_sync = with_sync
        self.echo_mask = -1     # SyncEcho's bits (set from the DBC by build)
        self.lat = {s: Sample(SAMPLE_CAP) for s in sources + (("Sync",) if with_sync else ())}
        self.carry: dict[str, tuple[int, int]] = {}           # source -> (line, ts) of its last frame
        self.sync_carry = (np.zeros(0, np.int64),) * 3       # (line, ts, counter) of the last Syncs
        self.sync_unmatched = 0

    @classmethod
    def build(cls, contract, options: dict):
        if not _has(contract, "BrakeCmd"):
            return None
        sources = tuple(n for n in contract.consumed_by(RCU_NODE)
                        if BENCH_NODE not in contract[n].senders and n != "SecOcSync")   # inputs, not the SecOC sync
        out = cls(sources, _has(contract, "BrakeCmd", "SyncEcho") and _has(contract, "Sync", "SyncCounter"))
        if out.with_sync:
            sig = contract["BrakeCmd"].cantools_message.get_signal_by_name("SyncEcho")
            out.echo_mask = (1 << sig.length) - 1
        return out

    def feed(self, batch: FrameBatch) -> None:
        cmd = batch.accepted.get("BrakeCmd")
        if cmd is None or cmd.size == 0:
            return
        line, ts = batch.frames.line, batch.frames.ts_ns
        cl, ct = line[cmd], ts[cmd]
        for src in self.sources:
            r = batch.accepted.get(src, np.zeros(0, np.int64))
            sl, st = line[r], ts[r]
            if src in self.carry:
                sl = np.concatenate(([self.carry[src][0]], sl))
                st = np.concatenate(([self.carry[src][1]], st))
            if sl.size:
                self.carry[src] = (int(sl[-1]), int(st[-1]))
                j = np.searchsorted(sl, cl) - 1
                ok = j >= 0
                if ok.any():
                    self.lat[src].add((ct[ok] - st[j[ok]]) / 1e6)
        if self.with_sync:
            self._sync(batch, cl, ct)

    def _sync(self, batch: FrameBatch, cl: np.ndarray, ct: np.ndarray) -> None:
        _, s = batch.signals("BrakeCmd", ("SyncEcho",))
        echo = s["SyncEcho"].astype(np.int64)
        sl, stt, sc = self.sync_carry
        r, sy = batch.signals("Sync", ("SyncCounter",))
        if r is not None:
            sl = np.concatenate((sl, batch.frames.line[r]))
            stt = np.concatenate((stt, batch.frames.ts_ns[r]))
            sc = np.concatenate((sc, sy["SyncCounter"].astype(np.int64)))
        self.sync_carry = (sl[-8:], stt[-8:], sc[-8:])
        lat = np.full(cl.size, np.nan)
        j = np.searchsorted(sl, cl) - 1
        for back in range(4):
            jj = j - back
            cand = (jj >= 0) & np.isnan(lat)
            if not cand.any():
                break
            m = cand.copy()
            m[cand] = (sc[jj[cand]] & self.echo_mask) == echo[cand]   # SyncEcho: SyncCounter's low bits
            lat[m] = (ct[m] - stt[jj[m]]) / 1e6
        self.sync_unmatched += int(np.isnan(lat).sum())
        self.lat["Sync"].add(lat[~np.isnan(lat)])

    def report(self, time: Timebase) -> dict:
        lat = {}
        for src, smp in self.lat.items():
            v = smp.values()
            if v.size:
                lat[src] = {"count": int(v.size), "mean_ms": rounded(v.mean(), 4),
                            "p50_ms": rounded(percentile(v, 50), 4), "p99_ms": rounded(percentile(v, 99), 4),
                            "max_ms": rounded(v.max(), 4)}
        if "Sync" in lat or self.sync_unmatched:
            lat.setdefault("Sync", {"count": 0})["unmatched"] = self.sync_unmatched
        return {"latency": lat}


class OfflineRi(Accumulator):
    """RI recomputed by running the firmware on the log's sensor frames (``--reestimate``)."""

    def __init__(self, reestimator) -> None:
        self.re = reestimator

    def feed(self, batch: FrameBatch) -> None:
        self.re.feed(batch.frames, batch.accepted)

    def report(self, time: Timebase) -> dict:
        return {"ri_offline": self.re.summary()}
