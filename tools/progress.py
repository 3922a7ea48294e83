"""One progress convention for every long-running command.

* stderr is a TTY: one bar redrawn in place (``\\r``), ``done/total``, rate and ETA;
* stderr is not a TTY (CI logs, pipes): a plain line at most every ``interval`` seconds,
  never a ``\\r``, so a log gets readable lines instead of one endless one;
* ``quiet=True`` (the commands' ``--quiet``): nothing at all.

Progress goes to stderr only, so ``--json`` on stdout stays one clean object.

    with Progress("sweep", total=len(cases), quiet=args.quiet) as bar:
        for case in cases:
            run(case)
            bar.advance()
"""
from __future__ import annotations

import sys
import time
from typing import TextIO


def _fmt_duration(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes, s = divmod(int(seconds + 0.5), 60)
    if minutes < 60:
        return f"{minutes} min {s:02d} s"
    h, m = divmod(minutes, 60)
    return f"{h} h {m:02d} min"


class Progress:
    """Progress of ``total`` units of work (``total=None``: count only, no ETA)."""

    BAR_WIDTH = 24

    def __init__(self, what: str, total: int | None = None, *, unit: str = "cases",
                 quiet: bool = False, stream: TextIO | None = None, interval: float = 5.0,
                 clock=time.monotonic) -> None:
        self.what, self.total, self.unit = what, total, unit
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval if not self.tty else 0.1
        self._clock = clock
        self.done = 0
        self._t0 = clock()
        self._last = -float("inf")
        self._drawn = False
        self._shown = 0             # ``done`` of the last line written

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def advance(self, n: int = 1, note: str = "") -> None:
        self.done += n
        now = self._clock()
        finished = self.total is not None and self.done >= self.total
        if now - self._last >= self.interval or finished:
            self._last = now
            self._emit(self.line(now, note))

    def line(self, now: float | None = None, note: str = "") -> str:
        """The status text (without the bar on a non-TTY)."""
        now = self._clock() if now is None else now
        elapsed = now - self._t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        parts = [f"{self.what}:"]
        if self.total:
            frac = min(1.0, self.done / self.total)
            if self.tty:
                fill = int(round(frac * self.BAR_WIDTH))
                parts.append("[" + "#" * fill + "." * (self.BAR_WIDTH - fill) + "]")
            parts.append(f"{self.done}/{self.total} {self.unit} ({100 * frac:.0f} %)")
        else:
            parts.append(f"{self.done} {self.unit}")
        parts.append(f"{rate:.3g}/s" if rate < 10 else f"{rate:.0f}/s")
        if self.total and rate > 0 and self.done < self.total:
            parts.append(f"ETA {_fmt_duration((self.total - self.done) / rate)}")
        parts.append(f"elapsed {_fmt_duration(elapsed)}")
        if note:
            parts.append(note)
        return " ".join(parts)

    def message(self, text: str) -> None:
        """A line of its own (a warning, a phase change) that does not garble the bar."""
        if self.quiet:
            return
        if self.tty and self._drawn:
            self.stream.write("\n")
            self._drawn = False
        self.stream.write(text + "\n")
        self.stream.flush()

    def _emit(self, text: str) -> None:
        if self.quiet:
            return
        if self.tty:
            self.stream.write("\r\x1b[K" + text)
            self._drawn = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self._shown = self.done

    def close(self) -> None:
        """Ends the progress; the final count is shown when the last line was older (a
        count-only progress, or work that ended between two intervals)."""
        if self.quiet:
            return
        if self.done != self._shown:
            self._emit(self.line())
        if self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
