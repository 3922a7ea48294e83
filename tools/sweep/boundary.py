"""Lift-onset and rollover-onset amplitudes of one (manoeuvre, speed, law, vehicle, mu, seed).

Each run has an outcome level: 0 all wheels down, 1 a wheel lifted, 2 rolled over
(:func:`tools.sweep.case.outcome_level`). The *lift onset* is the smallest amplitude
with level >= 1, the *rollover onset* the smallest with level 2.

The outcome need not be monotonic in amplitude (a law can fail at 5 deg and hold at
6 deg), so the search first scans the bracket coarsely - ``n`` amplitudes in
geometric progression, equal relative steps, since onsets scale with the amplitude -
then bisects between the last coarse amplitude without the event and the first one
with it, down to ``tolerance``. Every later coarse amplitude without the event is
reported as non-monotonic. Every observation narrows both bisections (a probe of the
lift search that rolls over is also a rollover observation).

The search is a pure state machine: :meth:`BoundarySearch.wanted` says which
amplitudes it needs next, :meth:`BoundarySearch.observe` takes an outcome; the engine
runs the cases (in parallel, across searches) and feeds the results back.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from tools.sweep.case import Case

AMPLITUDE_DECIMALS = 4   # amplitudes are rounded so equal probes get equal case keys


def coarse_amplitudes(lo: float, hi: float, n: int) -> tuple[float, ...]:
    """``n`` amplitudes from ``lo`` to ``hi`` (both included) at a constant ratio."""
    r = (hi / lo) ** (1.0 / (n - 1))
    return tuple(round(lo * r ** i, AMPLITUDE_DECIMALS) for i in range(n - 1)) + (round(hi, AMPLITUDE_DECIMALS),)


@dataclass
class Onset:
    """One threshold's search: level >= ``level`` is "the event"."""

    name: str
    level: int
    lo: float | None = None       # largest amplitude known without the event (inside the bracket)
    hi: float | None = None       # smallest amplitude known with it
    state: str = "coarse"         # coarse -> bisect -> done
    onset: float | None = None
    nonmonotonic: list[float] = field(default_factory=list)
    note: str = ""

    def start(self, coarse: tuple[float, ...], levels: dict[float, int | None], tol: float) -> None:
        seq = [(a, levels[a]) for a in coarse if levels[a] is not None]
        errors = [a for a in coarse if levels[a] is None]
        if errors:
            self.note = f"error rows at {', '.join(f'{a:g}' for a in errors)} deg (skipped)"
        first = next((i for i, (_, lv) in enumerate(seq) if lv >= self.level), None)
        self.state = "done"
        if first is None:
            self.note = self.note or f"no {self.name} up to {coarse[-1]:g} deg"
            return
        self.nonmonotonic = [a for a, lv in seq[first + 1:] if lv < self.level]
        if first == 0:
            self.note = f"{self.name} already at {seq[0][0]:g} deg, the bracket's low end"
            return
        self.lo, self.hi = seq[first - 1][0], seq[first][0]
        self.state = "bisect"
        self._maybe_done(tol)

    def next_amplitude(self) -> float | None:
        if self.state != "bisect":
            return None
        return round(0.5 * (self.lo + self.hi), AMPLITUDE_DECIMALS)

    def observe(self, a: float, level: int | None, tol: float) -> None:
        if self.state != "bisect" or not self.lo < a < self.hi:
            return
        if level is None:
            self.state, self.note = "done", f"error row at {a:g} deg: bisection stopped in [{self.lo:g}, {self.hi:g}]"
            return
        if level >= self.level:
            self.hi = a
        else:
            self.lo = a
        self._maybe_done(tol)

    def _maybe_done(self, tol: float) -> None:
        if self.hi - self.lo <= tol + 1e-9:
            self.state, self.onset = "done", self.hi

    def steps_left(self, tol: float, coarse_gap: float) -> int:
        width = {"coarse": coarse_gap, "bisect": (self.hi or 0) - (self.lo or 0)}.get(self.state, 0.0)
        return max(0, math.ceil(math.log2(width / tol))) if width > tol else 0


class BoundarySearch:
    """Both onsets for one ``base`` case (its amplitude is ignored)."""

    def __init__(self, base: Case, coarse: tuple[float, ...], tolerance: float) -> None:
        self.base, self.coarse, self.tol = base, coarse, tolerance
        self.levels: dict[float, int | None] = {}
        self.onsets = (Onset("lift", 1), Onset("rollover", 2))

    def case_at(self, a: float) -> Case:
        return replace(self.base, amplitude_deg=a)

    @property
    def coarse_done(self) -> bool:
        return all(a in self.levels for a in self.coarse)

    @property
    def done(self) -> bool:
        return all(o.state == "done" for o in self.onsets)

    def wanted(self) -> list[float]:
        """Amplitudes whose outcome the search needs now (not yet observed)."""
        if not self.coarse_done:
            return [a for a in self.coarse if a not in self.levels]
        amps = {o.next_amplitude() for o in self.onsets} - {None}
        return sorted(a for a in amps if a not in self.levels)

    def observe(self, a: float, level: int | None) -> None:
        was_coarse = not self.coarse_done
        self.levels[a] = level
        if was_coarse:
            if self.coarse_done:
                for o in self.onsets:
                    o.start(self.coarse, self.levels, self.tol)
                # outcomes already known inside the new brackets (e.g. from a resumed store)
                for b in sorted(self.levels):
                    for o in self.onsets:
                        o.observe(b, self.levels[b], self.tol)
            return
        for o in self.onsets:
            o.observe(a, level, self.tol)

    def steps_left(self) -> int:
        gaps = sorted(b - a for a, b in zip(self.coarse, self.coarse[1:]))
        gap = gaps[len(gaps) // 2] if gaps else 0.0     # a typical coarse step (estimate only)
        pending = 0 if self.coarse_done else sum(a not in self.levels for a in self.coarse)
        return pending + sum(o.steps_left(self.tol, gap) for o in self.onsets)

    def result(self) -> dict:
        b = self.base
        lift, roll = self.onsets
        notes = [f"{o.name}: {o.note}" for o in self.onsets if o.note]
        notes += [f"{o.name}: non-monotonic, no {o.name} at {', '.join(f'{a:g}' for a in o.nonmonotonic)} deg "
                  f"above the onset" for o in self.onsets if o.nonmonotonic]
        return {
            "maneuver": b.maneuver, "speed_mps": b.speed_mps, "law": b.law, "vehicle": b.vehicle,
            "mu": b.mu, "seed": b.seed,
            "lift_onset_deg": lift.onset, "rollover_onset_deg": roll.onset,
            "calibration": b.calibration,
            "lift_bracket_deg": [lift.lo, lift.hi] if lift.lo is not None else None,
            "rollover_bracket_deg": [roll.lo, roll.hi] if roll.lo is not None else None,
            "nonmonotonic": bool(lift.nonmonotonic or roll.nonmonotonic),
            "notes": notes,
            "probes": len(self.levels),
        }
