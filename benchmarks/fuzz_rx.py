"""Long fuzz run of the RCU's receive path: >= 100 000 frames through a real virtual bus.

Two phases, half the frames each (tools/safety/rx_fuzz.py has the generators):

1. random frames only (any ID, flags, DLC, payload), 25 per cycle: the RCU must never
   demand pressure;
2. a valid steady-turn stream (the paper law brakes) with 10 % of the genuine frames
   replaced by invalid mutations (CRC, 1-2 bit flips, DLC, remote, repeated counter),
   2 % by out-of-range values with a valid CRC, and 4 junk frames per cycle.

Checks (exit 1 if one fails): no exception inside the cycle, status every cycle,
every frame counted exactly once. Prints frames/s and the counter totals by kind.

    .venv/bin/python benchmarks/fuzz_rx.py [--frames N] [--seed S] [--json]
"""
from __future__ import annotations

import argparse
import collections
import json
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dbc.codec import load_contract  # noqa: E402
from tools.safety.rx_fuzz import (INVALID_MUTATIONS, RxBench, counter_balance, junk_frame, mutate_invalid,  # noqa: E402
                           out_of_range, random_frame)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=120_000, help="frames in all (default 120000, minimum 100000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    contract = load_contract()
    rng = random.Random(a.seed)
    half = a.frames // 2
    problems: list[str] = []
    with RxBench() as b:
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        while b.fed < half:
            out = b.cycle([random_frame(rng) for _ in range(25)])
            if out.demand != (0.0, 0.0):
                problems.append(f"random phase: demand {out.demand} at t={out.t:.2f}s")
                break
        random_cycles = len(b.history)
        last_ok = {}
        while b.fed < a.frames:
            frames = []
            for name, m in b.genuine().items():
                r = rng.random()
                if r < 0.10 and name in last_ok:
                    frames.append(mutate_invalid(m, rng.choice(INVALID_MUTATIONS), rng, last_ok[name], contract))
                elif r < 0.12:
                    frames.append(out_of_range(m, rng, contract))
                else:
                    frames.append(m)
                    last_ok[name] = m
            for _ in range(4):
                frames.insert(rng.randrange(len(frames) + 1), junk_frame(rng, contract))
            b.cycle(frames)
        b.settle()
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        counters = b.rcu.counters
        bal = counter_balance(counters)
        if counters.get("rcu", {}).get("exception", 0):
            problems.append(f"internal exceptions: {counters['rcu']['exception']} ({b.rcu.last_error})")
        if not all(set(h.sent) == {"BrakeCmd", "RcuStatus", "RcuEstimate"} for h in b.history):
            problems.append("a cycle did not send its three frames")
        if not bal.per_message_ok or bal.counted != b.fed:
            problems.append(f"counters do not add up: {bal.counted} counted, {b.fed} fed; {bal.mismatches[:3]}")
        by_kind: collections.Counter = collections.Counter()
        for per in counters.values():
            for k, v in per.items():
                if k != "received":
                    by_kind[k] += v
        modes = collections.Counter(h.mode for h in b.history[random_cycles:])
        report = {
            "frames": b.fed, "cycles": len(b.history), "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
            "frames_per_s": round(b.fed / wall), "cycles_per_s": round(len(b.history) / wall),
            "counted": bal.counted, "balanced": bal.per_message_ok and bal.counted == b.fed,
            "by_kind": dict(sorted(by_kind.items())),
            "mixed_phase_modes": {str(k): v for k, v in sorted(modes.items())},
            "problems": problems,
        }
    if a.json:
        print(json.dumps(report))
    else:
        print(f"fuzz_rx: {report['frames']} frames in {report['cycles']} RCU cycles, {wall:.2f} s wall "
              f"({cpu:.2f} s CPU): {report['frames_per_s']} frames/s, {report['cycles_per_s']} cycles/s")
        print(f"  every frame counted once: {report['balanced']} ({bal.counted} counted)")
        print("  by kind: " + ", ".join(f"{k} {v}" for k, v in report["by_kind"].items()))
        print(f"  modes in the mixed phase (0 INIT .. 4 FAILSAFE): {report['mixed_phase_modes']}")
        print("  " + ("OK: no exception, no pressure in the random phase, status every cycle"
                      if not problems else "PROBLEMS: " + "; ".join(problems)))
    if a.frames < 100_000:
        print("note: fewer than 100 000 frames: not the documented benchmark", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
