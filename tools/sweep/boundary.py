"""Lift-onset and rollover-onset amplitudes of one (manoeuvre, speed, law, vehicle, mu, seed).

Each run has an outcome level: 0 all wheels down, 1 a wheel lifted, 2 rolled over
(:func:`tools.sweep.case.outcome_level`). The *lift onset* is the smallest amplitude
with level >= 1, the *rollover onset* the smallest with level 2.

The outcome need not be monotonic in amplitude (a law can fail at 5 deg and hold at
6 deg), so the search first scans the bracket coarsely - ``n`` amplitudes in
geometric progression, equal relative steps, since onsets scale with the amplitude -
then bisects between the last coarse amplitude without the event and the first one
with it, down to ``tolerance``. Every observation narrows both bisections (a probe of the
lift search that rolls over is also a rollover observation), and one *below* a bracket
that shows the event moves the bracket down to it: the onset is the smallest amplitude
known with the event, whichever search probed it (on a wet road the lift search can meet
a rollover under a coarse amplitude that only lifts). Every amplitude above the onset
observed without the event is reported as non-monotonic.

Between the lift onset and the rollover bracket the search also probes at steps of at
most ``REFINE_RATIO``: there a trike may tip or slide by a knife-edge (measured: a wet
fishhook that rolls over from 2.80 deg, only lifts at 3.20-3.30 and rolls over again from
3.35), and a coarse point that happens to land in such a lift-only pocket would otherwise
put the rollover onset at the pocket's upper edge.

The search is a pure state machine: :meth:`BoundarySearch.wanted` says which
amplitudes it needs next, :meth:`BoundarySearch.observe` takes an outcome; the engine
runs the cases (in parallel, across searches) and feeds the results back. It asks in
rounds (the coarse scan; then both bisection steps and the refinement together): a round
is asked only when the last one is all observed, so the probes, and the onsets, depend
on the outcomes alone, never on the order in which the workers return them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from tools.sweep.case import Case

AMPLITUDE_DECIMALS = 4   # amplitudes are rounded so equal probes get equal case keys
REFINE_RATIO = 1.1       # probe spacing between the lift onset and the rollover bracket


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
    note: str = ""
    coarse_lo: float | None = None   # ``lo`` as the coarse scan left it (fixed: the refinement's end)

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
        if first == 0:
            self.hi = seq[0][0]
            self.note = f"{self.name} already at {seq[0][0]:g} deg, the bracket's low end"
            return
        self.lo, self.hi = seq[first - 1][0], seq[first][0]
        self.coarse_lo, self.state = self.lo, "bisect"
        self._maybe_done(tol)

    def next_amplitude(self) -> float | None:
        if self.state != "bisect":
            return None
        return round(0.5 * (self.lo + self.hi), AMPLITUDE_DECIMALS)

    def observe(self, a: float, level: int | None, tol: float, levels: dict[float, int | None]) -> None:
        event = level is not None and level >= self.level
        inside = self.state == "bisect" and self.lo < a < self.hi
        if event and not inside and (self.hi is None or a < self.hi):
            self._move_below(a, levels, tol)
        elif inside:
            self._narrow(a, level, tol)

    def _narrow(self, a: float, level: int | None, tol: float) -> None:
        if level is None:
            self.state, self.note = "done", f"error row at {a:g} deg: bisection stopped in [{self.lo:g}, {self.hi:g}]"
            return
        if level >= self.level:
            self.hi = a
        else:
            self.lo = a
        self._maybe_done(tol)

    def _move_below(self, a: float, levels: dict[float, int | None], tol: float) -> None:
        """The event at ``a``, below the bracket: the onset is at most ``a``; bisect
        again from the largest amplitude under it known without the event (and every
        outcome already known inside the new bracket)."""
        below = [b for b, lv in levels.items() if b < a and lv is not None and lv < self.level]
        self.hi, self.onset = a, None
        if self.note.startswith(f"no {self.name}"):
            self.note = ""
        if not below:
            self.lo, self.state = None, "done"
            self.note = f"{self.name} already at {a:g} deg, the lowest amplitude run"
            return
        self.lo, self.state = max(below), "bisect"
        self._maybe_done(tol)
        for b in sorted(levels):
            if self.state == "bisect" and self.lo < b < self.hi:
                self._narrow(b, levels[b], tol)

    def non_monotonic(self, levels: dict[float, int | None]) -> list[float]:
        """Amplitudes above the onset observed without the event."""
        if self.hi is None:
            return []
        return sorted(b for b, lv in levels.items() if b > self.hi and lv is not None and lv < self.level)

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
        self.refine: tuple[float, ...] | None = None   # fixed once the lift onset is known
        self.asked: set[float] = set()

    def case_at(self, a: float) -> Case:
        return replace(self.base, amplitude_deg=a)

    @property
    def coarse_done(self) -> bool:
        return all(a in self.levels for a in self.coarse)

    @property
    def done(self) -> bool:
        return all(o.state == "done" for o in self.onsets) and not self._refine_pending()

    def wanted(self) -> list[float]:
        """The next round of amplitudes to run: empty while the last round is outstanding."""
        if any(a not in self.levels for a in self.asked):
            return []
        if not self.coarse_done:
            amps = set(self.coarse)
        else:
            amps = ({o.next_amplitude() for o in self.onsets} - {None}) | set(self._refine_pending())
        new = sorted(a for a in amps if a not in self.levels)
        self.asked.update(new)
        return new

    def _refine_pending(self) -> list[float]:
        roll = self.onsets[1]
        return [a for a in self.refine or () if a not in self.levels and (roll.hi is None or a < roll.hi)]

    def _plan_refinement(self) -> None:
        """Once the lift onset is known: amplitudes at most ``REFINE_RATIO`` apart from it
        up to the lower end of the coarse scan's rollover bracket (none without one). Both
        ends are fixed by then, whatever order the outcomes came in."""
        lift, roll = self.onsets
        if self.refine is not None or lift.state != "done":
            return
        self.refine = ()
        end = roll.coarse_lo
        if lift.onset is None or end is None or end <= lift.onset * REFINE_RATIO:
            return
        n = math.ceil(math.log(end / lift.onset) / math.log(REFINE_RATIO))
        r = (end / lift.onset) ** (1.0 / n)
        self.refine = tuple(round(lift.onset * r ** i, AMPLITUDE_DECIMALS) for i in range(1, n))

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
                        o.observe(b, self.levels[b], self.tol, self.levels)
                self._plan_refinement()
            return
        for o in self.onsets:
            o.observe(a, level, self.tol, self.levels)
        self._plan_refinement()

    def steps_left(self) -> int:
        gaps = sorted(b - a for a, b in zip(self.coarse, self.coarse[1:]))
        gap = gaps[len(gaps) // 2] if gaps else 0.0     # a typical coarse step (estimate only)
        pending = 0 if self.coarse_done else sum(a not in self.levels for a in self.coarse)
        refine = len(self._refine_pending()) if self.refine is not None else 4   # (a typical refinement)
        return pending + refine + sum(o.steps_left(self.tol, gap) for o in self.onsets)

    def result(self) -> dict:
        b = self.base
        lift, roll = self.onsets
        above = {o.name: o.non_monotonic(self.levels) for o in self.onsets}
        notes = [f"{o.name}: {o.note}" for o in self.onsets if o.note]
        notes += [f"{name}: non-monotonic, no {name} at {', '.join(f'{a:g}' for a in amps)} deg "
                  f"above the onset" for name, amps in above.items() if amps]
        return {
            "maneuver": b.maneuver, "speed_mps": b.speed_mps, "law": b.law, "vehicle": b.vehicle,
            "mu": b.mu, "seed": b.seed,
            "lift_onset_deg": lift.onset, "rollover_onset_deg": roll.onset,
            "calibration": b.calibration,
            "lift_bracket_deg": [lift.lo, lift.hi] if lift.lo is not None else None,
            "rollover_bracket_deg": [roll.lo, roll.hi] if roll.lo is not None else None,
            "nonmonotonic": any(above.values()),
            "notes": notes,
            "probes": len(self.levels),
        }
