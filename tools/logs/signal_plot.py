"""``trike analyze --plot 'Imu.*,BrakeCmd.PressureDemand*'``: chosen signals against time.

Patterns are ``MESSAGE.SIGNAL`` with shell wildcards (``fnmatch``, case-sensitive) over the
DBC's names; a pattern that matches nothing is a usage error naming it. The signals are
recorded as bounded, evenly decimated series (:class:`tools.logs.streaming.Series`) of
their accepted frames, and drawn with one axis per unit (the DBC's unit; unitless signals
share one axis), time in seconds from the first frame of the log.
"""
from __future__ import annotations

import fnmatch
import os
from pathlib import Path

import numpy as np

from tools.logs.accumulator import Accumulator, FrameBatch, Timebase
from tools.logs.streaming import Series


def match_signals(contract, patterns: str) -> list[tuple[str, str]]:
    """``[(message, signal)]`` in DBC order matching the comma list ``patterns``."""
    pats = [p.strip() for p in patterns.split(",") if p.strip()]
    if not pats:
        raise ValueError("--plot: give at least one MESSAGE.SIGNAL pattern")
    names = [(m, s.name) for m, spec in contract.by_name.items() for s in spec.cantools_message.signals]
    out: list[tuple[str, str]] = []
    for p in pats:
        if "." not in p:
            raise ValueError(f"--plot: pattern {p!r} is not MESSAGE.SIGNAL (wildcards allowed, e.g. 'Imu.*')")
        hits = [ms for ms in names if fnmatch.fnmatchcase(f"{ms[0]}.{ms[1]}", p)]
        if not hits:
            raise ValueError(f"--plot: {p!r} matches no signal of the DBC")
        out.extend(h for h in hits if h not in out)
    return out


class SignalRecorder(Accumulator):
    """Bounded time series of the chosen signals."""

    def __init__(self, contract, chosen: list[tuple[str, str]]) -> None:
        self.contract = contract
        self.chosen = chosen
        self.series = {ms: Series(1) for ms in chosen}
        self.units = {(m, s): contract[m].cantools_message.get_signal_by_name(s).unit or "" for m, s in chosen}

    @classmethod
    def from_patterns(cls, contract, patterns: str) -> "SignalRecorder":
        return cls(contract, match_signals(contract, patterns))

    def feed(self, batch: FrameBatch) -> None:
        by_msg: dict[str, list[str]] = {}
        for m, s in self.chosen:
            by_msg.setdefault(m, []).append(s)
        for m, sigs in by_msg.items():
            r, vals = batch.signals(m, tuple(sigs))
            if r is None:
                continue
            t = batch.frames.ts_ns[r].astype(np.float64)
            for s in sigs:
                self.series[(m, s)].add(t, np.asarray(vals[s], np.float64))

    def report(self, time: Timebase) -> dict:
        return {}

    def write_png(self, path: str | os.PathLike, t0: int | None) -> str:
        """One axis per unit; returns the path written."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        units = list(dict.fromkeys(self.units.values()))
        fig, axes = plt.subplots(len(units), 1, figsize=(11, 2.6 * len(units) + 0.8), sharex=True, squeeze=False)
        for ax, unit in zip(axes[:, 0], units):
            for ms in self.chosen:
                if self.units[ms] != unit:
                    continue
                v = self.series[ms].values()
                label = f"{ms[0]}.{ms[1]}" + ("" if v.size else " (no frames)")
                ax.plot((v[:, 0] - (t0 or 0)) / 1e9 if v.size else [], v[:, 1] if v.size else [], lw=0.9, label=label)
            ax.set_ylabel(f"[{unit}]" if unit else "[-]")
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
        axes[-1, 0].set_xlabel("time from first frame [s]")
        fig.tight_layout()
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".part")
        try:
            fig.savefig(tmp, dpi=110, format="png")
            os.replace(tmp, p)
        finally:
            plt.close(fig)
            tmp.unlink(missing_ok=True)
        return str(p)
