"""Runs a sweep on a Dask client: grid cases and boundary searches, nothing lost.

Cases are requested by the grid (all at once) and by the boundary searches (their
coarse scans at once, then one bisection step per onset as each result arrives).
Requested cases that differ only in the law are grouped into one task (with an
``off`` run as the reference path, see :mod:`tools.sweep.task`). Each task is a
Dask future; bisection steps get a higher priority, so a search moves on as soon
as its previous step is back, while independent searches run in parallel.

Every row is written to the store the moment its future completes (before anything
else is done with it). A case already finished - an ok row of an earlier run with
``--resume``, or a duplicate probe - is never run again; its stored row is used instead.
A stored error row is not a finished case: it is run again, and its new row replaces it.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

from tools.progress import Progress
from tools.sweep.boundary import BoundarySearch, coarse_amplitudes
from tools.sweep.case import Case, case_key, outcome_level
from tools.sweep.spec import SweepSpec, effective_laws
from tools.sweep.store import ResultStore
from tools.sweep.task import run_group

# Dask runs higher priorities first: a site's bisection steps outrank its own and later sites' scans
GRID_PRIORITY, BISECT_PRIORITY, SITE_PRIORITY_STEP = 1, 50, 100


def _bases(spec: SweepSpec):
    """Every (manoeuvre, speed, vehicle, calibration, mu, seed) as a Case template, speed
    outermost (the order boundary sites are searched in: the spec's speed order)."""
    for v, m, veh, cal, mu, seed in itertools.product(spec.speeds, spec.maneuvers, spec.vehicles,
                                                       spec.calibrations, spec.mu, spec.seeds):
        yield Case(maneuver=m, speed_mps=v, amplitude_deg=0.0, law="off", vehicle=veh, calibration=cal,
                   mu=mu, seed=seed, duration_s=spec.duration)


def grid_cases(spec: SweepSpec) -> list[Case]:
    laws = effective_laws(spec)
    return [replace(b, amplitude_deg=a, law=law) for b in _bases(spec) for a in spec.amplitudes for law in laws]


def boundary_searches(spec: SweepSpec) -> list[BoundarySearch]:
    if not spec.boundary:
        return []
    coarse = coarse_amplitudes(*spec.bracket, spec.coarse_points)
    return [BoundarySearch(replace(b, law=law), coarse, spec.tolerance)
            for b in _bases(spec) for law in effective_laws(spec)]


def group_by_twin(cases: list[Case], add_reference: bool = True) -> list[list[Case]]:
    """Cases that differ only in the law, as one task each; with ``add_reference`` a group with
    a closed-loop law and no ``off`` case gets one (the reference path; its row is stored too)."""
    groups: dict[Case, list[Case]] = {}
    for case in cases:
        groups.setdefault(case.with_law("off"), []).append(case)
    for twin, members in groups.items():
        if add_reference and any(c.law != "off" for c in members) and twin not in members:
            members.append(twin)
    return list(groups.values())


@dataclass
class SweepRun:
    """The state of one invocation. ``rows``: key -> row of every case this sweep used."""

    spec: SweepSpec
    store: ResultStore
    version: str
    progress: Progress
    rows: dict[str, dict] = field(default_factory=dict)
    ran: int = 0              # closed-loop runs made by this invocation
    reused: int = 0           # cases taken from the store
    engine_failures: list[str] = field(default_factory=list)
    searches: list[BoundarySearch] = field(default_factory=list)
    _waiting: dict[str, list] = field(default_factory=dict)   # key -> callbacks(row)
    _inflight_runs: int = 0

    def key(self, case: Case) -> str:
        return case_key(case, self.version)

    def request(self, cases: list[Case], waiter, priority: int, submit) -> None:
        """Make sure every case's row arrives at ``waiter(case, row)``: stored rows at once,
        pending ones when their task ends, the others in new grouped tasks."""
        to_run: list[Case] = []
        for case in cases:
            k = self.key(case)
            if k in self.rows:
                waiter(case, self.rows[k])
                continue
            if k in self.store:
                self.rows[k] = self.store.read_rows({k})[0]
                self.reused += 1
                waiter(case, self.rows[k])
                continue
            already = k in self._waiting
            if any(w is waiter for _, w in self._waiting.get(k, ())):
                continue       # this waiter already waits for k (a search re-asks for its other probe)
            self._waiting.setdefault(k, []).append((case, waiter))
            if not already:
                to_run.append(case)
        for members in group_by_twin(to_run, self.spec.reference_runs):
            for c in members:
                self._waiting.setdefault(self.key(c), [])   # incl. an added reference run
            submit([(c, self.key(c)) for c in members], priority)
            self._inflight_runs += len(members)

    def deliver(self, rows: list[dict]) -> None:
        """A task's rows: store each one now, then hand it to whoever waits for it."""
        for row in rows:
            k = row["case_key"]
            self.store.append(row)
            self.rows.setdefault(k, row)
            self.ran += 1
            self._inflight_runs -= 1
            self.progress.advance(note=_note(row))
            for case, waiter in self._waiting.pop(k, []):
                waiter(case, self.rows[k])


def _note(row: dict) -> str:
    return f"last: {row['maneuver']} {row['speed_mps']:g} m/s {row['amplitude_deg']:g} deg {row['law']}"


def run_sweep(spec: SweepSpec, client, store: ResultStore, version: str, progress: Progress) -> SweepRun:
    """Run every case of ``spec`` not yet in ``store``; returns the run's state."""
    from distributed import as_completed

    sw = SweepRun(spec, store, version, progress)
    sw.searches = searches = boundary_searches(spec)
    futures = as_completed()

    sizes: dict[str, int] = {}

    def submit(cases_keys, priority):
        fut = client.submit(run_group, cases_keys, version, priority=priority, pure=False)
        sizes[fut.key] = len(cases_keys)
        futures.add(fut)

    grid = grid_cases(spec)
    sw.request(grid, lambda case, row: None, GRID_PRIORITY, submit)

    def feed(search: BoundarySearch, priority: int):
        def waiter(case: Case, row: dict) -> None:
            search.observe(case.amplitude_deg, outcome_level(row))
            if search.coarse_done and not search.done:   # (the coarse probes are all requested up front)
                sw.request([search.case_at(a) for a in search.wanted()], waiter, priority, submit)
        return waiter

    # the coarse scans, site by site (a site = the searches that differ only in the law, whose
    # coarse probes share tasks): an earlier site's tasks, and its bisection steps above all,
    # go first, so sites complete one after another and a cut-short sweep has whole rows
    sites: dict[Case, list[BoundarySearch]] = {}
    for s in searches:
        sites.setdefault(s.base.with_law("off"), []).append(s)
    for i, members in enumerate(sites.values()):
        base_priority = -SITE_PRIORITY_STEP * i
        requests = [(s.case_at(a), w) for s in members for w in [feed(s, base_priority + BISECT_PRIORITY)]
                    for a in s.wanted()]
        _request_grouped(sw, requests, submit, base_priority)
    _update_total(sw, searches)
    for fut in futures:
        if fut.status == "finished":
            sw.deliver(fut.result())
        else:  # the engine lost the task (e.g. KilledWorker): not a case result, nothing stored
            exc = fut.exception()
            sw.engine_failures.append(f"{type(exc).__name__}: {exc}")
            sw._inflight_runs -= sizes.get(fut.key, 0)
        sizes.pop(fut.key, None)
        fut.release()
        _update_total(sw, searches)
    return sw


def _request_grouped(sw: SweepRun, requests: list[tuple[Case, object]], submit, priority: int) -> None:
    """Request many (case, waiter) pairs in one go so cases that differ only in law share a task."""
    pending: list[Case] = []
    waiters: dict[Case, list] = {}
    for case, w in requests:
        waiters.setdefault(case, []).append(w)
        pending.append(case)

    def fan_out(case: Case, row: dict) -> None:
        for w in waiters.get(case, []):
            w(case, row)
    sw.request(list(dict.fromkeys(pending)), fan_out, priority, submit)


def _update_total(sw: SweepRun, searches: list[BoundarySearch]) -> None:
    ahead = sum(s.steps_left() for s in searches if not s.done)
    sw.progress.total = max(sw.progress.done + sw._inflight_runs + ahead, 1)
