"""Results store (one atomic Parquet part per case) and the never-worse-than-open-loop check."""
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from tools.sweep.report import envelope_table, never_worse_violations, onset_ratios
from tools.sweep.store import ResultStore, clean_temporaries


def _row(key, law="off", amp=3.0, lift=0.0, rolled=False, status="ok", **kw):
    r = {"case_key": key, "version": "v", "maneuver": "dlc", "speed_mps": 13.9, "amplitude_deg": amp,
         "law": law, "vehicle": "paper_table1", "calibration": "paper_table1", "mu": None, "seed": 0,
         "duration_s": None, "rate_hz": 100.0, "status": status}
    if status == "ok":
        r.update(wheel_lift_s=lift, rolled_over=rolled, min_speed_mps=13.0, lift_ay_mps2=None, frames=10)
    else:
        r["error"] = "ValueError: boom"
    r.update(kw)
    return r


def test_append_is_per_case_keyed_and_never_duplicates(tmp_path):
    st = ResultStore(tmp_path)
    st.create()
    assert st.append(_row("a")) and st.append(_row("b", status="error"))
    assert not st.append(_row("a", amp=9.9))          # same key: not written again
    again = ResultStore(tmp_path)                     # what --resume sees
    assert again.keys == {"a", "b"} and again.finished == {"a"} and again.error_keys == {"b"}
    assert "a" in again and "b" not in again          # an error row is not a finished case
    rows = {r["case_key"]: r for r in again.read_rows()}
    assert rows["a"]["amplitude_deg"] == 3.0 and rows["b"]["error"] == "ValueError: boom"
    # the parts are one Parquet dataset with unified columns (error rows lack the metrics)
    parts = sorted(st.parts.glob("*.parquet"))
    schema = pa.unify_schemas([ds.dataset(p).schema for p in parts])
    table = ds.dataset(parts, schema=schema).to_table()
    assert table.num_rows == 2 and "wheel_lift_s" in table.column_names
    assert pq.read_table(st.write_results(again.read_rows())).num_rows == 2


def test_a_killed_write_leaves_no_row_and_is_cleaned(tmp_path):
    st = ResultStore(tmp_path)
    st.create()
    (st.parts / ".dead.123.tmp").write_bytes(b"PAR1 half a file")
    assert ResultStore(tmp_path).keys == set()
    clean_temporaries(st)
    assert list(st.parts.iterdir()) == []


def test_never_worse_flags_lift_from_no_lift_and_rollover_from_lift():
    rows = [_row("o1", amp=3.0), _row("p1", "paper", 3.0, lift=0.5),            # no lift -> lift: violation
            _row("o2", amp=3.5, lift=1.0), _row("p2", "paper", 3.5, lift=1.0, rolled=True),  # lift -> rollover
            _row("o3", amp=4.0, lift=1.0, rolled=True), _row("p3", "paper", 4.0, lift=1.0, rolled=True),
            _row("o4", amp=2.0), _row("p4", "paper", 2.0),
            _row("o5", amp=3.2, lift=1.0), _row("p5", "paper", 3.2)]            # better: not a violation
    v = never_worse_violations(rows)
    assert [(x["amplitude_deg"], x["open_loop"], x["closed_loop"]) for x in v] == [
        (3.0, "no lift", "lift"), (3.5, "lift", "rollover")]


def test_ratios_are_against_off_at_the_same_site():
    b = [{"maneuver": "dlc", "speed_mps": 8.0, "vehicle": "v", "mu": None, "seed": 0, "law": "off",
          "lift_onset_deg": 4.0, "rollover_onset_deg": 5.0},
         {"maneuver": "dlc", "speed_mps": 8.0, "vehicle": "v", "mu": None, "seed": 0, "law": "paper",
          "lift_onset_deg": 6.0, "rollover_onset_deg": None}]
    (r,) = onset_ratios(b)
    assert r["lift_ratio"] == 1.5 and r["rollover_ratio"] is None
    table = envelope_table(b, [r], ["off", "paper"]).splitlines()
    assert table[2] == "| dlc | 8 | 4.00 | 5.00 | 6.00 (1.50×) | - |"


def test_a_retried_error_row_is_replaced_never_duplicated(tmp_path):
    st = ResultStore(tmp_path)
    st.create()
    st.append(_row("a", status="error"))
    resumed = ResultStore(tmp_path)
    assert resumed.append(_row("a", status="error", error="ValueError: again"))   # failed again: replaced
    assert ResultStore(tmp_path).read_rows()[0]["error"] == "ValueError: again"
    assert resumed.append(_row("a", lift=0.25))                                  # now it ran: replaced
    assert not resumed.append(_row("a", lift=9.0))                               # finished: never again
    final = ResultStore(tmp_path)
    assert [p.name for p in final.parts.iterdir()] == ["a.parquet"]
    (row,) = final.read_rows()
    assert row["status"] == "ok" and row["wheel_lift_s"] == 0.25 and final.finished == {"a"}


def test_an_unreadable_part_is_not_a_finished_case(tmp_path):
    st = ResultStore(tmp_path)
    st.create()
    (st.parts / "x.parquet").write_bytes(b"not parquet at all")
    again = ResultStore(tmp_path)
    assert again.keys == {"x"} and "x" not in again                  # --resume runs it again
    assert again.append(_row("x")) and ResultStore(tmp_path).finished == {"x"}
