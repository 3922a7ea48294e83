"""The engine on a real (in-process) Dask cluster: rows equal `trike sim`'s, errors become
rows (and --resume runs them again), --resume runs no finished case twice, boundary mode gives the table."""
from dataclasses import replace

import pyarrow.parquet as pq
import pytest
from distributed import Client

from tools.bench.closed_loop import run_with_reference
from tools.sweep import task
from tools.sweep.case import Case
from tools.sweep.cluster import local_cluster
from tools.sweep.session import run_session
from tools.sweep.spec import build_spec
from tools.sweep.store import ResultStore


@pytest.fixture(scope="module")
def client():
    # threads in this process, so monkeypatching reaches the workers; the scheduler and
    # the worker protocol are Dask's own
    with local_cluster(2, processes=False) as cl:
        with Client(cl) as c:
            yield c


def test_rows_match_trike_sim_and_a_raising_case_is_an_error_row(client, tmp_path, monkeypatch):
    real = task._run_one

    def flaky(case, reference):
        if case.law == "threshold" and case.amplitude_deg == 3.0:
            raise RuntimeError("injected failure")
        return real(case, reference)
    monkeypatch.setattr(task, "_run_one", flaky)
    spec = build_spec({"maneuvers": "dlc", "speeds": "13.9", "amplitudes": "3.0,3.5", "laws": "off,threshold",
                       "duration": "2.5"})
    store = ResultStore(tmp_path)
    res = run_session(spec, store, client=client, quiet=True)
    assert res["cases"] == 4 and res["cases_run"] == 4 and res["complete"]
    assert [e["error"] for e in res["errors"]] == ["RuntimeError: injected failure"]
    rows = {(r["law"], r["amplitude_deg"]): r for r in ResultStore(tmp_path).read_rows()}
    assert rows[("threshold", 3.0)]["status"] == "error"
    # every summary key of `trike sim --json`, with the same values (same config, same seed)
    cfg = Case("dlc", 13.9, 3.5, "threshold", duration_s=2.5).sim_config()
    sim, _ = run_with_reference(cfg)
    for k, v in sim.metrics.items():
        assert rows[("threshold", 3.5)][k] == v, k
    assert (tmp_path / "sweep.json").is_file() and (tmp_path / "heatmap_brake_work.png").is_file()

    # an error row is not a finished case: --resume runs it again (with its off twin, the
    # reference path; that row is already stored and is not written twice) and the new row
    # replaces the error row: still one row per case
    monkeypatch.setattr(task, "_run_one", real)
    assert ResultStore(tmp_path).error_keys == {rows[("threshold", 3.0)]["case_key"]}
    again = run_session(spec, ResultStore(tmp_path), client=client, quiet=True)
    assert again["cases_reused"] == 3 and again["cases_run"] == 2 and again["errors"] == []
    assert again["complete"] and again["cases"] == 4
    parts = sorted((tmp_path / "parts").glob("*.parquet"))
    stored = ResultStore(tmp_path).read_rows()
    assert len(parts) == 4 and len({r["case_key"] for r in stored}) == 4
    assert all(r["status"] == "ok" for r in stored)
    cfg3 = Case("dlc", 13.9, 3.0, "threshold", duration_s=2.5).sim_config()
    sim3, _ = run_with_reference(cfg3)
    fixed = {(r["law"], r["amplitude_deg"]): r for r in stored}[("threshold", 3.0)]
    assert all(fixed[k] == v for k, v in sim3.metrics.items())
    assert pq.read_table(tmp_path / "results.parquet").num_rows == 4
    # and now everything is finished: a second resume runs nothing
    third = run_session(spec, ResultStore(tmp_path), client=client, quiet=True)
    assert third["cases_run"] == 0 and third["cases_reused"] == 4


def test_boundary_mode_on_a_narrow_bracket(client, tmp_path, monkeypatch):
    from tools.sweep.boundary import BoundarySearch
    observed = []
    real_observe = BoundarySearch.observe
    monkeypatch.setattr(BoundarySearch, "observe", lambda self, a, lv: (observed.append(a), real_observe(self, a, lv)))
    spec = build_spec({"maneuvers": "step-steer", "speeds": "13.9", "laws": "off", "boundary": "true",
                       "bracket": "1.5,3.3", "coarse_points": "5", "tolerance": "0.05", "duration": "2.5"})
    res = run_session(spec, ResultStore(tmp_path), client=client, quiet=True)
    (b,) = res["boundary"]
    assert set(b) >= {"maneuver", "speed_mps", "law", "vehicle", "mu", "seed", "lift_onset_deg",
                      "rollover_onset_deg"}
    # the onsets are where the open-loop plant itself changes outcome (law off: no braking)
    from plant_sim.maneuvers import make_maneuver
    from plant_sim.simulation import Plant

    def outcome(A):
        p = Plant(None, make_maneuver("step-steer", amplitude_deg=A, duration=2.5), seed=0)
        return p.run(2.5).outcome

    lift, roll = b["lift_onset_deg"], b["rollover_onset_deg"]
    assert 1.5 < lift < roll <= 3.3
    assert outcome(lift - 0.06) == "no lift" and outcome(lift) != "no lift"
    assert outcome(roll - 0.06) != "rolled over" and outcome(roll) == "rolled over"
    lo, hi = b["lift_bracket_deg"]
    assert hi - lo <= 0.05 + 1e-9
    assert res["cases"] == b["probes"] and (tmp_path / "boundary.png").is_file()
    # each probe reaches the search once (a search re-asking for its other pending probe must
    # not register twice: that doubled the callbacks at every step)
    assert sorted(observed) == sorted(set(observed)) and len(observed) == b["probes"], observed
    # resumed: the same search replays from the store without a single run
    again = run_session(spec, ResultStore(tmp_path), client=client, quiet=True)
    assert again["cases_run"] == 0 and again["boundary"] == res["boundary"]


def test_mu_override_reaches_the_plant(client, tmp_path):
    spec = build_spec({"maneuvers": "step-steer", "speeds": "13.9", "amplitudes": "3.1", "laws": "off",
                       "mu": "0.9,0.3", "duration": "2.5"})
    res = run_session(spec, ResultStore(tmp_path), client=client, quiet=True)
    rows = {r["mu"]: r for r in ResultStore(tmp_path).read_rows()}
    assert res["cases"] == 2
    assert rows[0.9]["rolled_over"] and not rows[0.3]["rolled_over"]   # 0.3 g of grip cannot reach 0.53 g
    assert rows[0.3]["lift_ay_mps2"] is None


def test_without_reference_runs_the_lateral_deviation_is_null_not_zero(client, tmp_path):
    spec = build_spec({"maneuvers": "step-steer", "speeds": "13.9", "amplitudes": "2.0", "laws": "threshold",
                       "duration": "1.5", "reference_runs": "false"})
    res = run_session(spec, ResultStore(tmp_path), client=client, quiet=True)
    (row,) = ResultStore(tmp_path).read_rows()
    assert res["cases"] == 1 and row["law"] == "threshold" and row["max_lateral_deviation_m"] is None
    with_ref = run_session(replace(spec, reference_runs=True), ResultStore(tmp_path / "r"), client=client,
                           quiet=True)
    assert with_ref["cases"] == 2                      # the off twin ran beside it, as trike sim does
