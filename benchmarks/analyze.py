"""Log decoding throughput: python-can ``LogReader`` + cantools ``decode_message`` on every
frame, against the numpy candump parser + vectorised decode of every signal
(``tools.logs.candump``, ``dbc.batch``), side by side on the same 1 M-frame ``candump -L`` log.

The log has the message mix of a ``trike sim`` run (11 DBC messages per 10 ms tick, E2E
protected, a sine-steer manoeuvre; :func:`tools.logs.logsynth.write_synth_candump`). Both sides
produce every signal value of every frame; the fast side is also checked against cantools
on a sample of frames. Also times ``tools.logs.analyze.analyze_log`` on the same log (the whole
report: timing, E2E CRC and counters, bus load, rollover view).

    .venv/bin/python benchmarks/analyze.py [--frames N] [--baseline-frames M] [--keep]

The baseline is measured on the first ``--baseline-frames`` lines (default: all of them)
and reported in frames/s, so a shorter baseline gives the same ratio faster.
Goal (issue 6): fast >= 20x baseline.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402
import cantools  # noqa: E402
import numpy as np  # noqa: E402

from dbc import DBC_PATH  # noqa: E402
from dbc.batch import BatchDecoder  # noqa: E402
from dbc.codec import default_contract  # noqa: E402
from tools.logs.candump import iter_candump_chunks  # noqa: E402
from tools.logs.logsynth import write_synth_candump  # noqa: E402

GOAL = 20.0


def baseline(path: Path, db, limit: int | None) -> tuple[int, float, float]:
    """python-can LogReader + cantools decode_message (numbers, scaled) on every frame."""
    decode = db.decode_message
    n = 0
    c = time.process_time()
    t = time.perf_counter()
    for msg in can.LogReader(str(path)):
        try:
            decode(msg.arbitration_id, msg.data, decode_choices=False)
        except (KeyError, cantools.database.DecodeError):
            pass
        n += 1
        if limit is not None and n >= limit:
            break
    return n, time.perf_counter() - t, time.process_time() - c


def fast(path: Path, dec: BatchDecoder) -> tuple[int, int, float, float, tuple]:
    """Our parser + vectorised extraction of every signal of every message."""
    n = 0
    values = 0
    c = time.process_time()
    t = time.perf_counter()
    last = {}
    for ch in iter_candump_chunks(path):
        out = dec.decode(ch.frames)
        n += len(ch.frames)
        for name, dm in out.items():
            values += len(dm) * len(dm.signals)
        last = (ch.frames, out)
    return n, values, time.perf_counter() - t, time.process_time() - c, last


def check_sample(db, last) -> int:
    frames, out = last
    checked = 0
    for name, dm in out.items():
        m = db.get_message_by_name(name)
        for j in range(0, len(dm), max(1, len(dm) // 200)):
            r = int(dm.rows[j])
            ref = m.decode(bytes(frames.data[r, :m.length]), decode_choices=False)
            for s, v in ref.items():
                if dm.signals[s][j] != v:
                    raise SystemExit(f"MISMATCH {name}.{s} row {r}: {dm.signals[s][j]} != {v}")
                checked += 1
    return checked


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--baseline-frames", type=int, default=None, help="frames for the baseline (default: all)")
    ap.add_argument("--log", type=Path, default=None, help="use (or create) this log instead of a temporary one")
    ap.add_argument("--keep", action="store_true", help="keep the generated log")
    args = ap.parse_args(argv)

    tmpdir = None
    if args.log is None:
        tmpdir = tempfile.mkdtemp(prefix="trike-bench-")
        path = Path(tmpdir) / "bench.log"
    else:
        path = args.log
    if not path.exists():
        t = time.perf_counter()
        n = write_synth_candump(path, args.frames)
        print(f"generated {n} frames ({path.stat().st_size / 1e6:.1f} MB) in {time.perf_counter() - t:.1f} s: {path}")
    db = cantools.database.load_file(str(DBC_PATH))
    dec = BatchDecoder(default_contract())

    # warm the page cache and the imports for both sides
    with open(path, "rb") as f:
        while f.read(1 << 24):
            pass
    runs = [fast(path, dec) for _ in range(3)]
    nf, values, tf, cf, last = min(runs, key=lambda r: r[3])
    checked = check_sample(db, last)
    nb, tb, cb = baseline(path, db, args.baseline_frames)

    from tools.logs.analyze import analyze_log
    t = time.perf_counter()
    rep = analyze_log(path)
    ta = time.perf_counter() - t

    rb, rf = nb / cb, nf / cf
    ratio = rf / rb
    wall_ratio = (nf / tf) / (nb / tb)
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
          f"numpy {np.__version__}, python-can {can.__version__}, cantools {cantools.__version__}")
    print("(frames/s on CPU time of this process, so other load on the machine does not skew it; wall time in brackets)")
    print(f"baseline  LogReader + cantools decode_message: {nb:>9} frames in {cb:7.3f} s CPU = {rb:>12,.0f} frames/s"
          f"  [wall {tb:.3f} s]")
    print(f"fast      numpy parse + vectorised decode    : {nf:>9} frames in {cf:7.3f} s CPU = {rf:>12,.0f} frames/s"
          f"  [wall {tf:.3f} s]  ({values:,} signal values; {checked} checked against cantools)")
    print(f"ratio     {ratio:.1f}x on CPU time, {wall_ratio:.1f}x on wall time   "
          f"(goal >= {GOAL:.0f}x: {'met' if ratio >= GOAL else 'NOT met'})")
    print(f"analyze   full report on the same log          : {rep['frames']:>9} frames in {ta:7.3f} s = "
          f"{rep['frames'] / ta:>12,.0f} frames/s")
    if tmpdir and not args.keep:
        path.unlink()
        os.rmdir(tmpdir)
    return 0 if ratio >= GOAL else 1


if __name__ == "__main__":
    sys.exit(main())
