"""The generic edge checks every ``trike`` subcommand shares: one place, one wording.

- argparse value types: :func:`positive`, :func:`non_negative`, :func:`finite`,
  :func:`in_range` reject NaN, inf and out-of-range numbers as usage errors (exit 2)
  naming the option;
- paths: :func:`input_file` (exists, a regular file, readable), :func:`output_file`
  (not a directory, its parent a directory or creatable), :func:`output_dir` (not an
  existing file, no file on the way);
- :func:`atomic_output`: an output file appears whole or not at all (no partial output
  after a failure);
- :func:`exit_code_for`: the one mapping of an exception to ``(exit status, line)``
  that :func:`tools.cli.main` applies: 2 for usage errors (bad option, bad file given
  on the command line), 1 for runtime failures (bus, corrupt data, a node that died),
  ``None`` for a real bug (the traceback is then kept).
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import gzip
import math
import os
import zlib
from pathlib import Path
from typing import Callable, Iterator


class UsageError(ValueError):
    """The command line is wrong: exit 2."""


class RunFailure(RuntimeError):
    """The command could not do its work although the command line was fine: exit 1."""


# ------------------------------------------------------------------ numbers
def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def in_range(lo: float, hi: float, unit: str = "", lo_open: bool = False, hi_open: bool = False,
             kind: type = float) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in ``[lo, hi]`` (open ends as flagged)."""
    u = f" {unit}" if unit else ""
    text = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}{u}"

    def parse(s: str) -> float:
        x = _number(s)
        if kind is int:
            if not x.is_integer():
                raise argparse.ArgumentTypeError(f"{s!r} is not an integer")
            x = int(x)
        if not math.isfinite(x) or x < lo or x > hi or (lo_open and x == lo) or (hi_open and x == hi):
            raise argparse.ArgumentTypeError(f"{s} is outside {text}")
        return x
    parse.__name__ = "number"          # argparse names the type in its messages
    return parse


def positive(unit: str = "", hi: float = math.inf) -> Callable[[str], float]:
    """A finite number > 0 (and <= ``hi``)."""
    return in_range(0.0, hi if math.isfinite(hi) else 1e300, unit, lo_open=True)


def non_negative(unit: str = "") -> Callable[[str], float]:
    return in_range(0.0, 1e300, unit)


def finite(unit: str = "") -> Callable[[str], float]:
    return in_range(-1e300, 1e300, unit)


def law_list(text: str) -> list[str]:
    """Comma-separated control-law names, each one the firmware knows (ValueError names the first that is not)."""
    from firmware_py.control_laws import LAW_NAMES    # late: --help needs no firmware
    laws = [x.strip() for x in text.split(",")]
    bad = [x for x in laws if x not in LAW_NAMES]
    if bad:
        raise ValueError(f"unknown law {bad[0]!r}; choose from {', '.join(LAW_NAMES)}")
    return laws


def laws_or_none(text: str, prog: str) -> list[str] | None:
    """:func:`law_list` for a script's ``main``: None after one line on stderr (its exit is 2)."""
    import sys
    try:
        return law_list(text)
    except ValueError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None


# -------------------------------------------------------------------- paths
def input_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a readable regular file, else :class:`UsageError` naming ``what``."""
    p = Path(path)
    if not p.exists():
        raise UsageError(f"{what} {p}: no such file")
    if p.is_dir():
        raise UsageError(f"{what} {p}: is a directory, not a file")
    if not os.access(p, os.R_OK):
        raise UsageError(f"{what} {p}: not readable (permission denied)")
    return p


def _parent_ok(p: Path, what: str) -> None:
    for parent in [p.parent, *p.parent.parents]:
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"{what} {p}: {parent} is a file, not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise UsageError(f"{what} {p}: {parent} is not writable")
            return


def output_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a file we may (over)write; its missing parents will be created."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{what} {p}: is a directory; give a file name")
    if p.exists() and not os.access(p, os.W_OK):
        raise UsageError(f"{what} {p}: not writable")
    _parent_ok(p, what)
    return p


def output_dir(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a directory we may create or write into."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{what} {p}: is an existing file, not a directory")
    if p.is_dir():
        if not os.access(p, os.W_OK | os.X_OK):
            raise UsageError(f"{what} {p}: not writable")
        return p
    _parent_ok(p, what)
    return p


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed into place only when the
    block succeeds, so a failure (or Ctrl-C) leaves no partial file behind."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    import tempfile     # here: most commands never write a file
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part" + "".join(p.suffixes), dir=p.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# -------------------------------------------------------- notices after success
_NOTICES: list[str] = []


def notice_after_success(line: str) -> None:
    """A line for stderr once the command has succeeded (``tools.cli.main`` prints it at
    the end): a command that fails prints its one error line and nothing else."""
    if line not in _NOTICES:
        _NOTICES.append(line)


def take_notices() -> list[str]:
    """The pending notices, cleared."""
    out = list(_NOTICES)
    _NOTICES.clear()
    return out


# -------------------------------------------------------- exception -> exit
_BUS_ERRNOS = {errno.EAFNOSUPPORT, errno.ENODEV, errno.ENXIO, errno.ENETDOWN, errno.EPROTONOSUPPORT}


def _bus_errors() -> tuple[type, ...]:
    import can

    from dbc.bus import BusUnavailable
    return (can.CanError, can.CanInterfaceNotImplementedError, BusUnavailable)


def exit_code_for(exc: BaseException, source: object = None) -> tuple[int, str] | None:
    """(exit status, one line) for an expected failure, ``None`` for a bug. ``source`` is
    the input being read (the command's log), named when its content is what failed."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    where = f"{source}: " if source is not None else ""
    if isinstance(exc, UsageError):
        return 2, text
    if isinstance(exc, RunFailure):
        return 1, text
    if isinstance(exc, _bus_errors()):       # a well-formed bus that cannot be opened or used here
        return 1, text if text.startswith("cannot open the bus") else f"bus: {text}"
    if isinstance(exc, OSError) and exc.errno in _BUS_ERRNOS and not exc.filename:
        return 1, f"bus: {text} (does this kernel have SocketCAN? try --interface virtual or `trike vcan-vm`)"
    if type(exc).__module__.startswith("can.io"):          # python-can's log readers
        return 1, f"{where}cannot read the log: {text}"
    if isinstance(exc, (gzip.BadGzipFile, zlib.error, EOFError)):
        return 1, f"{where}corrupt or truncated: {text}"
    if isinstance(exc, UnicodeDecodeError):
        return 2, f"{where}a text file holds binary data ({text})"
    if isinstance(exc, (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)):
        return 2, f"{exc.strerror or text}: {exc.filename}" if exc.filename else text
    if isinstance(exc, ValueError):   # configuration and value errors (ParamError, ...)
        return 2, text
    if isinstance(exc, OSError):
        return 1, text
    return None
