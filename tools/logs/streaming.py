"""Streaming building blocks of the log analysis: bounded samples of a series and
intervals where a condition holds, fed chunk by chunk in file order."""
from __future__ import annotations

import math

import numpy as np

SAMPLE_CAP = 200_000          # points kept per series for percentiles and figures
MAX_INTERVALS = 10_000        # intervals kept per tracker (all are counted)


def percentile(x, q: float) -> float:
    """``np.percentile(x, q)`` (method 'linear') of a non-empty series, the same float:
    numpy's own virtual index ``(n - 1) q / 100`` and its interpolation (``_lerp``), without
    the masked-array probe of its ``np.unique`` (which imports numpy.ma, ~15 ms of start-up)."""
    x = np.asarray(x, np.float64).ravel()
    if np.isnan(x).any():
        return math.nan
    h = (x.size - 1) * np.float64(q / 100.0)
    lo = int(math.floor(h))
    hi = min(lo + 1, x.size - 1)
    part = np.partition(x, lo)       # one selection: the next order statistic is the least above it
    a, t = part[lo], h - lo
    b = part[hi:].min() if hi > lo else a
    d = b - a
    return float(b - d * (1 - t) if t >= 0.5 else a + d * t)

class Sample:
    """A bounded, evenly decimated sample of a series (keeps every ``stride``-th point;
    points may be rows of a 2-D array)."""

    def __init__(self, cap: int = SAMPLE_CAP, dtype=np.float64) -> None:
        self.cap = cap
        self.stride = 1
        self._phase = 0
        self.parts: list[np.ndarray] = []
        self.size = 0
        self.dtype = dtype

    def add(self, x: np.ndarray) -> None:
        if x.shape[0] == 0:
            return
        if self.stride > 1:
            start = (-self._phase) % self.stride
            self._phase = (self._phase + x.shape[0]) % self.stride
            x = x[start::self.stride]
        self.parts.append(np.asarray(x, self.dtype))
        self.size += x.shape[0]
        while self.size > self.cap:
            allv = self.values()[::2]
            self.parts = [allv]
            self.size = allv.shape[0]
            self.stride *= 2

    def values(self) -> np.ndarray:
        if len(self.parts) != 1:
            self.parts = [np.concatenate(self.parts)] if self.parts else [np.zeros(0, self.dtype)]
        return self.parts[0]


class Series(Sample):
    """(t, value...) rows decimated together (for figures)."""

    def __init__(self, ncols: int, cap: int = SAMPLE_CAP) -> None:
        super().__init__(cap)
        self.ncols = ncols

    def add(self, t: np.ndarray, *cols: np.ndarray) -> None:  # type: ignore[override]
        if t.size:
            super().add(np.column_stack([t, *cols]))

    def values(self) -> np.ndarray:
        v = super().values()
        return v.reshape(-1, self.ncols + 1)


class IntervalTracker:
    """Intervals where a condition holds, sample by sample, across chunks.

    ``feed(t, active, values)``: ``values`` are tracked as (max, min) per interval.
    An interval ends at the first sample where the condition no longer holds."""

    def __init__(self, names: tuple[str, ...] = (), cap: int = MAX_INTERVALS) -> None:
        self.names = names
        self.cap = cap
        self.open: dict | None = None
        self.closed: list[dict] = []
        self.count = 0

    def _new(self, t0: int) -> dict:
        d = {"start": t0, "end": None}
        for n in self.names:
            d[n] = [-math.inf, math.inf]
        return d

    def _run_extremes(self, vals: dict, runs: list[tuple[int, int]], n: int) -> dict:
        """Per tracked value, (max, min) over each run ``[s, e)`` of the samples: one
        ``reduceat`` per value and extreme (a run ends before a sample where the condition
        no longer holds, so the boundaries s0 < e0 < s1 < ... are increasing)."""
        bounds = np.array([x for run in runs for x in run], np.intp)
        if bounds[-1] == n:           # the last run reaches the end: reduceat's last segment does
            bounds = bounds[:-1]
        out = {}
        for name in self.names:
            v = vals[name]
            out[name] = (np.maximum.reduceat(v, bounds)[::2], np.minimum.reduceat(v, bounds)[::2])
        return out

    def _close(self, d: dict, t_end: int) -> None:
        d["end"] = t_end
        self.count += 1
        if len(self.closed) < self.cap:
            self.closed.append(d)

    def feed(self, t: np.ndarray, active: np.ndarray, vals: dict | None = None) -> None:
        n = t.size
        if n == 0:
            return
        vals = vals or {}
        a = active.astype(np.int8)
        prev = 1 if self.open is not None else 0
        edges = np.diff(np.concatenate(([prev], a, [0])))
        starts = np.flatnonzero(edges == 1).tolist()
        ends = np.flatnonzero(edges == -1).tolist()
        # runs: (start index, end index exclusive); the first continues the open interval if prev
        runs = ([(0, ends.pop(0))] if prev else []) + list(zip(starts, ends))
        if not runs:
            return
        ext = self._run_extremes(vals, runs, n) if self.names else {}
        for k, (s, e) in enumerate(runs):
            d = self.open if (prev and k == 0) else self._new(int(t[s]))
            for name, (mx, mn) in ext.items():
                d[name][0] = max(d[name][0], float(mx[k]))
                d[name][1] = min(d[name][1], float(mn[k]))
            if e < n:
                self._close(d, int(t[e]))
                self.open = None
            else:
                d["last"] = int(t[n - 1])    # last sample where the condition held
                self.open = d

    def intervals(self, t_last: int | None) -> list[dict]:
        out = list(self.closed)
        if self.open is not None:
            d = dict(self.open)
            d["end"] = t_last
            d["open"] = True
            out.append(d)
        return out
