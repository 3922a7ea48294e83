"""``trike analyze LOG``: timing, E2E and bus-load statistics and the rollover view of a CAN log.

The log is read in bounded chunks (:func:`tools.logs.logio.iter_log_chunks`: ``candump -L``
text with the numpy parser, other formats through python-can's ``LogReader``), decoded
vectorised (:class:`tools.logs.fast_decode.SignalDecoder`) and folded into streaming
accumulators, so memory stays bounded whatever the log's size (percentiles and figures
use a bounded, evenly decimated sample once a series exceeds :data:`SAMPLE_CAP` points).
Times in the report are seconds from the first frame (``start_time_s`` is the absolute
time of that frame), so the same frames in ``.log``, ``.asc`` or ``.blf`` give the same
report.

JSON keys (``--json`` prints one object; :func:`analyze_log` returns the same dict)
-----------------------------------------------------------------------------------
- ``log``, ``format`` (``candump`` or the python-can suffix), ``dbc``
- ``frames`` frames read; ``lines`` text lines (candump); ``start_time_s``; ``duration_s``
- ``messages``: per DBC message seen, ``{name: {id, count, cycle_ms, mean_period_ms,
  period_std_ms, period_p99_ms, jitter_p99_ms (p99 of |period - mean|), min_period_ms,
  max_gap_ms, max_gap_at_s, missing (frames missing against GenMsgCycleTime: a gap of
  g > 1.5 cycles counts round(g / cycle) - 1), dlc_errors, crc_errors, counter_repeated,
  counter_jumps (events of counter delta > 1 among CRC-good frames), counter_lost (sum of
  delta - 1)}}``; the E2E fields are present only for E2E-protected messages.
- ``e2e_errors``: ``{crc, counter_repeated, counter_jumps, counter_lost, by_message:
  {name: {...}}, first: [{t_s, line, message, kind, detail}]}`` (first 50 events)
- ``dlc_errors``: ``{count, by_message: {name: n}, first: [...]}``
- ``unknown_ids``: ``{count, by_id: {"0x123": n, "0x12345678x": n (extended)}}``
- ``remote_frames``: count; ``fd_frames``: count
- ``unparsed_lines``: ``{count, first: [{line, text, reason}]}`` (first 100)
- ``error_frames``: ``{count, classes: {name: n}, first: [{t_s, line, class_id, data}]}``
- ``bus_load``: ``{bitrate, nominal_bits, worst_case_bits, mean_nominal_pct,
  mean_worst_case_pct, peak_1s_nominal_pct, peak_1s_worst_case_pct, frames_per_s}``;
  bits per frame as can-utils ``canbusload`` counts them: 47 + 8·DLC nominal (67 + 8·DLC
  for 29-bit IDs), plus (34 + 8·DLC − 1) // 4 (resp. 54 + …) stuff bits worst case:
  111 / 135 bits for an 8-byte standard frame. Error frames are not counted.
- ``ri_peak_abs``: peak |RcuStatus.RiControl| (null if absent); ``ri_peak_at_s``
- ``ri_true_peak_abs``: peak |PlantTruthA.RiTrue| (null if absent)
- ``ri_offline``: RI recomputed offline by running the firmware on the log's sensor frames
  (:mod:`tools.logs.replay`): ``{available, peak_abs, max_abs_diff_vs_log, reason}``
- ``ri_intervals``: ``{"0.6": [...], "0.8": [...], "1.0": [...]}`` intervals with
  |RiControl| above each threshold: ``{start_s, end_s, duration_s, peak, open}``
  (``peak`` signed; ``open``: still above at the end of the log)
- ``interventions``: brake interventions from ``BrakeCmd`` (demand > 0.05 bar on either side):
  ``{start_s, end_s, duration_s, side (left/right/both), peak_demand_left_bar,
  peak_demand_right_bar, peak_measured_left_bar, peak_measured_right_bar, open}``
  (measured from ``BrakeStatus`` within the interval)
- ``lift_intervals``: wheel lift from ``PlantTruthB``: ``{wheel (left/right), start_s,
  end_s, duration_s, open}``; ``rolled_over_at_s`` (null if never)
- ``mode_changes``: ``[{t_s, line, from, to}]`` of ``RcuStatus.RcuMode`` (names from the DBC)
- ``faults``: ``{ever_set: {bit name: {bit, first_s, frames}}, changes: [{t_s, from, to, set, cleared}]}``
  of ``RcuStatus.RcuFaults`` (bit names parsed from the signal's DBC comment)
- ``latency``: sensor frame to the ``BrakeCmd`` that used it (the latest frame of that
  sensor before the command): ``{source: {count, mean_ms, p50_ms, p99_ms, max_ms}}`` for
  Steering, Imu, WheelSpeeds, BrakeStatus, and ``Sync`` matched through
  ``BrakeCmd.SyncEcho`` (``unmatched`` counts commands without their Sync)
- ``figures``: paths written in ``--out DIR`` (``ri_brakes.png``, ``periods.png``)
- ``truncated``: lists cut to their caps (interventions, intervals: 10 000 each)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbc.batch import BatchDecoder, counters_batch, profile2_crc_batch
from dbc.e2e import counter_delta, frames_lost
from tools.logs.logio import (FLAG_ERR, FLAG_EXT, FLAG_FD, FLAG_RTR, FrameArrays, LogChunk,
                         is_candump_path, iter_log_chunks)

SAMPLE_CAP = 200_000          # points kept per series for percentiles and figures
MAX_EVENTS = 50
MAX_INTERVALS = 10_000
RI_THRESHOLDS = (0.6, 0.8, 1.0)
BRAKE_ACTIVE_BAR = 0.05
LATENCY_SOURCES = ("Steering", "Imu", "WheelSpeeds", "BrakeStatus")
DEFAULT_BITRATE = 500_000

ERROR_CLASSES = {0x001: "tx_timeout", 0x002: "lost_arbitration", 0x004: "controller",
                 0x008: "protocol_violation", 0x010: "transceiver", 0x020: "no_ack",
                 0x040: "bus_off", 0x080: "bus_error", 0x100: "restarted", 0x200: "error_counters"}


# ---------------------------------------------------------------------------------------------
# streaming helpers

class Sample:
    """A bounded, evenly decimated sample of a series (keeps every ``stride``-th point;
    points may be rows of a 2-D array)."""

    def __init__(self, cap: int = SAMPLE_CAP, dtype=np.float64) -> None:
        self.cap = cap
        self.stride = 1
        self._phase = 0
        self.parts: list[np.ndarray] = []
        self.size = 0
        self.dtype = dtype

    def add(self, x: np.ndarray) -> None:
        if x.shape[0] == 0:
            return
        if self.stride > 1:
            start = (-self._phase) % self.stride
            self._phase = (self._phase + x.shape[0]) % self.stride
            x = x[start::self.stride]
        self.parts.append(np.asarray(x, self.dtype))
        self.size += x.shape[0]
        while self.size > self.cap:
            allv = self.values()[::2]
            self.parts = [allv]
            self.size = allv.shape[0]
            self.stride *= 2

    def values(self) -> np.ndarray:
        if len(self.parts) != 1:
            self.parts = [np.concatenate(self.parts)] if self.parts else [np.zeros(0, self.dtype)]
        return self.parts[0]


class Series(Sample):
    """(t, value...) rows decimated together (for figures)."""

    def __init__(self, ncols: int, cap: int = SAMPLE_CAP) -> None:
        super().__init__(cap)
        self.ncols = ncols

    def add(self, t: np.ndarray, *cols: np.ndarray) -> None:  # type: ignore[override]
        if t.size:
            super().add(np.column_stack([t, *cols]))

    def values(self) -> np.ndarray:
        v = super().values()
        return v.reshape(-1, self.ncols + 1)


class IntervalTracker:
    """Intervals where a condition holds, sample by sample, across chunks.

    ``feed(t, active, values)``: ``values`` are tracked as (max, min) per interval.
    An interval ends at the first sample where the condition no longer holds."""

    def __init__(self, names: tuple[str, ...] = (), cap: int = MAX_INTERVALS) -> None:
        self.names = names
        self.cap = cap
        self.open: dict | None = None
        self.closed: list[dict] = []
        self.count = 0

    def _new(self, t0: int) -> dict:
        d = {"start": t0, "end": None}
        for n in self.names:
            d[n] = [-math.inf, math.inf]
        return d

    def _merge(self, d: dict, vals: dict, s: int, e: int) -> None:
        for n in self.names:
            seg = vals[n][s:e]
            if seg.size:
                d[n][0] = max(d[n][0], float(seg.max()))
                d[n][1] = min(d[n][1], float(seg.min()))

    def _close(self, d: dict, t_end: int) -> None:
        d["end"] = t_end
        self.count += 1
        if len(self.closed) < self.cap:
            self.closed.append(d)

    def feed(self, t: np.ndarray, active: np.ndarray, vals: dict | None = None) -> None:
        n = t.size
        if n == 0:
            return
        vals = vals or {}
        a = active.astype(np.int8)
        prev = 1 if self.open is not None else 0
        edges = np.diff(np.concatenate(([prev], a, [0])))
        starts = np.flatnonzero(edges == 1)
        ends = np.flatnonzero(edges == -1)
        # runs: (start index or None for the continuation, end index exclusive)
        runs = []
        if prev:
            runs.append((None, int(ends[0])))
            ends = ends[1:]
        runs.extend((int(s), int(e)) for s, e in zip(starts, ends))
        for s, e in runs:
            if s is None:
                d = self.open
                s = 0
            else:
                d = self._new(int(t[s]))
            self._merge(d, vals, s, e)
            if e < n:
                self._close(d, int(t[e]))
                self.open = None
            else:
                d["last"] = int(t[n - 1])    # last sample where the condition held
                self.open = d

    def intervals(self, t_last: int | None) -> list[dict]:
        out = list(self.closed)
        if self.open is not None:
            d = dict(self.open)
            d["end"] = t_last
            d["open"] = True
            out.append(d)
        return out


@dataclass
class _MsgStats:
    name: str
    frame_id: int
    cycle: float | None
    protected: bool
    count: int = 0
    last_ts: int | None = None
    n_periods: int = 0
    sum_dev: float = 0.0       # sum of (period - cycle) in s
    sum_dev2: float = 0.0
    min_period: float = math.inf
    max_gap: float = 0.0
    max_gap_at: int | None = None
    missing: int = 0
    dlc_errors: int = 0
    crc_errors: int = 0
    counter_repeated: int = 0
    counter_jumps: int = 0
    counter_lost: int = 0
    last_counter: int | None = None
    rejected_since_good: int = 0
    periods: Sample = field(default_factory=lambda: Sample(SAMPLE_CAP, np.float64))


def _f(x, nd: int = 6):
    if x is None:
        return None
    x = float(x)
    if not math.isfinite(x):
        return None
    return round(x, nd)


def _fault_names(db, msg: str = "RcuStatus", sig: str = "RcuFaults") -> dict[int, str]:
    try:
        s = db.get_message_by_name(msg).get_signal_by_name(sig)
    except KeyError:
        return {}
    text = s.comment or ""
    if isinstance(text, dict):
        text = next(iter(text.values()), "")
    text = text.split(":", 1)[-1]
    out = {}
    for m in re.finditer(r"(\d+)\s+([^,;]+)", text):
        out[int(m.group(1))] = m.group(2).strip().replace(" ", "_")
    return out


# ---------------------------------------------------------------------------------------------
# the analyzer

class LogAnalyzer:
    """Feed :class:`tools.logs.logio.LogChunk` objects in file order, then call :meth:`report`."""

    def __init__(self, contract, bitrate: int | None = None, reestimate=None) -> None:
        db = self.db = contract.db
        self.dec = BatchDecoder(contract)
        if bitrate is None:
            try:
                bitrate = int(db.dbc.attributes["Baudrate"].value)
            except (AttributeError, KeyError, TypeError, ValueError):
                bitrate = DEFAULT_BITRATE
        self.bitrate = bitrate
        self.stats = {md.name: _MsgStats(md.name, md.frame_id, md.cycle_time, md.data_ids is not None)
                      for md in self.dec.messages.values()}
        self.frames = 0
        self.lines = 0
        self.n_unparsed = 0
        self.unparsed: list = []
        self.t_min: int | None = None
        self.t_max: int | None = None
        self.t_first: int | None = None
        self.e2e_events: list[dict] = []
        self.dlc_events: list[dict] = []
        self.unknown: dict[str, int] = {}
        self.remote = 0
        self.fd = 0
        self.err_count = 0
        self.err_classes: dict[str, int] = {}
        self.err_first: list[dict] = []
        self.bits_nominal = 0
        self.bits_worst = 0
        self.sec_bits_nom = np.zeros(0, np.int64)
        self.sec_bits_worst = np.zeros(0, np.int64)
        # rollover view
        have = set(self.dec.messages)
        self.have = have
        self.ri_peak = None   # (abs, signed, t)
        self.ri_true_peak = None
        self.ri_series = Series(1)
        self.ri_true_series = Series(1)
        self.brake_series = Series(2)
        self.meas_series = Series(2)
        self.ri_trackers = {thr: IntervalTracker(("ri",)) for thr in RI_THRESHOLDS}
        self.brake_tracker = IntervalTracker(("pl", "pr"))
        self.lift_trackers = {"left": IntervalTracker(), "right": IntervalTracker()}
        self.rolled_over_at: int | None = None
        self.meas_carry = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        self.brake_recent: list[dict] = []
        self.mode_last: int | None = None
        self.mode_changes: list[dict] = []
        self.fault_last: int | None = None
        self.fault_changes: list[dict] = []
        self.fault_first: dict[int, tuple[int, int]] = {}    # bit -> (first ts, frames)
        self.fault_names = _fault_names(db)
        self.mode_names = {}
        try:
            sig = db.get_message_by_name("RcuStatus").get_signal_by_name("RcuMode")
            self.mode_names = {int(k): str(v) for k, v in (sig.choices or {}).items()}
        except KeyError:
            pass
        self.lat = {s: Sample(SAMPLE_CAP) for s in LATENCY_SOURCES + ("Sync",)}
        self.lat_carry: dict[str, tuple[int, int]] = {}    # source -> (line, ts) of its last frame
        self.sync_carry: list[tuple[int, int, int]] = []   # (line, ts, counter) of the last Syncs
        self.sync_unmatched = 0
        self.reestimate = reestimate

    # -- per chunk ------------------------------------------------------------------------------
    def feed(self, chunk: LogChunk) -> None:
        fa = chunk.frames
        self.lines += chunk.lines
        self.n_unparsed += chunk.n_unparsed
        room = 100 - len(self.unparsed)
        if room > 0:
            self.unparsed.extend(chunk.unparsed[:room])
        n = len(fa)
        if n == 0:
            return
        self.frames += n
        ts = fa.ts_ns
        if self.t_first is None:
            self.t_first = int(ts[0])
        lo, hi = int(ts.min()), int(ts.max())
        self.t_min = lo if self.t_min is None else min(self.t_min, lo)
        self.t_max = hi if self.t_max is None else max(self.t_max, hi)
        flags = fa.flags
        err = (flags & FLAG_ERR) != 0
        self._errors(fa, err)
        self._bus_load(fa, err)
        self.fd += int(np.count_nonzero(flags & FLAG_FD))
        key = self.dec.message_index(fa)
        unknown = (key < 0) & ~err
        rtr = (flags & FLAG_RTR) != 0
        self.remote += int(np.count_nonzero(rtr & ~err))
        unk = unknown & ~rtr
        if unk.any():
            ids = fa.can_id[unk].astype(np.int64) | (((flags[unk] & FLAG_EXT) != 0).astype(np.int64) << 40)
            u, c = np.unique(ids, return_counts=True)
            for i, k in zip(u.tolist(), c.tolist()):
                name = f"0x{i & 0x1FFFFFFF:08X}x" if i >> 40 else f"0x{i:03X}"
                self.unknown[name] = self.unknown.get(name, 0) + k
        rows_ok: dict[str, np.ndarray] = {}
        for k, md in enumerate(self.dec.order):
            rows = np.flatnonzero(key == k)
            if rows.size == 0:
                rows_ok[md.name] = rows
                continue
            st = self.stats[md.name]
            st.count += rows.size
            self._timing(st, ts[rows])
            good_len = fa.dlc[rows] == md.length
            if not good_len.all():
                bad = rows[~good_len]
                st.dlc_errors += bad.size
                for r in bad[: max(0, MAX_EVENTS - len(self.dlc_events))].tolist():
                    self.dlc_events.append({"t_s": int(ts[r]), "line": int(fa.line[r]), "message": md.name,
                                            "detail": f"DLC {int(fa.dlc[r])}, expected {md.length}"})
            if md.data_ids is not None:
                rows_ok[md.name] = self._e2e(st, md, fa, rows, good_len)
            else:
                rows_ok[md.name] = rows[good_len]
        self._rollover(fa, rows_ok)
        if self.reestimate is not None:
            self.reestimate.feed(fa, rows_ok)

    def _errors(self, fa: FrameArrays, err: np.ndarray) -> None:
        if not err.any():
            return
        idx = np.flatnonzero(err)
        self.err_count += idx.size
        cls = fa.can_id[idx]
        for bit, name in ERROR_CLASSES.items():
            c = int(np.count_nonzero(cls & bit))
            if c:
                self.err_classes[name] = self.err_classes.get(name, 0) + c
        none = int(np.count_nonzero((cls & 0x3FF) == 0))
        if none:
            self.err_classes["unspecified"] = self.err_classes.get("unspecified", 0) + none
        for r in idx[: max(0, MAX_EVENTS - len(self.err_first))].tolist():
            self.err_first.append({"t_s": int(fa.ts_ns[r]), "line": int(fa.line[r]),
                                   "class_id": f"0x{int(fa.can_id[r]):08X}",
                                   "data": bytes(fa.data[r, :min(8, int(fa.dlc[r]))]).hex().upper()})

    def _bus_load(self, fa: FrameArrays, err: np.ndarray) -> None:
        ok = ~err
        if not ok.any():
            return
        flags = fa.flags[ok]
        ext = (flags & FLAG_EXT) != 0
        rtr = (flags & FLAG_RTR) != 0
        dl = np.where(rtr, 0, 8 * fa.dlc[ok].astype(np.int64))
        nominal = np.where(ext, 67, 47) + dl
        worst = nominal + (np.where(ext, 54, 34) + dl - 1) // 4
        self.bits_nominal += int(nominal.sum())
        self.bits_worst += int(worst.sum())
        sec = np.maximum((fa.ts_ns[ok] - self.t_first) // 1_000_000_000, 0)
        m = int(sec.max()) + 1
        if m > 10_000_000:      # absurd time span (bad timestamps): do not allocate
            return
        bn = np.bincount(sec, weights=nominal, minlength=m).astype(np.int64)
        bw = np.bincount(sec, weights=worst, minlength=m).astype(np.int64)
        if self.sec_bits_nom.size < m:
            self.sec_bits_nom = np.pad(self.sec_bits_nom, (0, m - self.sec_bits_nom.size))
            self.sec_bits_worst = np.pad(self.sec_bits_worst, (0, m - self.sec_bits_worst.size))
        self.sec_bits_nom[:m] += bn
        self.sec_bits_worst[:m] += bw

    def _timing(self, st: _MsgStats, t: np.ndarray) -> None:
        if st.last_ts is not None:
            t = np.concatenate(([st.last_ts], t))
        st.last_ts = int(t[-1])
        if t.size < 2:
            return
        p = np.diff(t) / 1e9
        st.n_periods += p.size
        ref = st.cycle or 0.0
        dev = p - ref
        st.sum_dev += float(dev.sum())
        st.sum_dev2 += float((dev * dev).sum())
        st.min_period = min(st.min_period, float(p.min()))
        i = int(np.argmax(p))
        if p[i] > st.max_gap:
            st.max_gap = float(p[i])
            st.max_gap_at = int(t[i])
        if st.cycle:
            big = p > 1.5 * st.cycle
            if big.any():
                st.missing += int((np.rint(p[big] / st.cycle) - 1).sum())
        st.periods.add(p)

    def _e2e(self, st: _MsgStats, md, fa: FrameArrays, rows: np.ndarray, good_len: np.ndarray) -> np.ndarray:
        """CRC and alive-counter checks; returns the rows that pass (DLC and CRC good).

        The counter is followed over the accepted frames; each rejected frame (wrong DLC
        or CRC) between two accepted ones is taken to have used one counter value, so a
        corrupted frame is counted once, as a CRC (or DLC) error, not again as a jump."""
        good = good_len.copy()
        lr = rows[good_len]
        if lr.size:
            data = fa.data[lr]
            crc = profile2_crc_batch(data, md.data_ids, md.length)
            bad = crc != data[:, 0]
            if bad.any():
                st.crc_errors += int(bad.sum())
                for r in lr[bad][: max(0, MAX_EVENTS - len(self.e2e_events))].tolist():
                    self.e2e_events.append({"t_s": int(fa.ts_ns[r]), "line": int(fa.line[r]), "message": md.name,
                                            "kind": "crc", "detail": f"CRC 0x{int(fa.data[r, 0]):02X} does not match"})
                good[np.flatnonzero(good_len)[bad]] = False
        pos = np.flatnonzero(good)          # positions of accepted frames among this chunk's rows
        ok_rows = rows[pos]
        if pos.size == 0:
            st.rejected_since_good += rows.size
            return ok_rows
        c = counters_batch(fa.data[ok_rows])
        skipped = np.diff(pos, prepend=-1) - 1     # rejected frames before each accepted one
        skipped[0] += st.rejected_since_good
        st.rejected_since_good = int(rows.size - 1 - pos[-1])
        if st.last_counter is not None:
            cc = np.concatenate(([st.last_counter], c))
            rr = np.concatenate(([-1], ok_rows))
            sk = skipped
        else:
            cc, rr, sk = c, ok_rows, skipped[1:]
        st.last_counter = int(c[-1])
        if cc.size >= 2:
            d = counter_delta(cc[:-1], cc[1:])
            rep = d == 0
            lost = frames_lost(d, sk)
            jmp = ~rep & (lost > 0)
            st.counter_repeated += int(rep.sum())
            st.counter_jumps += int(jmp.sum())
            st.counter_lost += int(lost[jmp].sum())
            if (rep | jmp).any() and len(self.e2e_events) < MAX_EVENTS:
                for j in np.flatnonzero(rep | jmp)[: MAX_EVENTS - len(self.e2e_events)].tolist():
                    r = int(rr[j + 1])
                    kind = "counter_repeated" if d[j] == 0 else "counter_jump"
                    self.e2e_events.append({"t_s": int(fa.ts_ns[r]), "line": int(fa.line[r]), "message": md.name,
                                            "kind": kind, "detail": f"counter {int(cc[j])} -> {int(cc[j + 1])}"})
        return ok_rows

    # -- rollover view ------------------------------------------------------------------------------
    def _sig(self, fa, rows_ok, msg, names):
        if msg not in self.have:
            return None, None
        r = rows_ok.get(msg)
        if r is None or r.size == 0:
            return None, None
        md = self.dec.messages[msg]
        avail = {s.name for s in md.signals}
        if not all(n in avail for n in names):
            return None, None
        return r, md.decode_data(fa.data[r], set(names))

    def _rollover(self, fa: FrameArrays, rows_ok: dict) -> None:
        ts = fa.ts_ns
        r, s = self._sig(fa, rows_ok, "RcuStatus", ("RiControl", "RcuMode", "RcuFaults"))
        if r is not None:
            t = ts[r]
            ri = s["RiControl"]
            i = int(np.argmax(np.abs(ri)))
            if self.ri_peak is None or abs(ri[i]) > self.ri_peak[0]:
                self.ri_peak = (abs(float(ri[i])), float(ri[i]), int(t[i]))
            self.ri_series.add(t.astype(np.float64), ri)
            for thr, tr in self.ri_trackers.items():
                tr.feed(t, np.abs(ri) > thr, {"ri": ri})
            self._changes(fa, r, s["RcuMode"].astype(np.int64), s["RcuFaults"].astype(np.int64))
        r, s = self._sig(fa, rows_ok, "PlantTruthA", ("RiTrue",))
        if r is not None:
            ri = s["RiTrue"]
            i = int(np.argmax(np.abs(ri)))
            if self.ri_true_peak is None or abs(ri[i]) > self.ri_true_peak[0]:
                self.ri_true_peak = (abs(float(ri[i])), float(ri[i]), int(ts[r][i]))
            self.ri_true_series.add(ts[r].astype(np.float64), ri)
        r, s = self._sig(fa, rows_ok, "PlantTruthB", ("WheelLiftLeft", "WheelLiftRight", "RolledOver"))
        if r is not None:
            t = ts[r]
            self.lift_trackers["left"].feed(t, s["WheelLiftLeft"] != 0)
            self.lift_trackers["right"].feed(t, s["WheelLiftRight"] != 0)
            ro = np.flatnonzero(s["RolledOver"] != 0)
            if ro.size and self.rolled_over_at is None:
                self.rolled_over_at = int(t[ro[0]])
        rm, sm = self._sig(fa, rows_ok, "BrakeStatus", ("PressureLeft", "PressureRight"))
        tm, ml, mr = self.meas_carry
        if rm is not None:
            self.meas_series.add(ts[rm].astype(np.float64), sm["PressureLeft"], sm["PressureRight"])
            tm = np.concatenate((tm, ts[rm]))
            ml = np.concatenate((ml, sm["PressureLeft"]))
            mr = np.concatenate((mr, sm["PressureRight"]))
        r, s = self._sig(fa, rows_ok, "BrakeCmd", ("PressureDemandLeft", "PressureDemandRight"))
        touched = list(self.brake_recent)
        if r is not None:
            t = ts[r]
            pl, pr = s["PressureDemandLeft"], s["PressureDemandRight"]
            self.brake_series.add(t.astype(np.float64), pl, pr)
            before = len(self.brake_tracker.closed)
            if self.brake_tracker.open is not None:
                touched.append(self.brake_tracker.open)
            self.brake_tracker.feed(t, (pl > BRAKE_ACTIVE_BAR) | (pr > BRAKE_ACTIVE_BAR), {"pl": pl, "pr": pr})
            new = self.brake_tracker.closed[before:]
            touched.extend(new)
            self.brake_recent = list(new)
            self._latency(fa, r, rows_ok)
        if self.brake_tracker.open is not None:
            touched.append(self.brake_tracker.open)
            self.brake_recent.append(self.brake_tracker.open)
        if tm.size and touched:
            uniq = {id(d): d for d in touched}
            self._measured(list(uniq.values()), tm, ml, mr)
        # BrakeStatus frames of the end of this chunk may belong to an interval whose
        # BrakeCmd is in the next chunk (same timestamps): keep the last ones
        keep = 256
        self.meas_carry = (tm[-keep:], ml[-keep:], mr[-keep:])

    def _measured(self, intervals, tm, ml, mr) -> None:
        order = np.argsort(tm, kind="stable")
        tm, ml, mr = tm[order], ml[order], mr[order]
        for d in intervals:
            end = d["end"] if d["end"] is not None else d.get("last", d["start"]) + 1
            a, b = np.searchsorted(tm, [d["start"], end], side="left")
            if b > a:
                d.setdefault("ml", -math.inf)
                d.setdefault("mr", -math.inf)
                d["ml"] = max(d["ml"], float(ml[a:b].max()))
                d["mr"] = max(d["mr"], float(mr[a:b].max()))

    def _changes(self, fa, rows, mode, faults) -> None:
        t = fa.ts_ns[rows]
        line = fa.line[rows]
        prev = self.mode_last if self.mode_last is not None else int(mode[0])
        mm = np.concatenate(([prev], mode))
        ch = np.flatnonzero(np.diff(mm) != 0)
        for j in ch[: max(0, 1000 - len(self.mode_changes))].tolist():
            a, b = int(mm[j]), int(mm[j + 1])
            self.mode_changes.append({"t_s": int(t[j]), "line": int(line[j]),
                                      "from": self.mode_names.get(a, a), "to": self.mode_names.get(b, b)})
        self.mode_last = int(mode[-1])
        prevf = self.fault_last if self.fault_last is not None else 0
        ff = np.concatenate(([prevf], faults))
        ch = np.flatnonzero(np.diff(ff) != 0)
        for j in ch[: max(0, 1000 - len(self.fault_changes))].tolist():
            a, b = int(ff[j]), int(ff[j + 1])
            self.fault_changes.append({"t_s": int(t[j]), "line": int(line[j]), "from": a, "to": b,
                                       "set": self._bits(b & ~a), "cleared": self._bits(a & ~b)})
        self.fault_last = int(faults[-1])
        anyf = faults != 0
        if anyf.any():
            for bit in range(16):
                on = np.flatnonzero(faults & (1 << bit))
                if on.size:
                    first, cnt = self.fault_first.get(bit, (int(t[on[0]]), 0))
                    self.fault_first[bit] = (first, cnt + on.size)

    def _bits(self, v: int) -> list[str]:
        return [self.fault_names.get(b, f"bit{b}") for b in range(16) if v >> b & 1]

    def _latency(self, fa, cmd_rows, rows_ok) -> None:
        line = fa.line
        ts = fa.ts_ns
        cl = line[cmd_rows]
        ct = ts[cmd_rows]
        for src in LATENCY_SOURCES:
            r = rows_ok.get(src)
            sl = line[r] if r is not None and r.size else np.zeros(0, np.int64)
            st = ts[r] if r is not None and r.size else np.zeros(0, np.int64)
            carry = self.lat_carry.get(src)
            if carry is not None:
                sl = np.concatenate(([carry[0]], sl))
                st = np.concatenate(([carry[1]], st))
            if sl.size:
                self.lat_carry[src] = (int(sl[-1]), int(st[-1]))
                j = np.searchsorted(sl, cl) - 1
                ok = j >= 0
                if ok.any():
                    self.lat[src].add((ct[ok] - st[j[ok]]) / 1e6)
        # Sync through SyncEcho
        if "Sync" not in self.have:
            return
        md = self.dec.messages["BrakeCmd"]
        if "SyncEcho" not in {s.name for s in md.signals}:
            return
        echo = md.decode_data(fa.data[cmd_rows], {"SyncEcho"})["SyncEcho"].astype(np.int64)
        echo_mask = (1 << next(s.length for s in md.signals if s.name == "SyncEcho")) - 1
        r = rows_ok.get("Sync")
        sl = [c[0] for c in self.sync_carry]
        stt = [c[1] for c in self.sync_carry]
        sc = [c[2] for c in self.sync_carry]
        if r is not None and r.size:
            cnt = self.dec.messages["Sync"].decode_data(fa.data[r], {"SyncCounter"})["SyncCounter"].astype(np.int64)
            sl = np.concatenate((np.array(sl, np.int64), line[r]))
            stt = np.concatenate((np.array(stt, np.int64), ts[r]))
            sc = np.concatenate((np.array(sc, np.int64), cnt))
        else:
            sl, stt, sc = np.array(sl, np.int64), np.array(stt, np.int64), np.array(sc, np.int64)
        if sl.size:
            self.sync_carry = list(zip(sl[-8:].tolist(), stt[-8:].tolist(), sc[-8:].tolist()))
        lat = np.full(cl.size, np.nan)
        j = np.searchsorted(sl, cl) - 1
        for back in range(4):
            jj = j - back
            cand = (jj >= 0) & np.isnan(lat)
            if not cand.any():
                break
            m = cand.copy()
            m[cand] = (sc[jj[cand]] & echo_mask) == echo[cand]   # SyncEcho carries SyncCounter's low bits
            lat[m] = (ct[m] - stt[jj[m]]) / 1e6
        self.sync_unmatched += int(np.isnan(lat).sum())
        self.lat["Sync"].add(lat[~np.isnan(lat)])

    # -- report ---------------------------------------------------------------------------------------
    def _rel(self, t):
        if t is None or self.t_min is None:
            return None
        return round((int(t) - self.t_min) / 1e9, 6)

    def report(self) -> dict:
        rel = self._rel
        dur = (self.t_max - self.t_min) / 1e9 if self.t_min is not None else 0.0
        msgs = {}
        by_msg_e2e = {}
        tot = {"crc": 0, "counter_repeated": 0, "counter_jumps": 0, "counter_lost": 0}
        for name, st in self.stats.items():
            if st.count == 0:
                continue
            p = st.periods.values()
            ref = st.cycle or 0.0
            mean = ref + st.sum_dev / st.n_periods if st.n_periods else None
            var = (st.sum_dev2 / st.n_periods - (st.sum_dev / st.n_periods) ** 2) if st.n_periods else None
            d = {"id": f"0x{st.frame_id:03X}", "count": st.count,
                 "cycle_ms": _f(st.cycle * 1e3 if st.cycle else None, 3),
                 "mean_period_ms": _f(mean * 1e3 if mean is not None else None, 4),
                 "period_std_ms": _f(math.sqrt(max(var, 0.0)) * 1e3 if var is not None else None, 4),
                 "period_p99_ms": _f(np.percentile(p, 99) * 1e3 if p.size else None, 4),
                 "jitter_p99_ms": _f(np.percentile(np.abs(p - p.mean()), 99) * 1e3 if p.size else None, 4),
                 "min_period_ms": _f(st.min_period * 1e3 if st.n_periods else None, 4),
                 "max_gap_ms": _f(st.max_gap * 1e3 if st.n_periods else None, 4),
                 "max_gap_at_s": rel(st.max_gap_at),
                 "missing": st.missing, "dlc_errors": st.dlc_errors}
            if st.protected:
                e = {"crc_errors": st.crc_errors, "counter_repeated": st.counter_repeated,
                     "counter_jumps": st.counter_jumps, "counter_lost": st.counter_lost}
                d.update(e)
                by_msg_e2e[name] = e
                tot["crc"] += st.crc_errors
                tot["counter_repeated"] += st.counter_repeated
                tot["counter_jumps"] += st.counter_jumps
                tot["counter_lost"] += st.counter_lost
            msgs[name] = d
        ev = sorted(self.e2e_events, key=lambda e: e["line"])[:MAX_EVENTS]
        for e in ev:
            e["t_s"] = rel(e["t_s"])
        dlc_ev = [dict(e, t_s=rel(e["t_s"])) for e in self.dlc_events]
        bl = {"bitrate": self.bitrate, "nominal_bits": self.bits_nominal, "worst_case_bits": self.bits_worst}
        span = dur if dur > 0 else None
        bl["mean_nominal_pct"] = _f(100 * self.bits_nominal / (self.bitrate * span), 3) if span else None
        bl["mean_worst_case_pct"] = _f(100 * self.bits_worst / (self.bitrate * span), 3) if span else None
        full = self.sec_bits_nom[:-1] if self.sec_bits_nom.size > 1 else self.sec_bits_nom
        fullw = self.sec_bits_worst[:-1] if self.sec_bits_worst.size > 1 else self.sec_bits_worst
        bl["peak_1s_nominal_pct"] = _f(100 * full.max() / self.bitrate, 3) if full.size else None
        bl["peak_1s_worst_case_pct"] = _f(100 * fullw.max() / self.bitrate, 3) if fullw.size else None
        bl["frames_per_s"] = _f((self.frames - self.err_count) / span, 2) if span else None
        t_last = self.t_max
        ri_int = {}
        for thr, tr in self.ri_trackers.items():
            lst = []
            for d in tr.intervals(t_last):
                mx, mn = d["ri"]
                lst.append({"start_s": rel(d["start"]), "end_s": rel(d["end"]),
                            "duration_s": _f((d["end"] - d["start"]) / 1e9),
                            "peak": _f(mx if abs(mx) >= abs(mn) else mn, 4), "open": bool(d.get("open", False))})
            ri_int[f"{thr:.1f}"] = lst
        inter = []
        for d in self.brake_tracker.intervals(t_last):
            pl, pr = d["pl"][0], d["pr"][0]
            side = "both" if pl > BRAKE_ACTIVE_BAR and pr > BRAKE_ACTIVE_BAR else ("left" if pl > BRAKE_ACTIVE_BAR else "right")
            inter.append({"start_s": rel(d["start"]), "end_s": rel(d["end"]),
                          "duration_s": _f((d["end"] - d["start"]) / 1e9), "side": side,
                          "peak_demand_left_bar": _f(pl, 3), "peak_demand_right_bar": _f(pr, 3),
                          "peak_measured_left_bar": _f(d.get("ml"), 3), "peak_measured_right_bar": _f(d.get("mr"), 3),
                          "open": bool(d.get("open", False))})
        lifts = []
        for wheel, tr in self.lift_trackers.items():
            for d in tr.intervals(t_last):
                lifts.append({"wheel": wheel, "start_s": rel(d["start"]), "end_s": rel(d["end"]),
                              "duration_s": _f((d["end"] - d["start"]) / 1e9), "open": bool(d.get("open", False))})
        lifts.sort(key=lambda d: d["start_s"])
        lat = {}
        for src, smp in self.lat.items():
            v = smp.values()
            if v.size:
                lat[src] = {"count": int(v.size), "mean_ms": _f(v.mean(), 4), "p50_ms": _f(np.percentile(v, 50), 4),
                            "p99_ms": _f(np.percentile(v, 99), 4), "max_ms": _f(v.max(), 4)}
        if "Sync" in lat or self.sync_unmatched:
            lat.setdefault("Sync", {"count": 0})["unmatched"] = self.sync_unmatched
        out = {
            "frames": self.frames, "lines": self.lines,
            "start_time_s": _f(self.t_min / 1e9 if self.t_min is not None else None, 6),
            "duration_s": _f(dur, 6),
            "messages": msgs,
            "e2e_errors": dict(tot, by_message=by_msg_e2e, first=ev),
            "dlc_errors": {"count": sum(st.dlc_errors for st in self.stats.values()),
                           "by_message": {n: st.dlc_errors for n, st in self.stats.items() if st.dlc_errors},
                           "first": dlc_ev},
            "unknown_ids": {"count": sum(self.unknown.values()), "by_id": dict(sorted(self.unknown.items()))},
            "remote_frames": self.remote, "fd_frames": self.fd,
            "unparsed_lines": {"count": self.n_unparsed, "first": [u.as_dict() for u in self.unparsed]},
            "error_frames": {"count": self.err_count, "classes": dict(sorted(self.err_classes.items())),
                             "first": [dict(e, t_s=rel(e["t_s"])) for e in self.err_first]},
            "bus_load": bl,
            "ri_peak_abs": _f(self.ri_peak[0], 4) if self.ri_peak else None,
            "ri_peak_at_s": rel(self.ri_peak[2]) if self.ri_peak else None,
            "ri_true_peak_abs": _f(self.ri_true_peak[0], 4) if self.ri_true_peak else None,
            "ri_offline": self.reestimate.summary(self) if self.reestimate is not None else
            {"available": False, "reason": "not requested"},
            "ri_intervals": ri_int,
            "interventions": inter,
            "lift_intervals": lifts,
            "rolled_over_at_s": rel(self.rolled_over_at),
            "mode_changes": [dict(m, t_s=rel(m["t_s"])) for m in self.mode_changes],
            "faults": {"ever_set": {self.fault_names.get(b, f"bit{b}"): {"bit": b, "first_s": rel(f), "frames": c}
                                    for b, (f, c) in sorted(self.fault_first.items())},
                       "changes": [dict(c, t_s=rel(c["t_s"])) for c in self.fault_changes]},
            "latency": lat,
            "truncated": {"interventions": self.brake_tracker.count > MAX_INTERVALS,
                          "ri_intervals": any(t.count > MAX_INTERVALS for t in self.ri_trackers.values())},
        }
        return out


# ---------------------------------------------------------------------------------------------
# figures

def write_figures(an: LogAnalyzer, out_dir: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    t0 = an.t_min or 0
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    for ser, label, kw in ((an.ri_series, "RI control (RcuStatus)", {"color": "C3", "lw": 1.0}),
                           (an.ri_true_series, "RI true (PlantTruthA)", {"color": "C0", "lw": 1.0, "alpha": 0.7})):
        v = ser.values()
        if v.size:
            ax1.plot((v[:, 0] - t0) / 1e9, v[:, 1], label=label, **kw)
    off = an.reestimate.series() if an.reestimate is not None else None
    if off is not None and len(off[0]):
        ax1.plot((np.asarray(off[0]) - t0) / 1e9, off[1], color="C2", lw=0.8, ls="--", label="RI offline (firmware replay)")
    for thr in RI_THRESHOLDS:
        for sgn in (1, -1):
            ax1.axhline(sgn * thr, color="k", lw=0.5, ls=":")
    for wheel, tr in an.lift_trackers.items():
        for d in tr.intervals(an.t_max):
            ax1.axvspan((d["start"] - t0) / 1e9, (d["end"] - t0) / 1e9, color="red", alpha=0.12, lw=0)
    ax1.set_ylabel("rollover index [-]")
    ax1.legend(loc="upper right", fontsize=8)
    ax1.grid(alpha=0.3)
    v = an.brake_series.values()
    if v.size:
        ax2.plot((v[:, 0] - t0) / 1e9, v[:, 1], color="C0", lw=1.0, label="demand left")
        ax2.plot((v[:, 0] - t0) / 1e9, v[:, 2], color="C1", lw=1.0, label="demand right")
    v = an.meas_series.values()
    if v.size:
        ax2.plot((v[:, 0] - t0) / 1e9, v[:, 1], color="C0", lw=0.8, ls="--", label="measured left")
        ax2.plot((v[:, 0] - t0) / 1e9, v[:, 2], color="C1", lw=0.8, ls="--", label="measured right")
    ax2.set_ylabel("brake pressure [bar]")
    ax2.set_xlabel("time from first frame [s]")
    ax2.legend(loc="upper right", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.97, bottom=0.08, hspace=0.08)
    p = out_dir / "ri_brakes.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(str(p))

    seen = [st for st in an.stats.values() if st.periods.size]
    if seen:
        cols = 3
        rows = (len(seen) + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(12, 2.6 * rows), squeeze=False)
        for ax, st in zip(axes.ravel(), seen):
            pv = st.periods.values() * 1e3
            cnt, edges = np.histogram(pv, bins=80)
            ax.stairs(np.maximum(cnt, 0.8), edges, fill=True, color="C0", baseline=0.8)
            ax.set_yscale("log")
            ax.set_title(f"{st.name} (0x{st.frame_id:03X})", fontsize=9)
            ax.set_xlabel("period [ms]", fontsize=8)
            if st.cycle:
                ax.axvline(st.cycle * 1e3, color="k", lw=0.6, ls=":")
        for ax in axes.ravel()[len(seen):]:
            ax.axis("off")
        fig.subplots_adjust(left=0.05, right=0.98, top=0.95, bottom=0.06, hspace=0.75, wspace=0.25)
        p = out_dir / "periods.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(str(p))
    return paths


# ---------------------------------------------------------------------------------------------
# API and CLI

def load_db(dbc: str | os.PathLike | None):
    """The contract to analyse with: trike.dbc, or any DBC given (loaded leniently)."""
    from dbc.codec import default_contract, load_foreign_contract
    return default_contract() if dbc is None else load_foreign_contract(dbc)


def analyze_log(path: str | os.PathLike, dbc: str | os.PathLike | None = None, bitrate: int | None = None,
                out_dir: str | os.PathLike | None = None, reestimate: bool = False,
                calibration=None, fmt: str | None = None, chunk_bytes: int | None = None, key=None) -> dict:
    """Analyse one log; returns the report dict (the ``--json`` object).

    ``reestimate`` runs the firmware on the sensor frames to recompute RI offline
    (needs :mod:`firmware_py`); ``out_dir`` writes the figures there; ``key`` (a
    :class:`dbc.secoc.Key`) verifies every BrakeCmd (``auth_errors``)."""
    from tools.logs.secoc_check import NOT_CHECKED, AuthCheck
    db = load_db(dbc)
    re_obj = None
    if reestimate:
        from tools.logs.replay import OfflineReestimator
        re_obj = OfflineReestimator.create(calibration=calibration)
    an = LogAnalyzer(db, bitrate, re_obj)
    auth = AuthCheck.build(db, {"key": key})
    kw = {}
    if chunk_bytes:
        kw["chunk_bytes"] = chunk_bytes
    for ch in iter_log_chunks(path, fmt=fmt, **kw):
        an.feed(ch)
        if auth is not None:
            auth.feed_frames(ch.frames)
    rep = an.report()
    rep.update(auth.report() if auth is not None else {"auth_errors": dict(NOT_CHECKED)})
    head = {"log": str(path),
            "format": "candump" if (fmt == "candump" or (fmt is None and is_candump_path(path)))
            else (fmt or Path(str(path).removesuffix(".gz")).suffix.lower()),
            "dbc": str(dbc) if dbc else "dbc/trike.dbc"}
    rep = {**head, **rep}
    if out_dir is not None:
        rep["figures"] = write_figures(an, Path(out_dir))
    else:
        rep["figures"] = []
    return rep


def format_report(rep: dict) -> str:
    """The terminal table."""
    L = []
    L.append(f"{rep['log']}: {rep['frames']} frames over {rep['duration_s'] or 0:.3f} s ({rep['format']})")
    hdr = f"{'message':<13}{'id':>6}{'count':>9}{'cycle':>7}{'mean':>9}{'std':>8}{'p99':>8}{'max gap':>9}" \
          f"{'missing':>8}{'crc':>5}{'rep':>5}{'jump':>5}{'lost':>5}{'dlc':>5}"
    L.append(hdr)
    L.append("-" * len(hdr))

    def g(v, fmt="{:.3f}"):
        return "-" if v is None else fmt.format(v)

    for name, d in rep["messages"].items():
        L.append(f"{name:<13}{d['id']:>6}{d['count']:>9}{g(d['cycle_ms'], '{:.0f}'):>7}{g(d['mean_period_ms']):>9}"
                 f"{g(d['period_std_ms']):>8}{g(d['period_p99_ms']):>8}{g(d['max_gap_ms'], '{:.2f}'):>9}"
                 f"{d['missing']:>8}{g(d.get('crc_errors'), '{}'):>5}{g(d.get('counter_repeated'), '{}'):>5}"
                 f"{g(d.get('counter_jumps'), '{}'):>5}{g(d.get('counter_lost'), '{}'):>5}{d['dlc_errors']:>5}")
    L.append("(times in ms; crc/rep/jump/lost: E2E CRC errors, counter repeats, counter jumps, frames lost by counter)")
    e = rep["e2e_errors"]
    L.append(f"E2E errors: {e['crc']} CRC, {e['counter_repeated']} counter repeats, {e['counter_jumps']} counter jumps "
             f"({e['counter_lost']} frames lost)")
    for ev in e["first"][:5]:
        L.append(f"  line {ev['line']}: t={ev['t_s']:.6f} s {ev['message']} {ev['kind']}: {ev['detail']}")
    u = rep["unknown_ids"]
    L.append(f"unknown IDs: {u['count']} frames" + (": " + ", ".join(f"{k} x{v}" for k, v in list(u["by_id"].items())[:10]) if u["count"] else ""))
    ef = rep["error_frames"]
    L.append(f"error frames: {ef['count']}" + (" (" + ", ".join(f"{k} {v}" for k, v in ef["classes"].items()) + ")" if ef["count"] else ""))
    up = rep["unparsed_lines"]
    L.append(f"unparsed lines: {up['count']}")
    for x in up["first"][:5]:
        L.append(f"  line {x['line']}: {x['reason']}: {x['text'][:60]!r}")
    if rep["dlc_errors"]["count"]:
        L.append(f"DLC errors: {rep['dlc_errors']['count']} {rep['dlc_errors']['by_message']}")
    b = rep["bus_load"]
    L.append(f"bus load at {b['bitrate'] / 1000:g} kbit/s: mean {g(b['mean_nominal_pct'], '{:.1f}')} % nominal, "
             f"{g(b['mean_worst_case_pct'], '{:.1f}')} % worst-case stuffing; peak 1 s "
             f"{g(b['peak_1s_nominal_pct'], '{:.1f}')} / {g(b['peak_1s_worst_case_pct'], '{:.1f}')} %; "
             f"{g(b['frames_per_s'], '{:.0f}')} frames/s")
    L.append("rollover view:")
    L.append(f"  peak |RI| control {g(rep['ri_peak_abs'])} at {g(rep['ri_peak_at_s'])} s; true {g(rep['ri_true_peak_abs'])}")
    off = rep.get("ri_offline") or {}
    if off.get("available"):
        L.append(f"  offline RI (firmware replay): peak {g(off.get('peak_abs'))}, max |diff| vs log {g(off.get('max_abs_diff_vs_log'), '{:.4f}')}")
    for thr, lst in rep["ri_intervals"].items():
        tot = sum(d["duration_s"] or 0 for d in lst)
        L.append(f"  |RI| > {thr}: {len(lst)} intervals, {tot:.2f} s")
    L.append(f"  brake interventions: {len(rep['interventions'])}")
    for d in rep["interventions"][:10]:
        L.append(f"    {d['start_s']:9.3f} s  {d['duration_s']:.3f} s  {d['side']:<5} peak demand "
                 f"L {d['peak_demand_left_bar']:.1f} / R {d['peak_demand_right_bar']:.1f} bar")
    L.append(f"  wheel lift: {len(rep['lift_intervals'])} intervals" +
             (f", rolled over at {rep['rolled_over_at_s']:.3f} s" if rep["rolled_over_at_s"] is not None else ""))
    for d in rep["lift_intervals"][:10]:
        L.append(f"    {d['wheel']:<5} {d['start_s']:9.3f} s  {d['duration_s']:.3f} s")
    L.append(f"  mode changes: " + ", ".join(f"{m['t_s']:.2f} s {m['from']}->{m['to']}" for m in rep["mode_changes"][:8]))
    ever = rep["faults"]["ever_set"]
    L.append("  faults ever set: " + (", ".join(f"{k} (from {v['first_s']:.2f} s)" for k, v in ever.items()) or "none"))
    for src, d in rep["latency"].items():
        if d.get("count"):
            L.append(f"  latency {src:<11} -> BrakeCmd: p50 {d['p50_ms']:.3f} ms, p99 {d['p99_ms']:.3f} ms, max {d['max_ms']:.3f} ms"
                     + (f" ({d['unmatched']} unmatched)" if d.get("unmatched") else ""))
    a = rep.get("auth_errors") or NOT_CHECKED_TEXT
    if a.get("checked"):
        L.append(f"SecOC: {a['verified']} BrakeCmd verified, {a['mac']} MAC failures, {a['freshness']} freshness "
                 f"failures, {a['no_sync']} before any SecOcSync; syncs {a['syncs']}")
        for ev in a["first"][:5]:
            L.append(f"  line {ev['line']}: t={ev['t_s']:.6f} s BrakeCmd {ev['reason']}")
    else:
        L.append(f"SecOC: {a.get('reason', 'not verified')}")
    for p in rep.get("figures", []):
        L.append(f"figure: {p}")
    return "\n".join(L)


NOT_CHECKED_TEXT = {"checked": False, "reason": "MACs were not verified"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = """examples:
  trike analyze run.log                          # table on the terminal
  trike analyze run.log --json > report.json     # one JSON object (keys: see tools/logs/analyze.py)
  trike analyze run.log.gz --out figs/           # + ri_brakes.png and periods.png in figs/
  trike analyze bench.asc --bitrate 250000       # any python-can format: .asc .blf .csv .trc .mf4
  trike analyze run.log --reestimate             # also recompute RI offline with the firmware
  trike analyze run.log --key secoc.key          # also verify every BrakeCmd (SecOC freshness and MAC)

Input: candump -L text (can-utils or python-can, 6/9-digit fractions, R/T suffixes, remote,
CAN FD and error frames; .gz too). Unparseable lines are counted and listed, never fatal."""
    parser.add_argument("log", type=Path, help="log file (.log/.candump/.txt[.gz] = candump -L; .asc .blf .csv .trc .mf4 via python-can)")
    parser.add_argument("--dbc", type=Path, default=None, help="DBC (default dbc/trike.dbc)")
    parser.add_argument("--bitrate", type=int, default=None, help="bit rate for the bus load (default: the DBC's Baudrate, else 500000)")
    parser.add_argument("--out", type=Path, default=None, help="directory for the figures")
    parser.add_argument("--format", dest="fmt", default=None, help="force the reader: candump, asc, blf, csv, trc, mf4")
    parser.add_argument("--reestimate", action="store_true", help="recompute RI offline by running the firmware on the sensor frames")
    parser.add_argument("--calibration", type=Path, default=None, help="RCU calibration for --reestimate")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--key", default=None, metavar="PATH",
                        help="SecOC key file: verify every BrakeCmd's freshness and MAC (auth_errors); "
                             "without it the MACs are not verified")


def run(args: argparse.Namespace) -> int:
    fmt = args.fmt
    if fmt and fmt != "candump" and not fmt.startswith("."):
        fmt = "." + fmt
    key = None
    if args.key:
        from dbc.secoc import Key
        key = Key.load(args.key)   # SecOcKeyError: one line, exit 2
    rep = analyze_log(args.log, dbc=args.dbc, bitrate=args.bitrate, out_dir=args.out,
                      reestimate=args.reestimate, calibration=args.calibration, fmt=fmt, key=key)
    if args.json:
        json.dump(rep, sys.stdout, allow_nan=False)
        print()
    else:
        print(format_report(rep))
    return 0
