"""``trike replay LOG``: run the firmware on a log's sensor frames and diff its commands.

Like openpilot's process replay: the real :class:`firmware_py.rcu.Rcu` is fed the input
frames of a recorded log (``Sync``, ``Steering``, ``Imu``, ``WheelSpeeds``,
``BrakeStatus``: every frame with those IDs, corrupted ones included, in file order — what
the RCU's receive filter let through when the log was made), in simulated time, and the
``BrakeCmd`` / ``RcuStatus`` / ``RcuEstimate`` frames it sends are compared with the ones
in the log, frame by frame (k-th sent against k-th logged).

No thread and no wall clock are involved, so a replay is deterministic and runs as
fast as the controller computes.

Bus (``--bus``):
- ``virtual`` (default): every logged frame except the RCU's own goes out on a python-can
  ``virtual`` bus with a unique channel, and the Rcu reads it through the same receive
  filters as in ``trike sim`` (:func:`dbc.bus.open_bus` with the RCU's input IDs), so the
  replay sees the bus exactly as the recorded run did.
- ``direct``: only the input frames, queued on an in-process :class:`ReplayBus`.

Clock (``--clock``):
- ``sync`` (default, for lock-step logs from ``trike sim`` / ``trike hil --clock lockstep``):
  the frames are queued in log order and each ``Sync`` runs one cycle at its SimTime
  (:meth:`Rcu.service_sync`), exactly as the closed-loop runner does.
- ``log`` (free-running logs): one :meth:`Rcu.cycle` at the log time of each logged
  ``BrakeCmd``, with the input frames logged before it.

Compared: every signal of the three output messages except the E2E ``CRC``/``Counter``, the
SecOC ``FreshnessValue``/``Authenticator`` of ``BrakeCmd``, and
``RcuStatus.DeadlineMisses`` (wall-clock dependent; ``--compare-all`` includes them).
``--tolerance`` is an absolute tolerance in physical units: ``0`` (default) means
bit-exact; ``--tolerance RiControl=0.002`` or ``--tolerance RcuStatus.RiControl=0.002`` sets
one signal. The exit status is 0 when everything is within tolerance and the frame counts
agree, 1 otherwise.

JSON keys (``--json``): ``log``, ``law``, ``calibration``, ``rate_hz``, ``clock``, ``bus``,
``inputs_fed``, ``cycles``, ``frames`` (``{message: {log, replay, compared}}``),
``signals`` (``{"Msg.Signal": {max_abs_dev, n_diff, tolerance, first_diff:
{index, t_s, line, log, replay} | null}}``), ``first_difference`` (the earliest over all
signals, or null), ``identical_payloads`` (every compared frame byte-identical),
``passed``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections import deque
from pathlib import Path

import can
import numpy as np

from dbc.batch import BatchDecoder
from dbc.codec import RCU_NODE, default_contract
from firmware_py.control_laws import LAW_NAMES
from tools.logs.logio import FLAG_ERR, FLAG_EXT, FLAG_FD, FLAG_RTR, FrameArrays, iter_log_chunks

INPUTS = default_contract().consumed_by(RCU_NODE)
OUTPUTS = default_contract().sent_by(RCU_NODE)
# derived, not decided: E2E CRC/Counter, SecOC freshness/MAC (they differ wherever a payload does;
# identical_payloads still compares every byte) and the wall-clock DeadlineMisses
IGNORED = ("CRC", "Counter", "FreshnessValue", "Authenticator", "RcuStatus.DeadlineMisses")
MIN_COMPARED_CYCLES = 10        # a gate that compared fewer cycles has not tested anything
MAX_UNPARSED_FRACTION = 0.001   # of the log's lines; more means the wrong format or a damaged file
_channels = __import__("itertools").count()


class ReplayBus(can.BusABC):
    """In-process bus for one node: frames queued by the replay, frames sent collected."""

    def __init__(self) -> None:
        super().__init__(channel="replay")
        self.rx: deque[can.Message] = deque()
        self.tx: list[can.Message] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:  # type: ignore[override]
        return self.rx.popleft() if self.rx else None

    def _recv_internal(self, timeout):  # pragma: no cover - recv is overridden
        return (self.rx.popleft() if self.rx else None), True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.tx.append(msg)

    def shutdown(self) -> None:
        super().shutdown()


def _detect(frames: FrameArrays, dec: BatchDecoder) -> tuple[str | None, float | None]:
    """Law (from RcuStatus.ControlLaw) and control rate (from the Sync period) of a log."""
    law = None
    rows = dec.split(frames)
    r = rows.get("RcuStatus")
    if r is not None and r.size:
        md = dec.messages["RcuStatus"]
        if "ControlLaw" in {s.name for s in md.signals}:
            code = int(md.decode_data(frames.data[r[:1]], {"ControlLaw"})["ControlLaw"][0])
            choices = dec.db.get_message_by_name("RcuStatus").get_signal_by_name("ControlLaw").choices or {}
            name = choices.get(code)
            law = str(name).lower() if name is not None else None
    rate, source = None, None
    r = rows.get("Sync")
    if r is not None and r.size > 2:
        # the log's own simulated time first: wall-clock stamps of an emulated or loaded
        # machine say nothing about the control period
        sim = dec.messages["Sync"].decode_data(frames.data[r], {"SimTime"})["SimTime"].astype(np.float64)
        p = float(np.median(np.diff(sim)))
        source = "Sync.SimTime"
        if not p > 0:
            p = float(np.median(np.diff(frames.ts_ns[r]))) / 1e9
            source = "log timestamps"
        if p > 0:
            rate = round(1.0 / p, 6)
    return law, rate, source


class ReplayEngine:
    """The firmware on a :class:`ReplayBus`; :meth:`feed` takes FrameArrays in log order."""

    def __init__(self, calibration=None, law: str = "paper", rate_hz: float = 100.0,
                 clock: str = "sync", contract=None, bus: str = "virtual", key=None) -> None:
        from dbc.codec import load_contract
        from firmware_py.calibration import load_calibration
        from firmware_py.rcu import Rcu

        if clock not in ("sync", "log"):
            raise ValueError(f"--clock {clock!r}: choose sync or log")
        if bus not in ("virtual", "direct"):
            raise ValueError(f"--bus {bus!r}: choose virtual or direct")
        if calibration is None or isinstance(calibration, (str, os.PathLike)):
            calibration = load_calibration(calibration)
        self.calibration = calibration
        self.contract = contract or load_contract()
        self.bus_kind = bus
        self.output_ids = {self.contract[n].frame_id for n in OUTPUTS}
        if bus == "virtual":
            from dbc.bus import open_bus
            channel = f"trike-replay-{os.getpid()}-{next(_channels)}"
            kw = dict(interface="virtual", channel=channel, preserve_timestamps=True, receive_own_messages=False)
            self.feeder = can.Bus(**kw)
            self.bus = open_bus(consumed_ids=self.contract.ids(INPUTS), **kw)
        else:
            self.feeder = None
            self.bus = ReplayBus()
        self.rcu = Rcu(self.bus, calibration, law=law, rate_hz=rate_hz, contract=self.contract, key=key)
        self.law = law
        self.rate_hz = rate_hz
        self.clock = clock
        self.input_ids = {self.contract[n].frame_id for n in INPUTS}
        self.sync_id = self.contract["Sync"].frame_id
        self.cmd_id = self.contract["BrakeCmd"].frame_id
        self.inputs_fed = 0
        self.cycles = 0
        self.status_id = self.contract["RcuStatus"].frame_id
        self._misses = (0, 0)          # (last logged DeadlineMisses mod 4096, unwrapped total)
        self._held: list[tuple[can.Message, int | None]] = []   # --clock log: inputs not yet seen
        self._t0_ns: int | None = None                            # --clock log: first BrakeCmd's log time

    def close(self) -> None:
        self.bus.shutdown()
        if self.feeder is not None:
            self.feeder.shutdown()

    def _hold(self, msg: can.Message) -> None:
        """``--clock log``: a logged input waits until a cycle is known to have seen it."""
        sync = None
        if msg.arbitration_id == self.sync_id and not msg.is_extended_id and msg.dlc == 8:
            sync = int(self.contract["Sync"].cantools_message.decode(bytes(msg.data))["SyncCounter"])
        self._held.append((msg, sync))

    def _release_seen(self, echo: int) -> None:
        """Deliver the held inputs the cycle whose BrakeCmd echoes Sync ``echo`` had seen.

        A free-running RCU drains its inputs when a cycle starts; a burst that arrived
        while it computed is logged before the BrakeCmd but was used a cycle later. The
        BrakeCmd's SyncEcho says which Sync the cycle had seen: everything up to that Sync
        is delivered, the rest held. Without any held Sync there is nothing to go by: all
        is delivered (a mid-burst drain stays beyond what the log can tell)."""
        held = self._held
        syncs = [k for k, (_, c) in enumerate(held) if c is not None]
        mask = (1 << self.contract["BrakeCmd"].cantools_message.get_signal_by_name("SyncEcho").length) - 1
        match = [k for k in syncs if held[k][1] & mask == echo]   # SyncEcho carries SyncCounter's low bits
        n = match[-1] + 1 if match else (0 if syncs else len(held))
        deliver = self.feeder.send if self.feeder is not None else self.bus.rx.append
        for msg, _ in held[:n]:
            deliver(msg)
        del held[:n]

    def _log_cycle(self, fa: FrameArrays, i: int, status_rows: np.ndarray) -> None:
        """``--clock log``: one cycle at the log time of the BrakeCmd at row ``i``, with the
        inputs it had seen (:meth:`_release_seen`), after reporting the deadline misses
        that cycle's logged RcuStatus shows (the machine's, not the firmware's: a replay
        cannot make them up)."""
        if fa.dlc[i] == 8:
            cmd = self.contract["BrakeCmd"].cantools_message.decode(fa.data[i, :8].tobytes(), decode_choices=False)
            self._release_seen(int(cmd["SyncEcho"]))
        j = int(np.searchsorted(status_rows, i))
        if j < status_rows.size:
            msg = self.contract["RcuStatus"].cantools_message
            dm = int(msg.decode(fa.data[status_rows[j], :8].tobytes(), decode_choices=False)["DeadlineMisses"])
            last, total = self._misses
            self._misses = (dm, total + (dm - last) % 4096)
            self.rcu.report_deadline_misses(self._misses[1])
        self.rcu.cycle(self._cycle_time(int(fa.ts_ns[i])))
        self.cycles += 1

    def _cycle_time(self, ts_ns: int) -> float:
        """The cycle's time on the RCU's own grid: its fixed-rate scheduler runs cycle n
        at t0 + n T, and the BrakeCmd is logged a compute time (plus bus latency) later;
        rounding to the grid recovers n T exactly as long as that lag stays under T/2."""
        if self._t0_ns is None:
            self._t0_ns = ts_ns
        period = 1.0 / self.rate_hz
        return round((ts_ns - self._t0_ns) / 1e9 / period) * period

    def _status_rows(self, fa: FrameArrays, std: np.ndarray) -> np.ndarray:
        if self.clock != "log":
            return np.zeros(0, np.int64)
        return np.flatnonzero(std & (fa.can_id == self.status_id) & (fa.dlc == 8))

    def _feed_virtual(self, fa: FrameArrays) -> list[can.Message]:
        """Every logged frame but the RCU's own, sent on a virtual bus that the Rcu
        reads through the same receive filters as in ``trike sim``."""
        out: list[can.Message] = []
        std = (fa.flags & (FLAG_EXT | FLAG_ERR | FLAG_RTR)) == 0
        own = std & np.isin(fa.can_id, np.array(sorted(self.output_ids), np.uint32))
        send = self.feeder.send
        recv = self.feeder.recv
        log_clock = self.clock == "log"
        status_rows = self._status_rows(fa, std)
        for i in range(len(fa)):
            f = int(fa.can_id[i])
            if own[i]:
                if log_clock and f == self.cmd_id:
                    self._log_cycle(fa, i, status_rows)
                    while (m := recv(timeout=0)) is not None:
                        out.append(m)
                continue
            if log_clock:
                self._hold(fa.message(i))
            else:
                send(fa.message(i))
            if std[i] and f in self.input_ids:
                self.inputs_fed += 1
            if not log_clock and std[i] and f == self.sync_id:
                self.cycles += self.rcu.service_sync()
                while (m := recv(timeout=0)) is not None:
                    out.append(m)
        return out

    def feed(self, fa: FrameArrays) -> list[can.Message]:
        """Queue the input frames of ``fa``; run the cycles; return the frames sent."""
        if self.feeder is not None:
            return self._feed_virtual(fa)
        std = (fa.flags & (FLAG_EXT | FLAG_ERR | FLAG_RTR)) == 0
        ids = np.array(sorted(self.input_ids | ({self.cmd_id} if self.clock == "log" else set())), np.uint32)
        sel = np.flatnonzero(std & np.isin(fa.can_id, ids))
        rx = self.bus.rx
        cid = fa.can_id
        status_rows = self._status_rows(fa, std)
        for i in sel.tolist():
            f = int(cid[i])
            if f == self.cmd_id and self.clock == "log":
                if f not in self.input_ids:
                    self._log_cycle(fa, i, status_rows)
                    continue
            n = int(fa.dlc[i])
            msg = can.Message(timestamp=int(fa.ts_ns[i]) / 1e9, arbitration_id=f, is_extended_id=False,
                              dlc=n, data=fa.data[i, :min(n, 8)].tobytes())
            if self.clock == "log":
                self._hold(msg)
            else:
                rx.append(msg)
            self.inputs_fed += 1
            if f == self.sync_id and self.clock == "sync":
                self.cycles += self.rcu.service_sync()
        out = self.bus.tx
        self.bus.tx = []
        return out


class _Comparator:
    """Pairs the k-th sent frame of each output message with the k-th logged one."""

    def __init__(self, dec: BatchDecoder, tolerances: dict[str, float], default_tol: float,
                 ignored: tuple[str, ...]) -> None:
        self.dec = dec
        self.pending_log = {n: [] for n in OUTPUTS}     # list of (ts, line, data[m,8]) blocks
        self.pending_rep = {n: [] for n in OUTPUTS}     # list of data[m,8] blocks
        self.n_log = {n: 0 for n in OUTPUTS}
        self.n_rep = {n: 0 for n in OUTPUTS}
        self.n_cmp = {n: 0 for n in OUTPUTS}
        self.identical = True
        self.sig = {}
        for n in OUTPUTS:
            md = dec.messages[n]
            for s in md.signals:
                full = f"{n}.{s.name}"
                if s.name in ignored or full in ignored:
                    continue
                tol = tolerances.get(full, tolerances.get(s.name, default_tol))
                self.sig[full] = {"max_abs_dev": 0.0, "n_diff": 0, "tolerance": tol, "first_diff": None}
        self.t0: int | None = None

    def add_log(self, fa: FrameArrays) -> None:
        if self.t0 is None and len(fa):
            self.t0 = int(fa.ts_ns.min())
        rows = self.dec.split(fa)
        for n in OUTPUTS:
            r = rows[n]
            if r.size:
                self.pending_log[n].append((fa.ts_ns[r], fa.line[r], fa.data[r]))
                self.n_log[n] += r.size

    def add_replay(self, msgs: list[can.Message], contract) -> None:
        by = {contract[n].frame_id: n for n in OUTPUTS}
        buf = {n: [] for n in OUTPUTS}
        for m in msgs:
            n = by.get(m.arbitration_id)
            if n is not None:
                buf[n].append(bytes(m.data).ljust(8, b"\0"))
        for n, lst in buf.items():
            if lst:
                self.pending_rep[n].append(np.frombuffer(b"".join(lst), np.uint8).reshape(-1, 8))
                self.n_rep[n] += len(lst)

    def compare(self) -> None:
        for n in OUTPUTS:
            if not self.pending_log[n] or not self.pending_rep[n]:
                continue
            ts = np.concatenate([b[0] for b in self.pending_log[n]])
            ln = np.concatenate([b[1] for b in self.pending_log[n]])
            dl = np.concatenate([b[2] for b in self.pending_log[n]])
            dr = np.concatenate(self.pending_rep[n])
            k = min(dl.shape[0], dr.shape[0])
            a, b = dl[:k], dr[:k]
            if not np.array_equal(a, b):
                self.identical = False
            md = self.dec.messages[n]
            va, vb = md.decode_data(a), md.decode_data(b)
            base = self.n_cmp[n]
            for sname in va:
                key = f"{n}.{sname}"
                st = self.sig.get(key)
                if st is None:
                    continue
                x, y = va[sname].astype(np.float64), vb[sname].astype(np.float64)
                dev = np.abs(x - y)
                dev[np.isnan(x) & np.isnan(y)] = 0.0
                dev[np.isnan(dev)] = math.inf
                if dev.size:
                    st["max_abs_dev"] = max(st["max_abs_dev"], float(dev.max()))
                bad = np.flatnonzero(dev > st["tolerance"])
                if bad.size:
                    st["n_diff"] += int(bad.size)
                    if st["first_diff"] is None:
                        j = int(bad[0])
                        st["first_diff"] = {"index": base + j, "t_s": round((int(ts[j]) - (self.t0 or 0)) / 1e9, 6),
                                            "line": int(ln[j]), "log": float(x[j]), "replay": float(y[j])}
            self.n_cmp[n] += k
            self.pending_log[n] = [(ts[k:], ln[k:], dl[k:])] if dl.shape[0] > k else []
            self.pending_rep[n] = [dr[k:]] if dr.shape[0] > k else []


def replay_log(path: str | os.PathLike, calibration=None, law: str | None = None, rate_hz: float | None = None,
               clock: str = "sync", tolerances: dict[str, float] | None = None, default_tolerance: float = 0.0,
               compare_all: bool = False, dbc=None, bus: str = "virtual",
               min_cycles: int = MIN_COMPARED_CYCLES, max_unparsed: float = MAX_UNPARSED_FRACTION,
               key=None) -> dict:
    """Replay ``path`` through the firmware and compare; returns the report dict. ``key``
    is the SecOC key the log was made with (default ``$TRIKE_SECOC_KEY``).

    ``passed`` is True only when there was something to compare and nothing differed:
    ``reasons`` lists every cause of a failure (no frames, no inputs, no RCU outputs,
    fewer than ``min_cycles`` compared cycles, more than ``max_unparsed`` of the lines
    unparsed, frame counts that differ, signals beyond tolerance).
    """
    from dbc.codec import load_contract

    from dbc.secoc import resolve_key

    contract = load_contract(dbc)
    key = key if key is not None else resolve_key(None)   # $TRIKE_SECOC_KEY
    dec = BatchDecoder(contract)
    seen = {"frames": 0, "fd": 0, "unparsed": 0, "lines": 0}

    def classic(ch) -> FrameArrays:
        """The chunk's classic CAN frames (the contract has no CAN FD frame); counts kept."""
        seen["unparsed"] += ch.n_unparsed
        seen["lines"] += ch.lines
        fa = ch.frames
        fd = (fa.flags & FLAG_FD) != 0
        if fd.any():
            seen["fd"] += int(fd.sum())
            fa = fa.take(np.flatnonzero(~fd))
        seen["frames"] += len(fa)
        return fa

    chunks = iter_log_chunks(path)
    first = next(chunks, None)
    first_fa = classic(first) if first is not None else None
    det_law, det_rate, rate_source = _detect(first_fa, dec) if first_fa is not None else (None, None, None)
    law = law or det_law or "paper"
    rate = rate_hz or det_rate or 100.0
    rate_source = "--rate" if rate_hz else (rate_source or "default (no Sync period in the log)")
    eng = ReplayEngine(calibration, law=law, rate_hz=rate, clock=clock, contract=contract, bus=bus, key=key)
    cmp = _Comparator(dec, tolerances or {}, default_tolerance, () if compare_all else IGNORED)
    unknown = sorted(k for k in (tolerances or {}) if k not in cmp.sig and not any(
        s.endswith("." + k) for s in cmp.sig))
    if unknown:
        eng.close()
        raise ValueError(f"--tolerance: unknown signal(s) {', '.join(unknown)}; compared: {', '.join(cmp.sig)}")

    def step(fa: FrameArrays) -> None:
        cmp.add_log(fa)
        cmp.add_replay(eng.feed(fa), contract)
        cmp.compare()

    try:
        if first_fa is not None:
            step(first_fa)
            for ch in chunks:
                step(classic(ch))
    finally:
        eng.close()
    run = {"log": str(path), "law": law,
           "calibration": str(getattr(eng.calibration, "source", "") or calibration),
           "rate_hz": rate, "rate_source": rate_source, "clock": clock, "bus": bus}
    return _report(run, eng, seen, cmp, min_cycles, max_unparsed)


def _verdict_reasons(seen: dict, eng: "ReplayEngine", frames: dict, sig: dict, min_cycles: int,
                     max_unparsed: float) -> list[str]:
    """Every reason the replay does not prove the firmware reproduces the log (empty = pass)."""
    reasons = []
    lines = max(seen["lines"], seen["frames"] + seen["unparsed"] + seen["fd"])
    if seen["unparsed"] > max_unparsed * lines:
        reasons.append(f"{seen['unparsed']} of {lines} lines could not be parsed (limit {100 * max_unparsed:g} %): "
                       "not a CAN log in this format, or a damaged one")
    if seen["frames"] == 0:
        fd = f" ({seen['fd']} CAN FD frames ignored: the contract has classic frames only)" if seen["fd"] else ""
        reasons.append("the log has no classic CAN frame" + fd)
    elif eng.inputs_fed == 0:
        reasons.append(f"no input frame ({', '.join(INPUTS)}) in the log: nothing to feed the firmware")
    n_out = sum(v["log"] for v in frames.values())
    if n_out == 0:
        reasons.append(f"no RCU output frame ({', '.join(OUTPUTS)}) in the log: nothing to compare")
    elif frames["BrakeCmd"]["compared"] < min_cycles:
        reasons.append(f"only {frames['BrakeCmd']['compared']} cycles compared (BrakeCmd frames), "
                       f"fewer than the minimum {min_cycles}")
    for n, v in frames.items():
        if v["log"] != v["replay"] and n_out:
            extra = v["log"] - v["compared"] or v["replay"] - v["compared"]
            who = "log" if v["log"] > v["replay"] else "replay"
            reasons.append(f"{n}: log {v['log']} frames, replay {v['replay']} ({extra} trailing in the {who} "
                           "after the last compared one)")
    for k, v in sig.items():
        if v["n_diff"]:
            fd = v["first_diff"]
            reasons.append(f"{k} beyond tolerance in {v['n_diff']} frames (first at line {fd['line']}, "
                           f"t = {fd['t_s']:.3f} s: log {fd['log']:g}, replay {fd['replay']:g})")
    return reasons


class OfflineReestimator:
    """RI recomputed offline for ``trike analyze --reestimate``: the firmware run on the
    log's sensor frames (a replay), its RcuStatus.RiControl against the logged one."""

    def __init__(self, calibration=None, law: str | None = None) -> None:
        self.calibration = calibration
        self.law = law
        self.engine: ReplayEngine | None = None
        self.reason = ""
        self.t: list[np.ndarray] = []
        self.ri: list[np.ndarray] = []
        self.logged: list[np.ndarray] = []
        self.peak = 0.0
        self.max_diff = 0.0
        self._pend_log = np.zeros(0)
        self._pend_rep = np.zeros(0)
        self.t_log: list[np.ndarray] = []

    @classmethod
    def create(cls, calibration=None, law: str | None = None) -> "OfflineReestimator":
        return cls(calibration, law)

    def feed(self, fa: FrameArrays, rows_ok: dict) -> None:
        if self.reason:
            return
        dec = None
        if self.engine is None:
            try:
                dec = BatchDecoder(default_contract())
                law, rate, _ = _detect(fa, dec)
                self.engine = ReplayEngine(self.calibration, law=self.law or law or "paper", rate_hz=rate or 100.0)
                self._dec = dec
            except ImportError as exc:
                self.reason = f"firmware not available: {exc}"
                return
        out = self.engine.feed(fa)
        sid = self.engine.contract["RcuStatus"].frame_id
        md = self._dec.messages["RcuStatus"]
        rs = [m for m in out if m.arbitration_id == sid]
        if rs:
            data = np.frombuffer(b"".join(bytes(m.data) for m in rs), np.uint8).reshape(-1, 8)
            ri = md.decode_data(data, {"RiControl"})["RiControl"]
            t = np.array([int(round(m.timestamp * 1e9)) for m in rs], np.int64)
            self.t.append(t)
            self.ri.append(ri)
            self.peak = max(self.peak, float(np.abs(ri).max()))
            self._pend_rep = np.concatenate((self._pend_rep, ri))
        r = rows_ok.get("RcuStatus")
        if r is not None and r.size:
            self._pend_log = np.concatenate((self._pend_log, md.decode_data(fa.data[r], {"RiControl"})["RiControl"]))
            self.t_log.append(fa.ts_ns[r])
        k = min(self._pend_log.size, self._pend_rep.size)
        if k:
            self.max_diff = max(self.max_diff, float(np.abs(self._pend_log[:k] - self._pend_rep[:k]).max()))
            self._pend_log, self._pend_rep = self._pend_log[k:], self._pend_rep[k:]

    def summary(self, analyzer=None) -> dict:
        if self.reason or self.engine is None:
            return {"available": False, "reason": self.reason or "no frames"}
        self.engine.close()
        return {"available": True, "peak_abs": round(self.peak, 4), "max_abs_diff_vs_log": round(self.max_diff, 6),
                "cycles": self.engine.cycles, "law": self.engine.law, "reason": ""}

    def series(self):
        if not self.t:
            return None
        ri = np.concatenate(self.ri)
        # the k-th recomputed value is drawn at the log time of the k-th logged RcuStatus
        # (the firmware stamps its frames with SimTime, which need not be the log's clock)
        tl = np.concatenate(self.t_log) if self.t_log else np.zeros(0, np.int64)
        if tl.size >= ri.size:
            return tl[:ri.size], ri
        return np.concatenate(self.t), ri


# ---------------------------------------------------------------------------------------------
# CLI

def _parse_tolerances(items: list[str]) -> tuple[float, dict[str, float]]:
    default = 0.0
    per: dict[str, float] = {}
    for it in items or []:
        for part in it.split(","):
            part = part.strip()
            if not part:
                continue
            k, v = part.split("=", 1) if "=" in part else (None, part)
            try:
                tol = float(v)
            except ValueError:
                raise ValueError(f"--tolerance {part!r}: {v!r} is not a number") from None
            if not (math.isfinite(tol) and tol >= 0):
                raise ValueError(f"--tolerance {part!r}: must be a finite number >= 0 (physical units)")
            if k is None:
                default = tol
            else:
                per[k.strip()] = tol
    return default, per


def format_report(rep: dict) -> str:
    L = [f"replay {rep['log']}: law {rep['law']}, {rep['rate_hz']:g} Hz (from {rep['rate_source']}), "
         f"clock {rep['clock']}, {rep['log_frames']} frames, {rep['inputs_fed']} input frames, {rep['cycles']} cycles"
         + (f", {rep['unparsed_lines']} unparsed lines" if rep["unparsed_lines"] else "")
         + (f", {rep['fd_frames_ignored']} CAN FD frames ignored" if rep["fd_frames_ignored"] else "")]
    for n, d in rep["frames"].items():
        mark = "" if d["log"] == d["replay"] else "   <-- count differs"
        L.append(f"  {n:<12} log {d['log']:>7}  replay {d['replay']:>7}  compared {d['compared']:>7}{mark}")
    L.append(f"  {'signal':<34}{'max |dev|':>12}{'tolerance':>11}{'frames off':>11}  first difference")
    for k, v in rep["signals"].items():
        fdiff = v["first_diff"]
        fd = "" if fdiff is None else f"frame {fdiff['index']} (line {fdiff['line']}, t={fdiff['t_s']:.3f} s): log {fdiff['log']:g}, replay {fdiff['replay']:g}"
        L.append(f"  {k:<34}{(v['max_abs_dev'] if v['max_abs_dev'] is not None else math.nan):>12.6g}{v['tolerance']:>11g}{v['n_diff']:>11}  {fd}")
    if rep["passed"]:
        L.append("PASS: the firmware reproduces the log"
                 + (" bit for bit" if rep["identical_payloads"] else " within tolerance"))
    else:
        L.append("FAIL: " + rep["reasons"][0] + "".join(f"\n      {r}" for r in rep["reasons"][1:]))
    return "\n".join(L)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from firmware_py.rcu import RATE_MAX_HZ, RATE_MIN_HZ
    from tools.cli_args import in_range
    parser.epilog = """examples:
  trike replay tests/data/ref_dlc_paper.log --key tests/data/secoc_TEST_KEY_not_secret.key   # exact
  trike replay run.log --law threshold --json                # override the law recorded in RcuStatus
  trike replay run.log --calibration my_cal.toml --tolerance 0.01
  trike replay run.log --tolerance RiControl=0.002 --tolerance PressureDemandLeft=0.5
  trike replay hil.log --clock log                           # free-running (not lock-step) logs

--clock log promises less than --clock sync: a free-running RCU drained its inputs at the
start of each cycle on its own timer, so a frame that arrived while it computed is logged
before its BrakeCmd but was used one cycle later, and its deadline misses came from the
machine. The replay feeds each cycle the inputs logged before the cycle's BrakeCmd and
the DeadlineMisses the log's RcuStatus reports: it reproduces a free-running log exactly
only where no input frame raced a cycle; elsewhere expect differences (see the report).
A lock-step log (trike sim, trike hil --clock lockstep) is replayed with --clock sync, the
default: its cycle times are the Syncs' SimTime, and a hil recorder's timestamps are only
the wall clock of a machine that waited for each answer (--clock log would put the cycles
on that clock's grid, and the filter then sees other time steps).

Exit status: 0 = outputs within tolerance, frame counts equal and at least --min-cycles
cycles compared; 1 = a difference, or nothing (or too little) to compare: the reasons
are printed. 2 = usage error."""
    parser.add_argument("log", type=Path, help="recorded log (candump -L or any python-can format)")
    parser.add_argument("--calibration", type=Path, default=None, help="RCU calibration TOML (default paper_table1)")
    parser.add_argument("--law", choices=LAW_NAMES, default=None,
                        help="control law (default: the one recorded in RcuStatus.ControlLaw)")
    parser.add_argument("--rate", type=in_range(RATE_MIN_HZ, RATE_MAX_HZ, "Hz"), default=None,
                        help="control rate in Hz (default: from the period of Sync.SimTime)")
    parser.add_argument("--clock", choices=("sync", "log"), default="sync",
                        help="sync: one cycle per Sync at its SimTime (lock-step logs); log: one cycle per logged BrakeCmd")
    parser.add_argument("--bus", choices=("virtual", "direct"), default="virtual",
                        help="virtual: every logged frame on a python-can virtual bus read through the RCU's receive "
                             "filters, as trike sim runs it (default); direct: only the RCU's input frames, queued in-process")
    parser.add_argument("--tolerance", action="append", default=[],
                        help="absolute tolerance: a number for all signals, or SIGNAL=TOL / MSG.SIGNAL=TOL (repeatable); default 0 = exact")
    parser.add_argument("--min-cycles", type=in_range(1, 1e12, kind=int), default=MIN_COMPARED_CYCLES,
                        help=f"fail unless at least this many cycles were compared (default {MIN_COMPARED_CYCLES})")
    parser.add_argument("--max-unparsed", type=in_range(0, 1), default=MAX_UNPARSED_FRACTION, metavar="FRACTION",
                        help=f"fail if more than this fraction of lines is unparsed (default {MAX_UNPARSED_FRACTION:g})")
    parser.add_argument("--compare-all", action="store_true", help="also compare CRC, Counter and DeadlineMisses")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    from dbc.secoc import add_key_argument
    add_key_argument(parser)


def run(args: argparse.Namespace) -> int:
    from dbc.secoc import node_key

    default, per = _parse_tolerances(args.tolerance)
    key = node_key(args.key, args.calibration, "(the key the log was recorded with)")
    rep = replay_log(args.log, calibration=args.calibration, law=args.law, rate_hz=args.rate, clock=args.clock,
                     tolerances=per, default_tolerance=default, compare_all=args.compare_all, bus=args.bus,
                     min_cycles=args.min_cycles, max_unparsed=args.max_unparsed, key=key)
    if rep["rate_source"] == "log timestamps":
        print(f"trike replay: warning: rate {rep['rate_hz']:g} Hz inferred from the log's timestamps (no usable "
              "Sync.SimTime); give --rate if the log's clock was not the control clock", file=sys.stderr)
    if args.json:
        json.dump(rep, sys.stdout, allow_nan=False, default=str)
        print()
    else:
        print(format_report(rep))
    return 0 if rep["passed"] else 1


def _report(run: dict, eng, seen: dict, cmp, min_cycles: int, max_unparsed: float) -> dict:
    """The replay's report: ``run`` (what was replayed, how) plus what the comparison found."""
    frames = {n: {"log": cmp.n_log[n], "replay": cmp.n_rep[n], "compared": cmp.n_cmp[n]} for n in OUTPUTS}
    firsts = [dict(v["first_diff"], signal=k) for k, v in cmp.sig.items() if v["first_diff"] is not None]
    firsts.sort(key=lambda d: (d["line"], d["signal"]))
    for v in cmp.sig.values():
        if not math.isfinite(v["max_abs_dev"]):
            v["max_abs_dev"] = None if math.isnan(v["max_abs_dev"]) else 1e300
    reasons = _verdict_reasons(seen, eng, frames, cmp.sig, min_cycles, max_unparsed)
    counts_ok = all(v["log"] == v["replay"] for v in frames.values())
    return {
        **run, "inputs_fed": eng.inputs_fed,
        "cycles": eng.cycles, "log_frames": seen["frames"], "fd_frames_ignored": seen["fd"],
        "unparsed_lines": seen["unparsed"],
        "frames": frames,
        "signals": {k: {"max_abs_dev": v["max_abs_dev"], "n_diff": v["n_diff"], "tolerance": v["tolerance"],
                        "first_diff": v["first_diff"]} for k, v in cmp.sig.items()},
        "first_difference": firsts[0] if firsts else None,
        "identical_payloads": bool(cmp.identical and counts_ok and not reasons),
        "passed": not reasons,
        "reasons": reasons,
    }
