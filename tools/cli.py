"""``trike``: one command, many subcommands.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; the module is imported only when its subcommand runs, so
``trike controller`` never loads the plant or matplotlib.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

# trike's numerics are 2x2 filters, vectorised decoding and one-thread Dask workers: OpenBLAS's
# thread pool buys nothing here, and at numpy's import its threads spin ~80 ms of CPU on this
# 2-core machine (`import numpy`: 0.15 s CPU, 0.07 s with one thread); a user's setting wins
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from tools.cli_args import exit_code_for, take_notices

# name -> (module, summary). Order = order in `trike --help`.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("tools.bench.demo", "the paper's experiment (Section V): every control law on the same run, with Figs. 5-7"),
    "sim": ("tools.bench.sim", "one closed-loop run in simulated time, every knob exposed"),
    "plant": ("plant_sim.cli", "run the plant (vehicle, sensors, brake unit) as a CAN node"),
    "controller": ("firmware_py.cli", "run the RCU firmware as a CAN node"),
    "hil": ("tools.bench.hil", "plant and controller as separate processes on a bus, logged"),
    "analyze": ("tools.logs.analyze", "analyse a CAN log (candump, ASC, BLF, MF4, ...; any DBC): timing, E2E, bus load, rollover view, --plot, --export"),
    "monitor": ("tools.monitor.cli", "live terminal view of a trike bus or a log: RCU mode, RI gauges, brakes, rates, E2E, SecOC auth (--key)"),
    "replay": ("tools.logs.replay", "replay a log's sensor frames through the firmware and diff its commands"),
    "timing": ("tools.bench.timing", "measure loop timing, jitter and latency in real time"),
    "faults": ("tools.safety.faults", "fault-injection campaign against the safety goals"),
    "sweep": ("tools.sweep.cli", "many closed-loop runs on Dask: grids, lift/rollover envelope, resumable"),
    "keygen": ("tools.keygen", "write a new random SecOC key (AES-128, mode 0600) for the RCU and the brake unit"),
    "stability": ("tools.bench.stability", "closed-loop stability of the paper's law (Routh-Hurwitz, eq. 32)"),
    "vcan-vm": ("tools.bench.vcan_vm", "run a command inside a QEMU VM that has SocketCAN vcan0"),
}


def _top_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {n:<11} {h}" for n, (_, h) in SUBCOMMANDS.items())
    p = argparse.ArgumentParser(
        prog="trike",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Rollover-mitigation controller (RCU) for delta three-wheelers, its plant and its bench tools.",
        epilog=f"subcommands:\n{lines}\n\n'trike SUBCOMMAND --help' shows each one's options and examples.\n"
               "Subcommands that report results take --json and print one JSON object on stdout.",
    )
    p.add_argument("subcommand", nargs="?", help="one of: " + ", ".join(SUBCOMMANDS))
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SUBCOMMANDS:
        top = _top_parser()
        if argv and argv[0] not in ("-h", "--help"):
            print(f"trike: unknown subcommand {argv[0]!r}; choose from {', '.join(SUBCOMMANDS)} "
                  "(see trike --help)", file=sys.stderr)
            return 2
        top.print_help()
        return 0
    name, rest = argv[0], argv[1:]
    module_name, summary = SUBCOMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            print(f"trike {name}: not built yet ({module_name} is missing)", file=sys.stderr)
            return 2
        raise
    parser = OneLineParser(prog=f"trike {name}", description=summary,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    take_notices()             # none left over from an earlier in-process call
    try:
        rc = int(module.run(args) or 0)
        sys.stdout.flush()     # a closed pipe shows here, not at interpreter exit
        for line in take_notices():
            if rc == 0:
                print(line, file=sys.stderr)
        return rc
    except KeyboardInterrupt:
        print(f"trike {name}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:    # `trike ... | head -1`: the reader had enough; exit quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141             # 128 + SIGPIPE, what a killed writer reports
    except Exception as exc:
        verdict = exit_code_for(exc, getattr(args, "log", None))
        if verdict is None or os.environ.get("TRIKE_DEBUG"):
            raise              # a bug: keep the traceback
        code, line = verdict
        print(f"trike {name}: error: {line}", file=sys.stderr)
        return code


class OneLineParser(argparse.ArgumentParser):
    """argparse with usage errors on one line (the usage itself is one --help away)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


if __name__ == "__main__":
    sys.exit(main())
