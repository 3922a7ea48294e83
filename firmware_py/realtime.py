"""Making the RCU process a real-time process, and saying what that took.

Modelled on openpilot's ``config_realtime_process`` (``common/realtime.py``: gc off,
SCHED_FIFO, CPU affinity; controls run at priority 53) plus what a Linux control
process is usually also given:

- ``SCHED_FIFO`` at ``fifo`` (1..99): the RCU pre-empts every ordinary process the
  moment its timer fires, so CPU hogs beside it cannot delay its wake-up;
- CPU affinity ``cpu``: it stays on one core (caches warm, no migration);
- ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault in the loop;
- timer slack ``timer_slack_ns`` (``prctl(PR_SET_TIMERSLACK)``): the kernel may defer a
  timer by up to 50 µs by default to batch wake-ups; 1 ns asks it not to;
- a CPU wake-up latency limit ``cpu_latency_us`` (PM QoS: ``/dev/cpu_dma_latency``, held
  open for the life of the process, as cyclictest does): with 0 an idle CPU polls instead
  of entering an idle state. On this machine's VM the idle state is ``haltpoll``, a HLT
  that hands the vCPU back to the host: the RCU's next wake-up then waits for the host
  and its cycle starts on cold caches (measured: lateness p99 0.46 ms, CPU per cycle
  p50 1.6 ms at 100 Hz on an idle machine, against 0.1 ms and 0.6 ms beside 2 CPU hogs,
  which keep the vCPU busy);
- the garbage collector: ``gc.freeze()`` after start-up (everything alive then is never
  scanned again) and ``gc.disable()`` in the loop; a full collection can stall a
  Python loop 50-100 ms (facts.md). :func:`loop_gc` is the loop's side of it.

First-call costs are paid at start-up (:func:`warm_up`): the filter's first matrix
inverse makes OpenBLAS/LAPACK map a 32 MiB work buffer, which under
``mlockall(MCL_FUTURE)`` is faulted in and locked on the spot (~40-60 ms) -- in the
first control cycle, if nobody did it before.

Every option is reported ``applied (...)``, ``refused: <errno text>`` or ``not requested``:
nothing is skipped silently. The process-wide ones (FIFO, affinity, mlockall, slack)
apply to the calling thread/process at the moment of the call.
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import os
import struct
from dataclasses import dataclass
from typing import Iterator

PR_SET_TIMERSLACK = 29
MCL_CURRENT, MCL_FUTURE = 1, 2
FIFO_PRIORITY = 53           # openpilot's CTRL_HIGH: the control loop's priority
KERNEL_TIMER_SLACK_NS = 50_000
CPU_LATENCY_PATH = "/dev/cpu_dma_latency"   # PM QoS CPU latency request (int32, us)


@dataclass(frozen=True)
class RealtimeOptions:
    fifo: int | None = None          # SCHED_FIFO priority (1..99); None: SCHED_OTHER
    cpu: int | None = None           # pin to this CPU; None: any
    mlock: bool = False              # mlockall(MCL_CURRENT | MCL_FUTURE)
    timer_slack_ns: int | None = None
    gc_control: bool = True          # gc.freeze() + gc.disable() in the loop
    cpu_latency_us: int | None = None  # PM QoS CPU wake-up latency limit; None: the kernel's

    @classmethod
    def deployed(cls, cpu: int | None = None) -> "RealtimeOptions":
        """The full set a deployment uses: FIFO 53, pinned, locked, 1 ns slack, gc frozen."""
        last = max(os.sched_getaffinity(0)) if cpu is None else cpu
        return cls(fifo=FIFO_PRIORITY, cpu=last, mlock=True, timer_slack_ns=1, gc_control=True,
                   cpu_latency_us=0)


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL("libc.so.6", use_errno=True)


def _errno_text() -> str:
    e = ctypes.get_errno()
    return f"[Errno {e}] {os.strerror(e)}"


def warm_up() -> str:
    """Pay the numerical libraries' first-call costs now (start-up), not in a cycle."""
    import numpy as np

    np.linalg.inv(np.eye(2))    # LAPACK/OpenBLAS: maps its work buffer at the first call
    return "LAPACK work buffer mapped at start-up"


def _apply_fifo(prio: int | None) -> str:
    if prio is None:
        return "not requested (SCHED_OTHER)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        return f"applied (priority {prio})"
    except OSError as exc:
        return f"refused: {exc}"


def _apply_affinity(cpu: int | None) -> str:
    if cpu is None:
        return f"not requested (CPUs {sorted(os.sched_getaffinity(0))})"
    try:
        os.sched_setaffinity(0, {cpu})
        return f"applied (CPU {cpu})"
    except (OSError, ValueError) as exc:
        return f"refused: {exc}"


def _apply_mlock(mlock: bool) -> str:
    if not mlock:
        return "not requested (pages may fault in the loop)"
    try:
        if _libc().mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            return f"refused: {_errno_text()}"
        return "applied (MCL_CURRENT | MCL_FUTURE)"
    except OSError as exc:
        return f"refused: {exc}"


def _apply_timer_slack(ns: int | None) -> str:
    if ns is None:
        return f"not requested (kernel default, {KERNEL_TIMER_SLACK_NS // 1000} us)"
    try:
        if _libc().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) != 0:
            return f"refused: {_errno_text()}"
        return f"applied ({ns} ns)"
    except OSError as exc:
        return f"refused: {exc}"


_cpu_latency_request: list = []    # the open PM QoS file: the request holds while it is open


def _apply_cpu_latency(us: int | None, path: str = CPU_LATENCY_PATH) -> str:
    if us is None:
        return "not requested (idle CPUs may enter idle states)"
    try:
        f = open(path, "wb", buffering=0)
        f.write(struct.pack("i", us))
    except OSError as exc:
        return f"refused: {exc}"
    _cpu_latency_request.append(f)
    return f"applied ({us} us, {path} held open: idle CPUs poll)" if us == 0 else f"applied ({us} us, {path})"


def apply_realtime(opts: RealtimeOptions) -> dict[str, str]:
    """Apply ``opts`` to the calling process/thread; say for each what happened."""
    return {
        "warm_up": warm_up(),      # before mlockall: MCL_CURRENT locks it once
        "sched_fifo": _apply_fifo(opts.fifo),
        "cpu_affinity": _apply_affinity(opts.cpu),
        "mlockall": _apply_mlock(opts.mlock),
        "timer_slack": _apply_timer_slack(opts.timer_slack_ns),
        "cpu_latency": _apply_cpu_latency(opts.cpu_latency_us),
        "gc": ("frozen after start-up, disabled in the loop" if opts.gc_control
               else "not requested (enabled in the loop)"),
    }


@contextlib.contextmanager
def loop_gc(opts: RealtimeOptions) -> Iterator[None]:
    """The loop's garbage-collector discipline: collect and freeze what start-up left,
    then no collection until the loop ends (the loop allocates no cycles, so nothing
    accumulates that only a collection would free)."""
    if not opts.gc_control:
        yield
        return
    was = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was:
            gc.enable()


def add_realtime_arguments(parser: argparse.ArgumentParser, what: str = "the controller") -> None:
    o = parser.add_argument_group(f"real-time options (applied to {what}, each reported applied or refused)")
    o.add_argument("--realtime", action="store_true",
                   help=f"all of them: SCHED_FIFO {FIFO_PRIORITY}, pinned to the last CPU, mlockall, "
                        "1 ns timer slack, CPU wake-up latency 0 (PM QoS), gc frozen")
    o.add_argument("--fifo", type=int, default=None, metavar="PRIO", help="SCHED_FIFO at this priority (1-99)")
    o.add_argument("--pin", type=int, default=None, metavar="CPU", help="pin to this CPU")
    o.add_argument("--mlock", action="store_true", help="mlockall(MCL_CURRENT | MCL_FUTURE)")
    o.add_argument("--timer-slack", type=int, default=None, metavar="NS", help="prctl(PR_SET_TIMERSLACK) in ns")
    o.add_argument("--cpu-latency", type=int, default=None, metavar="US",
                   help="PM QoS CPU wake-up latency limit in us (/dev/cpu_dma_latency; 0: idle CPUs poll)")
    o.add_argument("--no-gc-control", action="store_true", help="leave the garbage collector on in the loop")


def options_from_args(args: argparse.Namespace) -> RealtimeOptions:
    """``--realtime`` gives the deployed set; single options override it."""
    if args.fifo is not None and not 1 <= args.fifo <= 99:
        raise ValueError(f"--fifo {args.fifo}: SCHED_FIFO priorities are 1..99")
    if args.pin is not None and args.pin not in os.sched_getaffinity(0):
        raise ValueError(f"--pin {args.pin}: this process may run on CPUs {sorted(os.sched_getaffinity(0))}")
    if args.timer_slack is not None and args.timer_slack < 1:
        raise ValueError(f"--timer-slack {args.timer_slack}: must be >= 1 ns")
    if args.cpu_latency is not None and not 0 <= args.cpu_latency <= 2_000_000_000:
        raise ValueError(f"--cpu-latency {args.cpu_latency}: must be >= 0 us")
    base = RealtimeOptions.deployed() if args.realtime else RealtimeOptions()
    return RealtimeOptions(
        fifo=args.fifo if args.fifo is not None else base.fifo,
        cpu=args.pin if args.pin is not None else base.cpu,
        mlock=args.mlock or base.mlock,
        timer_slack_ns=args.timer_slack if args.timer_slack is not None else base.timer_slack_ns,
        gc_control=not args.no_gc_control,
        cpu_latency_us=args.cpu_latency if args.cpu_latency is not None else base.cpu_latency_us)


def options_to_argv(opts: RealtimeOptions) -> list[str]:
    """The command-line options that give ``opts`` back through :func:`options_from_args`
    (how a parent hands its choice to a child process)."""
    argv: list[str] = []
    if opts.fifo is not None:
        argv += ["--fifo", str(opts.fifo)]
    if opts.cpu is not None:
        argv += ["--pin", str(opts.cpu)]
    if opts.mlock:
        argv += ["--mlock"]
    if opts.timer_slack_ns is not None:
        argv += ["--timer-slack", str(opts.timer_slack_ns)]
    if opts.cpu_latency_us is not None:
        argv += ["--cpu-latency", str(opts.cpu_latency_us)]
    if not opts.gc_control:
        argv += ["--no-gc-control"]
    return argv
