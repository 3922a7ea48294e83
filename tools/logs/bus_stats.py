"""Bus-level accumulators of the log analysis: totals, error frames, unknown IDs, frame
formats, bus load, and per message its timing, DLC and E2E checks. Any DBC, any log.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dbc.batch import counters_batch
from dbc.e2e import counter_delta, frames_lost
from tools.logs.accumulator import MAX_EVENTS, Accumulator, FrameBatch, Timebase, rounded
from tools.logs.frames import FLAG_EXT, FLAG_FD, FLAG_RTR
from tools.logs.streaming import SAMPLE_CAP, Sample, percentile

DEFAULT_BITRATE = 500_000
MAX_UNPARSED = 100
ERROR_CLASSES = {0x001: "tx_timeout", 0x002: "lost_arbitration", 0x004: "controller",
                 0x008: "protocol_violation", 0x010: "transceiver", 0x020: "no_ack",
                 0x040: "bus_off", 0x080: "bus_error", 0x100: "restarted", 0x200: "error_counters"}


class LogTotals(Accumulator):
    """Frames, lines, time span, unparsed lines, remote and CAN FD frames."""

    def __init__(self) -> None:
        self.frames = self.lines = self.n_unparsed = self.remote = self.fd = 0
        self.unparsed: list = []
        self.t_min: int | None = None
        self.t_max: int | None = None

    def feed(self, batch: FrameBatch) -> None:
        ch, fa = batch.chunk, batch.frames
        self.lines += ch.lines
        self.n_unparsed += ch.n_unparsed
        self.unparsed.extend(ch.unparsed[:max(0, MAX_UNPARSED - len(self.unparsed))])
        if not len(fa):
            return
        self.frames += len(fa)
        lo, hi = int(fa.ts_ns.min()), int(fa.ts_ns.max())
        self.t_min = lo if self.t_min is None else min(self.t_min, lo)
        self.t_max = hi if self.t_max is None else max(self.t_max, hi)
        ok = ~batch.err
        self.remote += int(np.count_nonzero((fa.flags & FLAG_RTR != 0) & ok))
        self.fd += int(np.count_nonzero(fa.flags & FLAG_FD))

    def timebase(self) -> Timebase:
        return Timebase(self.t_min, self.t_max)

    def report(self, time: Timebase) -> dict:
        return {"frames": self.frames, "lines": self.lines,
                "start_time_s": rounded(self.t_min / 1e9 if self.t_min is not None else None, 6),
                "duration_s": rounded(time.duration, 6), "remote_frames": self.remote, "fd_frames": self.fd,
                "unparsed_lines": {"count": self.n_unparsed, "first": [u.as_dict() for u in self.unparsed]}}


class ErrorFrames(Accumulator):
    """Error frames by SocketCAN error class."""

    def __init__(self) -> None:
        self.count = 0
        self.classes: dict[str, int] = {}
        self.first: list[dict] = []

    def feed(self, batch: FrameBatch) -> None:
        if not batch.err.any():
            return
        fa = batch.frames
        idx = np.flatnonzero(batch.err)
        self.count += idx.size
        cls = fa.can_id[idx]
        for bit, name in ERROR_CLASSES.items():
            c = int(np.count_nonzero(cls & bit))
            if c:
                self.classes[name] = self.classes.get(name, 0) + c
        none = int(np.count_nonzero((cls & 0x3FF) == 0))
        if none:
            self.classes["unspecified"] = self.classes.get("unspecified", 0) + none
        for r in idx[: max(0, MAX_EVENTS - len(self.first))].tolist():
            self.first.append({"t_s": int(fa.ts_ns[r]), "line": int(fa.line[r]), "class_id": f"0x{int(fa.can_id[r]):08X}",
                               "data": bytes(fa.data[r, :int(fa.dlc[r])]).hex().upper()})

    def report(self, time: Timebase) -> dict:
        return {"error_frames": {"count": self.count, "classes": dict(sorted(self.classes.items())),
                                 "first": [dict(e, t_s=time.rel(e["t_s"])) for e in self.first]}}


class UnknownIds(Accumulator):
    """Data frames whose ID is not in the DBC, and frames at a DBC ID in the other frame
    format (classic vs CAN FD): those are not decoded as the message."""

    def __init__(self) -> None:
        self.unknown: dict[str, int] = {}
        self.format_errors: dict[str, int] = {}

    def feed(self, batch: FrameBatch) -> None:
        fa = batch.frames
        if not len(fa):
            return
        none = (batch.key < 0) & ~batch.err & ((fa.flags & FLAG_RTR) == 0)
        if not none.any():
            return
        alt = batch.decoder.format_mismatch(fa, batch.key)
        for md in batch.decoder.order:
            n = int(np.count_nonzero(alt & (fa.can_id == md.frame_id)))
            if n:
                self.format_errors[md.name] = self.format_errors.get(md.name, 0) + n
        unk = none & ~alt
        ext = ((fa.flags[unk] & FLAG_EXT) != 0).astype(np.int64)
        ids = fa.can_id[unk].astype(np.int64) | (ext << 40)
        u, c = np.unique(ids, return_counts=True)
        for i, k in zip(u.tolist(), c.tolist()):
            name = f"0x{i & 0x1FFFFFFF:08X}x" if i >> 40 else f"0x{i:03X}"
            self.unknown[name] = self.unknown.get(name, 0) + k

    def report(self, time: Timebase) -> dict:
        return {"unknown_ids": {"count": sum(self.unknown.values()), "by_id": dict(sorted(self.unknown.items()))},
                "frame_format_errors": {"count": sum(self.format_errors.values()), "by_message": self.format_errors}}


def frame_bits(dlc, extended, remote):
    """(nominal, worst-case stuffing) bits on the wire of frames (ints or numpy arrays), as
    can-utils ``canbusload`` counts them: 47 + 8·DLC (67 + 8·DLC for a 29-bit ID; a remote
    frame carries no data), plus (34 + 8·DLC − 1) // 4 (resp. 54 + …) stuff bits worst case."""
    dl = np.where(remote, 0, 8 * np.asarray(dlc, np.int64))
    nominal = np.where(extended, 67, 47) + dl
    return nominal, nominal + (np.where(extended, 54, 34) + dl - 1) // 4


# the same per (FLAG_EXT | FLAG_RTR) << 8 | DLC, for one table look-up per frame
_KIND = np.arange(1024)
_NOMINAL_BITS, _WORST_BITS = frame_bits(_KIND & 0xFF, (_KIND >> 8) & FLAG_EXT != 0, (_KIND >> 8) & FLAG_RTR != 0)


class BusLoad(Accumulator):
    """Bits on the wire as can-utils ``canbusload`` counts them (module docstring of
    :mod:`tools.logs.analyze`), mean and per whole second."""

    def __init__(self, bitrate: int) -> None:
        self.bitrate = bitrate
        self.nominal = self.worst = self.frames = 0
        self.t_first: int | None = None
        self.t_min: int | None = None
        self.t_max: int | None = None
        self.sec_nom = np.zeros(0, np.int64)
        self.sec_worst = np.zeros(0, np.int64)

    @classmethod
    def build(cls, contract, options: dict) -> "BusLoad":
        bitrate = options.get("bitrate")
        if bitrate is None:
            try:
                bitrate = int(contract.db.dbc.attributes["Baudrate"].value)
            except (AttributeError, KeyError, TypeError, ValueError):
                bitrate = DEFAULT_BITRATE
        return cls(bitrate)

    def feed(self, batch: FrameBatch) -> None:
        fa = batch.frames
        if not len(fa):
            return
        if self.t_first is None:
            self.t_first = int(fa.ts_ns[0])
        lo, hi = int(fa.ts_ns.min()), int(fa.ts_ns.max())
        self.t_min = lo if self.t_min is None else min(self.t_min, lo)
        self.t_max = hi if self.t_max is None else max(self.t_max, hi)
        if batch.err.any():
            ok = ~batch.err
            flags, dlc, ts = fa.flags[ok], fa.dlc[ok], fa.ts_ns[ok]
            if not flags.size:
                return
        else:
            flags, dlc, ts = fa.flags, fa.dlc, fa.ts_ns
        self.frames += int(flags.size)
        # bits per frame depend on (29-bit, remote, DLC) only: one table look-up per frame
        kind = dlc.astype(np.intp) | ((flags & (FLAG_EXT | FLAG_RTR)).astype(np.intp) << 8)
        nominal, worst = _NOMINAL_BITS[kind], _WORST_BITS[kind]
        self.nominal += int(nominal.sum())
        self.worst += int(worst.sum())
        sec = np.maximum((ts - self.t_first) // 1_000_000_000, 0)
        m = int(sec.max()) + 1
        if m > 10_000_000:      # absurd time span (bad timestamps): do not allocate
            return
        if self.sec_nom.size < m:
            self.sec_nom = np.pad(self.sec_nom, (0, m - self.sec_nom.size))
            self.sec_worst = np.pad(self.sec_worst, (0, m - self.sec_worst.size))
        self.sec_nom[:m] += np.bincount(sec, weights=nominal, minlength=m).astype(np.int64)
        self.sec_worst[:m] += np.bincount(sec, weights=worst, minlength=m).astype(np.int64)

    def report(self, time: Timebase) -> dict:
        span = (self.t_max - self.t_min) / 1e9 if self.t_min is not None and self.t_max > self.t_min else None
        full = self.sec_nom[:-1] if self.sec_nom.size > 1 else self.sec_nom
        fullw = self.sec_worst[:-1] if self.sec_worst.size > 1 else self.sec_worst
        pct = 100 / self.bitrate
        return {"bus_load": {
            "bitrate": self.bitrate, "nominal_bits": self.nominal, "worst_case_bits": self.worst,
            "mean_nominal_pct": rounded(pct * self.nominal / span, 3) if span else None,
            "mean_worst_case_pct": rounded(pct * self.worst / span, 3) if span else None,
            "peak_1s_nominal_pct": rounded(pct * full.max(), 3) if full.size else None,
            "peak_1s_worst_case_pct": rounded(pct * fullw.max(), 3) if fullw.size else None,
            "frames_per_s": rounded(self.frames / span, 2) if span else None}}


@dataclass
class MessageTiming:
    """Periods of one message (all its frames, any DLC), streamed."""

    cycle: float | None
    count: int = 0
    last_ts: int | None = None
    n_periods: int = 0
    sum_dev: float = 0.0       # sum of (period - cycle) in s
    sum_dev2: float = 0.0
    min_period: float = math.inf
    max_gap: float = 0.0
    max_gap_at: int | None = None
    missing: int = 0
    periods: Sample = field(default_factory=lambda: Sample(SAMPLE_CAP, np.float64))

    def feed(self, t: np.ndarray) -> None:
        self.count += t.size
        if self.last_ts is not None:
            t = np.concatenate(([self.last_ts], t))
        self.last_ts = int(t[-1])
        if t.size < 2:
            return
        p = np.diff(t) / 1e9
        self.n_periods += p.size
        dev = p - (self.cycle or 0.0)
        self.sum_dev += float(dev.sum())
        self.sum_dev2 += float((dev * dev).sum())
        self.min_period = min(self.min_period, float(p.min()))
        i = int(np.argmax(p))
        if p[i] > self.max_gap:
            self.max_gap, self.max_gap_at = float(p[i]), int(t[i])
        if self.cycle:
            big = p > 1.5 * self.cycle
            if big.any():
                self.missing += int((np.rint(p[big] / self.cycle) - 1).sum())
        self.periods.add(p)

    def report(self, time: Timebase) -> dict:
        p = self.periods.values()
        n = self.n_periods
        mean = (self.cycle or 0.0) + self.sum_dev / n if n else None
        var = self.sum_dev2 / n - (self.sum_dev / n) ** 2 if n else None
        ms = 1e3
        return {"count": self.count, "cycle_ms": rounded(self.cycle * ms if self.cycle else None, 3),
                "mean_period_ms": rounded(mean * ms if mean is not None else None, 4),
                "period_std_ms": rounded(math.sqrt(max(var, 0.0)) * ms if var is not None else None, 4),
                "period_p99_ms": rounded(percentile(p, 99) * ms if p.size else None, 4),
                "jitter_p99_ms": rounded(percentile(np.abs(p - p.mean()), 99) * ms if p.size else None, 4),
                "min_period_ms": rounded(self.min_period * ms if n else None, 4),
                "max_gap_ms": rounded(self.max_gap * ms if n else None, 4),
                "max_gap_at_s": time.rel(self.max_gap_at), "missing": self.missing}


@dataclass
class MessageE2E:
    """CRC and alive-counter checks of one protected message, streamed.

    The counter is followed over the accepted frames (:func:`dbc.e2e.frames_lost`): each
    rejected frame (wrong DLC or CRC) between two accepted ones used one counter value,
    so a corrupted frame is counted once, as a CRC (or DLC) error, not again as a jump."""

    crc_errors: int = 0
    counter_repeated: int = 0
    counter_jumps: int = 0
    counter_lost: int = 0
    last_counter: int | None = None
    rejected_since_good: int = 0

    def feed(self, name: str, batch: FrameBatch, events: list) -> None:
        fa = batch.frames
        rows, bad_crc, ok_rows = batch.rows[name], batch.crc_bad.get(name), batch.accepted[name]
        if bad_crc is not None and bad_crc.size:
            self.crc_errors += bad_crc.size
            for r in bad_crc[: max(0, MAX_EVENTS - len(events))].tolist():
                events.append({"t_s": int(fa.ts_ns[r]), "line": int(fa.line[r]), "message": name,
                               "kind": "crc", "detail": f"CRC 0x{int(fa.data[r, 0]):02X} does not match"})
        if ok_rows.size == 0:
            self.rejected_since_good += rows.size
            return
        if ok_rows.size == rows.size:              # none rejected in this chunk
            skipped, tail = np.zeros(ok_rows.size, np.int64), 0
        else:
            pos = np.searchsorted(rows, ok_rows)    # positions of accepted frames among the message's rows
            skipped = np.diff(pos, prepend=-1) - 1     # rejected frames before each accepted one
            tail = int(rows.size - 1 - pos[-1])
        skipped[0] += self.rejected_since_good
        self.rejected_since_good = tail
        c = counters_batch(batch.accepted_data(name))
        if self.last_counter is not None:
            cc, rr, sk = np.concatenate(([self.last_counter], c)), np.concatenate(([-1], ok_rows)), skipped
        else:
            cc, rr, sk = c, ok_rows, skipped[1:]
        self.last_counter = int(c[-1])
        if cc.size < 2:
            return
        d = counter_delta(cc[:-1], cc[1:])
        rep = d == 0
        lost = frames_lost(d, sk)
        jmp = ~rep & (lost > 0)
        self.counter_repeated += int(rep.sum())
        self.counter_jumps += int(jmp.sum())
        self.counter_lost += int(lost[jmp].sum())
        for j in np.flatnonzero(rep | jmp)[: max(0, MAX_EVENTS - len(events))].tolist():
            r = int(rr[j + 1])
            events.append({"t_s": int(fa.ts_ns[r]), "line": int(fa.line[r]), "message": name,
                           "kind": "counter_repeated" if d[j] == 0 else "counter_jump",
                           "detail": f"counter {int(cc[j])} -> {int(cc[j + 1])}"})

    def report(self) -> dict:
        return {"crc_errors": self.crc_errors, "counter_repeated": self.counter_repeated,
                "counter_jumps": self.counter_jumps, "counter_lost": self.counter_lost}


class MessageStats(Accumulator):
    """Per DBC message: timing, DLC errors and, for protected messages, the E2E checks."""

    def __init__(self, contract) -> None:
        self.specs = contract.by_name
        self.timing = {n: MessageTiming(s.cycle_time) for n, s in self.specs.items()}
        self.e2e = {n: MessageE2E() for n, s in self.specs.items() if s.protected}
        self.dlc_errors = dict.fromkeys(self.specs, 0)
        self.e2e_events: list[dict] = []
        self.dlc_events: list[dict] = []

    @classmethod
    def build(cls, contract, options: dict) -> "MessageStats":
        return cls(contract)

    def feed(self, batch: FrameBatch) -> None:
        fa = batch.frames
        for name, rows in batch.rows.items():
            self.timing[name].feed(fa.ts_ns[rows])
            good = batch.dlc_ok[name]
            if not good.all():
                bad = rows[~good]
                self.dlc_errors[name] += bad.size
                length = self.specs[name].length
                for r in bad[: max(0, MAX_EVENTS - len(self.dlc_events))].tolist():
                    self.dlc_events.append({"t_s": int(fa.ts_ns[r]), "line": int(fa.line[r]), "message": name,
                                            "detail": f"DLC {int(fa.dlc[r])}, expected {length}"})
            if name in self.e2e:
                self.e2e[name].feed(name, batch, self.e2e_events)

    def report(self, time: Timebase) -> dict:
        msgs, by_msg = {}, {}
        tot = {"crc": 0, "counter_repeated": 0, "counter_jumps": 0, "counter_lost": 0}
        for name, tm in self.timing.items():
            if tm.count == 0:
                continue
            d = {"id": f"0x{self.specs[name].frame_id:03X}", **tm.report(time), "dlc_errors": self.dlc_errors[name]}
            if name in self.e2e:
                e = self.e2e[name].report()
                d.update(e)
                by_msg[name] = e
                for k, src in (("crc", "crc_errors"), ("counter_repeated", "counter_repeated"),
                               ("counter_jumps", "counter_jumps"), ("counter_lost", "counter_lost")):
                    tot[k] += e[src]
            msgs[name] = d
        ev = [dict(e, t_s=time.rel(e["t_s"])) for e in sorted(self.e2e_events, key=lambda e: e["line"])[:MAX_EVENTS]]
        return {"messages": msgs, "e2e_errors": dict(tot, by_message=by_msg, first=ev),
                "dlc_errors": {"count": sum(self.dlc_errors.values()),
                               "by_message": {n: c for n, c in self.dlc_errors.items() if c},
                               "first": [dict(e, t_s=time.rel(e["t_s"])) for e in self.dlc_events]}}
