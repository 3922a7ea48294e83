"""How the bench runs its plant process: an ordinary process, given its wake-ups.

The plant stays ``SCHED_OTHER`` (issue 14: only the RCU is a real-time process), but the
bench chooses how it competes with the CPU hogs beside it. On a real bench the plant is
the HIL simulator, a machine of its own; here it shares two cores with the load that is
meant for the RCU. So the bench gives it, from outside (as ``renice`` / ``chrt`` would,
to the process's main thread before it starts any other), each reported ``applied``,
``refused: <errno>`` or ``not requested``:

- a nice value (``setpriority``): its CFS weight against the hogs' nice 0 (-20, the
  strongest an ordinary process can have: about 87x theirs), so it gets the CPU when it
  wakes (measured beside 2 hogs, paired runs: wake-up lateness p90 2-5 ms at -20 against
  7 ms to far worse at -10, on a loaded machine);
- a requested EEVDF slice (``sched_setattr`` with ``sched_runtime`` for
  SCHED_OTHER, Linux >= 6.12): a task with a shorter slice than the running one may
  pre-empt it at wake-up instead of waiting for its slice to end (the hogs' is the
  default, a few ms);
- timer slack (``/proc/<pid>/timerslack_ns``): the kernel's default lets a sleep end up
  to 50 us late to batch wake-ups.

None of these makes it real-time: it can still be pre-empted by anything, and it is.
"""
from __future__ import annotations

import ctypes
import os
import struct
from dataclasses import dataclass
from pathlib import Path

SYS_SCHED_SETATTR, SYS_SCHED_GETATTR = 314, 315   # x86_64
SCHED_ATTR_SIZE = 48                             # SCHED_ATTR_SIZE_VER0
SLICE_MIN_US, SLICE_MAX_US = 100, 100_000        # the kernel clamps a requested slice to this range


@dataclass(frozen=True)
class PlantPriority:
    nice: int | None = -20
    slice_us: int | None = SLICE_MIN_US
    timer_slack_ns: int | None = 1

    @classmethod
    def none(cls) -> "PlantPriority":
        return cls(None, None, None)

    @classmethod
    def named(cls, name: str) -> "PlantPriority":
        """One of ``PRESETS``: ``bench`` (all three), ``nice`` (nice -20 and the timer slack),
        ``slice`` (the 100 us slice and the timer slack), ``none``."""
        return PRESETS[name]


PRESETS = {"bench": PlantPriority(), "nice": PlantPriority(slice_us=None), "slice": PlantPriority(nice=None),
           "none": PlantPriority.none()}


def _nice_of(pid: int) -> int | None:
    try:
        return os.getpriority(os.PRIO_PROCESS, pid)
    except OSError:
        return None


def _apply_nice(pid: int, nice: int | None) -> str:
    if nice is None:
        return f"not requested (nice {_nice_of(pid)})"
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
        return f"applied (nice {_nice_of(pid)})"
    except OSError as exc:
        return f"refused: {exc}"


def _apply_slice(pid: int, slice_us: int | None, nice: int) -> str:
    if slice_us is None:
        return "not requested (the kernel's default slice)"
    libc = ctypes.CDLL(None, use_errno=True)
    attr = ctypes.create_string_buffer(struct.pack("IIQiIQQQ", SCHED_ATTR_SIZE, os.SCHED_OTHER, 0, nice, 0,
                                                   slice_us * 1000, 0, 0))
    if libc.syscall(SYS_SCHED_SETATTR, pid, attr, 0) != 0:
        e = ctypes.get_errno()
        return f"refused: [Errno {e}] {os.strerror(e)}"
    out = ctypes.create_string_buffer(SCHED_ATTR_SIZE)
    if libc.syscall(SYS_SCHED_GETATTR, pid, out, SCHED_ATTR_SIZE, 0) != 0:
        return f"applied ({slice_us} us requested; not read back)"
    got = struct.unpack("IIQiIQQQ", out.raw)[5]
    return f"applied (slice {got / 1000:g} us)"


def _apply_timer_slack(pid: int, ns: int | None) -> str:
    path = Path(f"/proc/{pid}/timerslack_ns")
    if ns is None:
        return "not requested (kernel default, 50 us)"
    try:
        path.write_text(str(ns))
        return f"applied ({path.read_text().strip()} ns)"
    except OSError as exc:
        return f"refused: {exc}"


def apply_plant_priority(pid: int, prio: PlantPriority) -> dict[str, str]:
    """Apply ``prio`` to process ``pid`` (its main thread, inherited by any it starts)."""
    nice = _apply_nice(pid, prio.nice)
    current = _nice_of(pid) or 0
    return {"policy": "SCHED_OTHER (an ordinary process, any CPU)", "nice": nice,
            "slice": _apply_slice(pid, prio.slice_us, current), "timer_slack": _apply_timer_slack(pid, prio.timer_slack_ns)}
