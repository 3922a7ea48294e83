"""``trike analyze`` against python-can ``LogReader`` + cantools, whole commands side by side.

On the same ``candump -L`` log (default 400 000 frames, the message mix of a ``trike sim``
run: 11 DBC messages per 10 ms tick, E2E protected, a sine-steer manoeuvre;
:func:`tools.logs.logsynth.write_synth_candump`), in one run, each side a fresh process:

- baseline: ``python -c`` that imports python-can and cantools, loads trike.dbc, reads the
  log with ``can.LogReader`` and decodes every frame with ``db.decode_message`` -- the
  least a script must do to get every signal value;
- trike: ``trike analyze LOG --json`` -- every signal decoded *and* the whole report
  (timing, E2E CRC and counters, bus load, the rollover view).

Ratios are on the child processes' CPU time (``os.wait4``), so other load on the shared
machine skews them less; wall times in brackets. Children cache their bytecode (as a
user's Python does) and trike's compiled contract (:mod:`dbc.compiled`, as after a user's
first run), both in a fresh temporary directory warmed by one untimed run (:func:`child_env`). Also: start-up (``trike analyze`` on a
100-frame log, best of 5; goal <= 0.3 s), the decode-only throughput of the parser and
the batch decoder, and with ``--rss-frames N`` the peak RSS of ``trike analyze`` on an
N-frame log (streaming: it must stay bounded, e.g. N = 10 000 000).

    .venv/bin/python benchmarks/analyze.py [--frames 400000] [--rss-frames 10000000]

Goals (issue 16): whole command >= 20x (50x aimed), start-up <= 0.3 s.
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GOAL_RATIO = 20.0
GOAL_STARTUP_S = 0.3
TRIKE = [sys.executable, "-m", "tools.cli", "analyze"]
FLOOR = "import sys; sys.modules['asammdf'] = None; import numpy, cantools"   # as the trike dispatcher defers MF4
FLOOR_NUMPY = "import numpy"      # what trike analyze of a candump log imports of third-party code

BASELINE = """
import sys, can, cantools
db = cantools.database.load_file(sys.argv[2])
decode = db.decode_message
n = 0
for msg in can.LogReader(sys.argv[1]):
    try:
        decode(msg.arbitration_id, msg.data, decode_choices=False)
    except (KeyError, cantools.database.DecodeError):
        pass
    n += 1
print(n)
"""


def child_env(pycache: Path) -> dict[str, str]:
    """A user's Python caches bytecode; this sandbox sets PYTHONDONTWRITEBYTECODE=1, which
    would make every child compile trike's sources (~0.1 s). Cache it in ``pycache``, and the
    compiled contract next to it (not in the user's cache)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(pycache)
    env["XDG_CACHE_HOME"] = str(pycache.with_name("xdg-cache"))
    return env


ENV: dict[str, str] | None = None


def run_child(argv: list[str]) -> tuple[float, float, int, str]:
    """(cpu s, wall s, max RSS KiB, stdout) of one child process."""
    t = time.perf_counter()
    p = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=ENV)
    out = p.stdout.read()
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(argv[:5])}... failed with exit {p.returncode}")
    return ru.ru_utime + ru.ru_stime, wall, ru.ru_maxrss, out


def decode_only(path: Path) -> tuple[int, float]:
    """In-process: frames and CPU s of the numpy parser + batch decode of every signal."""
    from dbc.batch import BatchDecoder
    from dbc.codec import default_contract
    from tools.logs.candump import iter_candump_chunks
    dec = BatchDecoder(default_contract())
    best = None
    for _ in range(3):
        n, c = 0, time.process_time()
        for ch in iter_candump_chunks(path):
            dec.decode(ch.frames)
            n += len(ch.frames)
        c = time.process_time() - c
        best = c if best is None else min(best, c)
    return n, best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=400_000)
    ap.add_argument("--rss-frames", type=int, default=0, help="also measure peak RSS on a log of this many frames")
    ap.add_argument("--keep", action="store_true", help="keep the generated logs")
    args = ap.parse_args(argv)

    global ENV
    from dbc import DBC_PATH
    from tools.logs.logsynth import write_synth_candump
    tmp = Path(tempfile.mkdtemp(prefix="trike-bench-"))
    ENV = child_env(tmp / "pycache")
    log, tiny = tmp / "bench.log", tmp / "tiny.log"
    n = write_synth_candump(log, args.frames)
    write_synth_candump(tiny, 100)
    print(f"log: {n} frames, {log.stat().st_size / 1e6:.1f} MB; load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} CPUs ({platform.machine()}, Python {platform.python_version()})")

    run_child(TRIKE + [str(tiny), "--json", "--quiet"])      # warm the page cache, .pyc files, compiled contract
    starts = [run_child(TRIKE + [str(tiny), "--json", "--quiet"]) for _ in range(5)]
    st_cpu, st_wall = min(s[0] for s in starts), min(s[1] for s in starts)
    floor = min(run_child([sys.executable, "-c", FLOOR])[0] for _ in range(5))
    floor_np = min(run_child([sys.executable, "-c", FLOOR_NUMPY])[0] for _ in range(5))
    base = run_child([sys.executable, "-c", BASELINE, str(log), str(DBC_PATH)])
    ours = [run_child(TRIKE + [str(log), "--json", "--quiet"]) for _ in range(3)]
    o_cpu, o_wall = min(o[0] for o in ours), min(o[1] for o in ours)
    assert int(base[3]) == n
    ratio, wall_ratio = base[0] / o_cpu, base[1] / o_wall
    nd, cd = decode_only(log)

    print("whole commands, CPU s of the child process [wall s]:")
    print(f"  baseline  LogReader + cantools decode_message : {base[0]:7.3f} s  [{base[1]:7.3f} s]  "
          f"{n / base[0]:>10,.0f} frames/s")
    print(f"  trike analyze LOG --json (full report)        : {o_cpu:7.3f} s  [{o_wall:7.3f} s]  "
          f"{n / o_cpu:>10,.0f} frames/s  (best of 3)")
    print(f"  ratio {ratio:.1f}x on CPU, {wall_ratio:.1f}x on wall   (goal >= {GOAL_RATIO:.0f}x: "
          f"{'met' if ratio >= GOAL_RATIO else 'NOT met'}; aim 50x)")
    print(f"start-up: trike analyze on a 100-frame log: {st_cpu:.3f} s CPU [{st_wall:.3f} s wall] (best of 5; "
          f"goal <= {GOAL_STARTUP_S} s: {'met' if st_cpu <= GOAL_STARTUP_S else 'NOT met'} on CPU)")
    print(f"  imports alone (best of 5): numpy {floor_np:.3f} s CPU (trike analyze of a candump log imports no "
          f"other third-party package); numpy + cantools + python-can {floor:.3f} s (the baseline's floor)")
    print(f"decode only (numpy parser + batch decode of every signal, in-process): {nd / cd:,.0f} frames/s")
    if args.rss_frames:
        big = tmp / "big.log"
        nb = write_synth_candump(big, args.rss_frames)
        cpu, wall, rss, _ = run_child(TRIKE + [str(big), "--json", "--quiet"])
        small_rss = max(o[2] for o in ours)
        print(f"streaming: {nb:,} frames ({big.stat().st_size / 1e9:.2f} GB) in {cpu:.1f} s CPU [{wall:.1f} s wall], "
              f"peak RSS {rss / 1024:.0f} MiB (on {n:,} frames: {small_rss / 1024:.0f} MiB)")
        if not args.keep:
            big.unlink()
    if not args.keep:
        import shutil
        shutil.rmtree(tmp)
    return 0 if ratio >= GOAL_RATIO and st_cpu <= GOAL_STARTUP_S else 1


if __name__ == "__main__":
    sys.exit(main())
