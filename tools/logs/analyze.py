"""``trike analyze LOG``: timing, E2E and bus-load statistics and the rollover view of a CAN log.

The log is read in bounded chunks (:func:`tools.logs.logio.iter_log_chunks`: ``candump -L``
text with the numpy parser, other formats through python-can's ``LogReader``), sorted
and decoded vectorised once per chunk (:class:`tools.logs.accumulator.FrameBatch`,
:class:`dbc.batch.BatchDecoder`) and folded into small streaming accumulators
(:data:`ACCUMULATORS`), so memory stays bounded whatever the log's size (percentiles and
figures use a bounded, evenly decimated sample once a series exceeds
:data:`tools.logs.streaming.SAMPLE_CAP` points). Any DBC (``--dbc``): every message is
timed and checked; the trike views (RI, interventions, lift, modes, latency) exist only
where their messages do. A log with several channels is reported per channel.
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
- ``frame_format_errors``: ``{count, by_message}`` frames at a message's ID in the other
  frame format (CAN FD vs classic): not decoded as the message
- ``channel``, ``channels``: the channel the top-level ``messages``, ``e2e_errors``,
  ``dlc_errors`` and ``bus_load`` describe (the busiest), and per channel
  ``{name: {frames, messages, e2e_errors, dlc_errors, bus_load}}``
- ``figures``: paths written in ``--out DIR`` (``ri_brakes.png``, ``periods.png``) and by
  ``--plot`` (``signals.png``); ``export``: ``{path, rows}`` written by ``--export``
- ``truncated``: lists cut to their caps (interventions, intervals: 10 000 each)
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from tools.logs.accumulator import Accumulator, FrameBatch, Timebase
from tools.logs.bus_stats import BusLoad, ErrorFrames, LogTotals, MessageStats, UnknownIds
from tools.logs.frames import LogChunk
from tools.logs.logio import is_candump_path, iter_log_chunks
from tools.logs.secoc_check import NOT_CHECKED, AuthCheck
from tools.logs.rollover_view import (BrakeInterventions, CommandLatency, ModesAndFaults, OfflineRi, RolloverIndex,
                                      WheelLift)

#: the whole-log accumulators, in feed order; each ``build(contract, options)`` may decline
ACCUMULATORS: tuple[type[Accumulator], ...] = (ErrorFrames, UnknownIds, RolloverIndex, BrakeInterventions,
                                               WheelLift, ModesAndFaults, CommandLatency, AuthCheck)
#: the accumulators kept per channel (a counter or a bus load is a property of one bus)
PER_CHANNEL: tuple[type[Accumulator], ...] = (MessageStats, BusLoad)
PROGRESS_FRAMES = 1_000_000     # logs above this many frames show progress


class LogAnalyzer:
    """Feed :class:`tools.logs.frames.LogChunk` objects in file order, then call :meth:`report`."""

    def __init__(self, contract, options: dict | None = None, extra: tuple[Accumulator, ...] = ()) -> None:
        from dbc.batch import BatchDecoder
        self.contract = contract
        self.options = dict(options or {})
        self.dec = BatchDecoder(contract)
        self.totals = LogTotals()
        built = (cls.build(contract, self.options) for cls in ACCUMULATORS)
        self.views: list[Accumulator] = [a for a in built if a is not None] + list(extra)
        self.channels: dict[str, list[Accumulator]] = {}

    def get(self, kind: type) -> Accumulator | None:
        """The accumulator of type ``kind`` (the busiest channel's for a per-channel one)."""
        pool = self.views + (self.channels[self.busiest()] if self.channels else [])
        return next((a for a in pool if isinstance(a, kind)), None)

    def feed(self, chunk: LogChunk) -> None:
        batch = FrameBatch(chunk, self.dec)
        self.totals.feed(batch)
        fa = batch.frames
        codes = fa.channel
        names = fa.channels or [""]
        if len(fa) and (len(names) == 1 or (codes == codes[0]).all()):
            self._channel(names[int(codes[0])]).feed_all(batch)
        elif len(fa):
            for c in sorted(set(codes.tolist())):
                sub = fa.take(codes == c)
                self._channel(names[c]).feed_all(FrameBatch(LogChunk(sub), self.dec))
        for acc in self.views:
            acc.feed(batch)

    def _channel(self, name: str) -> "_Channel":
        accs = self.channels.get(name)
        if accs is None:
            accs = self.channels[name] = _Channel(cls.build(self.contract, self.options) for cls in PER_CHANNEL)
        return accs

    def busiest(self) -> str:
        return max(self.channels, key=lambda n: self.channels[n].frames)

    @property
    def frames(self) -> int:
        return self.totals.frames

    def report(self) -> dict:
        time = self.totals.timebase()
        rep = self.totals.report(time)
        per = {name: ch.report(time) for name, ch in self.channels.items()}
        top = per[self.busiest()] if per else self._channel("").report(time)
        rep.update({k: v for k, v in top.items() if k != "frames"})
        rep["channel"] = self.busiest() if per else None
        rep["channels"] = per
        truncated = {}
        for acc in self.views:
            part = acc.report(time)
            for k in [k for k in part if k.startswith("truncated_")]:
                truncated[k.removeprefix("truncated_")] = part.pop(k)
            rep.update(part)
        rep.setdefault("ri_offline", {"available": False, "reason": "not requested"})
        for key, empty in (("ri_peak_abs", None), ("ri_peak_at_s", None), ("ri_true_peak_abs", None),
                           ("ri_intervals", {}), ("interventions", []), ("lift_intervals", []),
                           ("rolled_over_at_s", None), ("mode_changes", []),
                           ("faults", {"ever_set": {}, "changes": []}), ("latency", {})):
            rep.setdefault(key, empty)      # trike views absent from this DBC: empty, same keys
        rep["truncated"] = {"interventions": truncated.get("interventions", False),
                            "ri_intervals": truncated.get("ri_intervals", False)}
        return rep


class _Channel(list):
    """The per-channel accumulators of one channel (a MessageStats and a BusLoad)."""

    def __init__(self, accs) -> None:
        super().__init__(accs)
        self.frames = 0

    def feed_all(self, batch: FrameBatch) -> None:
        self.frames += len(batch.frames)
        for acc in self:
            acc.feed(batch)

    def report(self, time: Timebase) -> dict:
        out: dict = {"frames": self.frames}
        for acc in self:
            out.update(acc.report(time))
        return out


# ---------------------------------------------------------------------------------------------
# API and CLI

def load_db(dbc: str | os.PathLike | None):
    """The contract to analyse with: trike.dbc, or any DBC given (loaded leniently)."""
    from dbc.contract import compiled_contract
    return compiled_contract(dbc)


def _progress(path: Path, quiet: bool):
    """A :class:`tools.progress.Progress` in frames for a log that looks larger than
    :data:`PROGRESS_FRAMES` (judged from its size: a candump line is >= 30 bytes), else None."""
    try:
        size = path.stat().st_size
    except OSError:
        return None
    if quiet or size < 30 * PROGRESS_FRAMES:
        return None
    from tools.progress import Progress
    return Progress(f"analyze {path.name}", total=None, unit="frames", quiet=quiet)


def analyze_log(path: str | os.PathLike, dbc: str | os.PathLike | None = None, bitrate: int | None = None,
                out_dir: str | os.PathLike | None = None, reestimate: bool = False,
                calibration=None, fmt: str | None = None, chunk_bytes: int | None = None,
                plot: str | None = None, plot_file: str | os.PathLike | None = None,
                export: str | os.PathLike | None = None, quiet: bool = True,
                extra: tuple[Accumulator, ...] = (), options: dict | None = None) -> dict:
    """Analyse one log; returns the report dict (the ``--json`` object).

    ``reestimate`` runs the firmware on the sensor frames to recompute RI offline
    (needs :mod:`firmware_py`); ``out_dir`` writes the figures there; ``plot`` (signal
    patterns) writes ``plot_file``; ``export`` writes every decoded signal (.csv,
    .parquet, .mf4); ``quiet=False`` shows progress on large logs. ``options`` (the CLI's
    arguments by name) reach every accumulator's ``build``: an accumulator with its own
    flag (e.g. ``--key``) adds it in :func:`add_arguments` and reads it there."""
    contract = load_db(dbc)
    views = list(extra)
    if reestimate:
        from tools.logs.replay import OfflineReestimator
        views.append(OfflineRi(OfflineReestimator.create(calibration=calibration)))
    recorder = exporter = None
    if plot:
        from tools.logs.signal_plot import SignalRecorder
        recorder = SignalRecorder.from_patterns(contract, plot)
        views.append(recorder)
    if export is not None:
        from tools.logs.export import open_exporter
        exporter = open_exporter(export, contract)
        views.append(exporter)
    an = LogAnalyzer(contract, {**(options or {}), "bitrate": bitrate}, tuple(views))
    kw = {"chunk_bytes": chunk_bytes} if chunk_bytes else {}
    bar = _progress(Path(path), quiet)
    try:
        for ch in iter_log_chunks(path, fmt=fmt, **kw):
            an.feed(ch)
            if bar is not None:
                bar.advance(len(ch.frames))
        if exporter is not None:
            exporter.close()
    except BaseException:
        if exporter is not None:
            exporter.abort()        # no partial output file
        raise
    finally:
        if bar is not None:
            bar.close()
    rep = an.report()
    rep.setdefault("auth_errors", dict(NOT_CHECKED))    # no --key, or a DBC without BrakeCmd/SecOcSync
    head = {"log": str(path),
            "format": "candump" if (fmt == "candump" or (fmt is None and is_candump_path(path)))
            else (fmt or Path(str(path).removesuffix(".gz")).suffix.lower()),
            "dbc": str(dbc) if dbc else "dbc/trike.dbc"}
    rep = {**head, **rep}
    figures = []
    if out_dir is not None:
        from tools.logs.figures import write_figures
        figures = write_figures(an, Path(out_dir))
    if recorder is not None:
        target = Path(plot_file) if plot_file else Path(out_dir or ".") / "signals.png"
        figures.append(recorder.write_png(target, an.totals.t_min))
    rep["figures"] = figures
    if exporter is not None:
        rep["export"] = exporter.summary()
    return rep


def _g(v, fmt="{:.3f}"):
    return "-" if v is None else fmt.format(v)


def _message_table(messages: dict) -> list[str]:
    g = _g
    L = []
    hdr = f"{'message':<13}{'id':>6}{'count':>9}{'cycle':>7}{'mean':>9}{'std':>8}{'p99':>8}{'max gap':>9}" \
          f"{'missing':>8}{'crc':>5}{'rep':>5}{'jump':>5}{'lost':>5}{'dlc':>5}"
    L.append(hdr)
    L.append("-" * len(hdr))
    for name, d in messages.items():
        L.append(f"{name:<13}{d['id']:>6}{d['count']:>9}{g(d['cycle_ms'], '{:.0f}'):>7}{g(d['mean_period_ms']):>9}"
                 f"{g(d['period_std_ms']):>8}{g(d['period_p99_ms']):>8}{g(d['max_gap_ms'], '{:.2f}'):>9}"
                 f"{d['missing']:>8}{g(d.get('crc_errors'), '{}'):>5}{g(d.get('counter_repeated'), '{}'):>5}"
                 f"{g(d.get('counter_jumps'), '{}'):>5}{g(d.get('counter_lost'), '{}'):>5}{d['dlc_errors']:>5}")
    return L


def format_report(rep: dict) -> str:
    """The terminal table."""
    g = _g
    L = [f"{rep['log']}: {rep['frames']} frames over {rep['duration_s'] or 0:.3f} s ({rep['format']})"]
    chans = rep.get("channels") or {}
    if len(chans) > 1:
        for name, ch in chans.items():
            b = ch["bus_load"]
            L.append(f"channel {name}: {ch['frames']} frames, bus load {g(b['mean_nominal_pct'], '{:.1f}')} % nominal")
            L.extend("  " + x for x in _message_table(ch["messages"]))
        L.append(f"(below: channel {rep['channel']}, the busiest)")
    else:
        L.extend(_message_table(rep["messages"]))
    L.append("(times in ms; crc/rep/jump/lost: E2E CRC errors, counter repeats, counter jumps, frames lost by counter)")
    ff = rep.get("frame_format_errors") or {}
    if ff.get("count"):
        L.append(f"frame format errors (CAN FD vs classic at a DBC ID, not decoded): {ff['count']} {ff['by_message']}")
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
    if rep["ri_peak_abs"] is None and not rep["interventions"] and not rep["mode_changes"]:
        L.extend(f"figure: {p}" for p in rep.get("figures", []))
        return "\n".join(L)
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
    from tools.cli_args import in_range
    parser.epilog = """examples:
  trike analyze run.log                          # table on the terminal
  trike analyze run.log --json > report.json     # one JSON object (keys: see tools/logs/analyze.py)
  trike analyze run.log.gz --out figs/           # + ri_brakes.png and periods.png in figs/
  trike analyze bench.asc --bitrate 250000       # any python-can format: .asc .blf .csv .trc .mf4
  trike analyze run.log --reestimate             # also recompute RI offline with the firmware
  trike analyze run.log --plot 'Imu.*,BrakeCmd.PressureDemand*'   # signals.png, one axis per unit
  trike analyze run.log --export decoded.parquet # every decoded signal with its time (.csv .parquet .mf4)
  trike analyze other.blf --dbc other.dbc        # any DBC: every message decoded and timed
  trike analyze run.log --key secoc.key          # also verify every BrakeCmd (SecOC freshness and MAC)

Input: candump -L text (can-utils or python-can, 6/9-digit fractions, R/T suffixes, remote,
CAN FD and error frames; .gz too). Unparseable lines are counted and listed, never fatal."""
    parser.add_argument("log", type=Path, help="log file (.log/.candump/.txt[.gz] = candump -L; .asc .blf .csv .trc .mf4 via python-can)")
    parser.add_argument("--dbc", type=Path, default=None, help="DBC (default dbc/trike.dbc)")
    parser.add_argument("--bitrate", type=in_range(1, 10_000_000, "bit/s", kind=int), default=None, help="bit rate for the bus load (default: the DBC's Baudrate, else 500000)")
    parser.add_argument("--out", type=Path, default=None, help="directory for the figures")
    parser.add_argument("--format", dest="fmt", default=None, help="force the reader: candump, asc, blf, csv, trc, mf4")
    parser.add_argument("--reestimate", action="store_true", help="recompute RI offline by running the firmware on the sensor frames")
    parser.add_argument("--calibration", type=Path, default=None, help="RCU calibration for --reestimate")
    parser.add_argument("--plot", default=None, metavar="SIGNALS",
                        help="comma list of MESSAGE.SIGNAL patterns (shell wildcards) to plot against time")
    parser.add_argument("--plot-file", type=Path, default=None, help="PNG for --plot (default: signals.png in --out or .)")
    parser.add_argument("--export", type=Path, default=None, metavar="FILE",
                        help="write every decoded signal with its time: .csv, .parquet (pyarrow) or .mf4 (asammdf)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.add_argument("--key", default=None, metavar="PATH",
                        help="SecOC key file: verify every BrakeCmd's freshness and MAC (auth_errors); "
                             "without it the MACs are not verified")


def run(args: argparse.Namespace) -> int:
    from tools.cli_args import output_dir
    if args.out is not None:
        output_dir(args.out, "--out")
    fmt = args.fmt
    if fmt and fmt != "candump" and not fmt.startswith("."):
        fmt = "." + fmt
    if args.key:
        from dbc.secoc import Key
        Key.load(args.key)   # a bad key file: one line, exit 2, before any work (AuthCheck.build reads it)
    rep = analyze_log(args.log, dbc=args.dbc, bitrate=args.bitrate, out_dir=args.out,
                      reestimate=args.reestimate, calibration=args.calibration, fmt=fmt, plot=args.plot,
                      plot_file=args.plot_file, export=args.export, quiet=args.quiet, options=vars(args))
    if rep["frames"] == 0 and rep["unparsed_lines"]["count"]:
        first = rep["unparsed_lines"]["first"][0]
        print(f"trike analyze: no frame in {args.log}: line {first['line']}: {first['reason']}", file=sys.stderr)
        return 1
    if args.json:
        sys.stdout.write(json.dumps(rep, allow_nan=False) + "\n")   # one write: json.dump writes piecewise
    else:
        print(format_report(rep))
    return 0
