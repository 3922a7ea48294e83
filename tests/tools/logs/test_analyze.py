"""``trike analyze``: every injected defect counted exactly; formats and chunking do not matter."""
from __future__ import annotations

import argparse
import copy
import io
import json
from contextlib import redirect_stdout
from pathlib import Path

import can
import pytest

from dbc.codec import load_contract
from dbc.e2e import protect
from tools.logs import analyze
from tools.logs.analyze import analyze_log, format_report
from tools.logs.logio import read_log, write_candump
from tools.logs.logsynth import synth_messages

C = load_contract()
T0 = 1_700_000_000.0


REF = Path(__file__).resolve().parents[2] / "data" / "ref_dlc_paper.log"


def _defect_frames():
    """The ``trike sim`` reference log (4 s, clean) with known defects injected."""
    frames, summary = read_log(REF)
    assert summary.n_unparsed == 0
    msgs = list(frames.to_messages())
    by = {}
    for i, m in enumerate(msgs):
        by.setdefault(C.by_id[m.arbitration_id].name, []).append(i)
    drop = set()
    # 1. three consecutive Imu frames dropped
    drop.update(by["Imu"][100:103])
    # 2. a bad CRC on one Steering frame
    m = msgs[by["Steering"][50]]
    m.data[0] ^= 0x55
    # 3. a counter jump: Steering counters shifted by 4 from its 200th frame on
    ids = C["Steering"].data_ids
    for i in by["Steering"][200:]:
        d = msgs[i].data
        protect(d, ((d[1] & 0x0F) + 4) % 16, ids)
    # 4. a repeated WheelSpeeds frame (same counter) 1 ms after the original
    dup_of = by["WheelSpeeds"][300]
    dup = copy.deepcopy(msgs[dup_of])
    dup.timestamp = round(dup.timestamp + 0.001, 6)
    # 5. a BrakeStatus frame with 6 bytes
    bs = msgs[by["BrakeStatus"][150]]
    bs.data = bs.data[:6]
    bs.dlc = 6
    # 6. five PlantTruthC frames dropped (not E2E-protected: only the timing sees it)
    drop.update(by["PlantTruthC"][300:305])
    out = []
    for i, m in enumerate(msgs):
        if i in drop:
            continue
        out.append(m)
        if i == dup_of:
            out.append(dup)
        if i == 2000:   # 7. two frames with an ID that is not in the DBC
            out.append(can.Message(timestamp=m.timestamp, arbitration_id=0x555, is_extended_id=False, data=b"\1\2"))
        if i == 3000:
            out.append(can.Message(timestamp=m.timestamp, arbitration_id=0x555, is_extended_id=False, data=b"\3"))
    return out


@pytest.fixture(scope="module")
def defect_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("defects")
    p = d / "defects.log"
    write_candump(p, _defect_frames())
    lines = p.read_text().splitlines(keepends=True)
    # 8. garbage lines and 9. error frames, at known line numbers (1-based, after insertion)
    inserts = {
        100: "this is not a frame\n",
        1000: "(0000000002.000000) vcan0 20000004#0004000000000000\n",      # controller problem
        1500: "(0000000002.5) vcan0 12G#00\n",
        3000: "(0000000003.000000) vcan0 20000080#0000000000000000\n",      # bus error
        4000: "(0000000003.200000) vcan0 123#ABC\n",
    }
    for at in sorted(inserts):
        lines.insert(at - 1, inserts[at])
    p.write_text("".join(lines))
    return p


def test_every_injected_defect_is_counted_exactly(defect_log):
    rep = analyze_log(defect_log)
    m = rep["messages"]
    assert m["Imu"]["missing"] == 3
    assert (m["Imu"]["counter_jumps"], m["Imu"]["counter_lost"], m["Imu"]["crc_errors"]) == (1, 3, 0)
    assert (m["Steering"]["crc_errors"], m["Steering"]["counter_jumps"], m["Steering"]["counter_lost"]) == (1, 1, 4)
    assert m["Steering"]["missing"] == 0
    assert m["WheelSpeeds"]["counter_repeated"] == 1 and m["WheelSpeeds"]["count"] == N_TICKS + 1
    assert m["WheelSpeeds"]["missing"] == 0
    assert m["BrakeStatus"]["dlc_errors"] == 1
    assert (m["BrakeStatus"]["crc_errors"], m["BrakeStatus"]["counter_jumps"]) == (0, 0)
    assert m["PlantTruthC"]["missing"] == 5 and m["PlantTruthC"]["count"] == N_TICKS - 5
    for name, d in m.items():
        if name not in ("Imu", "PlantTruthC"):
            assert d["missing"] == 0, name
        if name not in ("BrakeStatus",):
            assert d["dlc_errors"] == 0, name
        if name not in ("Imu", "Steering", "WheelSpeeds") and "crc_errors" in d:
            assert (d["crc_errors"], d["counter_repeated"], d["counter_jumps"]) == (0, 0, 0), name
    e = rep["e2e_errors"]
    assert (e["crc"], e["counter_repeated"], e["counter_jumps"], e["counter_lost"]) == (1, 1, 2, 7)
    assert {(x["message"], x["kind"]) for x in e["first"]} == {
        ("Steering", "crc"), ("Steering", "counter_jump"), ("Imu", "counter_jump"), ("WheelSpeeds", "counter_repeated")}
    assert rep["dlc_errors"]["count"] == 1
    assert rep["unknown_ids"] == {"count": 2, "by_id": {"0x555": 2}}
    assert rep["error_frames"]["count"] == 2
    assert rep["error_frames"]["classes"] == {"bus_error": 1, "controller": 1}
    assert rep["unparsed_lines"]["count"] == 3
    assert [u["line"] for u in rep["unparsed_lines"]["first"]] == [100, 1500, 4000]
    # error frames and unknown IDs are not frames of any message
    assert rep["frames"] == sum(d["count"] for d in m.values()) + 2 + 2


N_TICKS = 401   # 4 s at 100 Hz, plus the final state


def test_the_reference_log_itself_is_clean():
    rep = analyze_log(REF)
    sync_every = 10   # the brake unit's SecOcSync: one per 100 ms SecOC epoch
    assert all(d["count"] == (N_TICKS + sync_every - 1) // sync_every if n == "SecOcSync" else N_TICKS
               for n, d in rep["messages"].items())
    assert all(d["missing"] == 0 and d["dlc_errors"] == 0 for d in rep["messages"].values())
    e = rep["e2e_errors"]
    assert (e["crc"], e["counter_repeated"], e["counter_jumps"]) == (0, 0, 0)
    assert rep["unknown_ids"]["count"] == rep["error_frames"]["count"] == rep["unparsed_lines"]["count"] == 0


@pytest.fixture(scope="module")
def synth_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("synth") / "synth.log"
    write_candump(p, synth_messages(5.0, t0=T0))
    return p


def test_rollover_view_of_the_synthetic_manoeuvre(synth_log):
    rep = analyze_log(synth_log)
    assert rep["ri_peak_abs"] == pytest.approx(1.15, abs=2e-3)
    assert rep["ri_true_peak_abs"] == pytest.approx(1.15, abs=2e-3)
    assert len(rep["ri_intervals"]["0.6"]) >= len(rep["ri_intervals"]["1.0"]) >= 2
    assert all(abs(d["peak"]) > 1.0 for d in rep["ri_intervals"]["1.0"])
    inter = rep["interventions"]
    assert len(inter) >= 2 and {d["side"] for d in inter} == {"left", "right"}
    for d in inter:
        assert d["duration_s"] > 0 and max(d["peak_demand_left_bar"], d["peak_demand_right_bar"]) > 0
    lifts = rep["lift_intervals"]
    assert [d["wheel"] for d in lifts] == ["left", "right"]
    assert lifts[0]["duration_s"] == pytest.approx(0.65, abs=0.011) and not lifts[0]["open"]
    assert lifts[1]["open"] and lifts[1]["end_s"] == rep["duration_s"]    # still lifted at the end
    assert [(c["from"], c["to"]) for c in rep["mode_changes"]] == [("STANDBY", "ACTIVE")]
    lat = rep["latency"]
    assert lat["Imu"]["p50_ms"] == pytest.approx(1.49, abs=0.03)
    assert lat["Sync"]["p50_ms"] == pytest.approx(1.71, abs=0.03) and lat["Sync"]["unmatched"] == 0


def test_bus_load_counts_like_canbusload(defect_log):
    rep = analyze_log(defect_log)
    b = rep["bus_load"]
    n8 = sum(d["count"] for d in rep["messages"].values()) - 1    # one 6-byte frame
    # 8-byte standard frames: 111 bits nominal, 135 worst case; the 6-byte one 95 / 115;
    # the two 0x555 frames (2 and 1 bytes): 63 + 55 nominal, 63+7 .. worst
    assert b["nominal_bits"] == n8 * 111 + 95 + 63 + 55
    assert b["worst_case_bits"] == n8 * 135 + (95 + (34 + 48 - 1) // 4) + (63 + (34 + 16 - 1) // 4) + (55 + (34 + 8 - 1) // 4)
    assert 20 < b["mean_nominal_pct"] < b["mean_worst_case_pct"] < 35


def test_chunk_size_does_not_change_the_report(defect_log):
    a = analyze_log(defect_log)
    b = analyze_log(defect_log, chunk_bytes=3000)
    assert a == b


def _strip(rep: dict) -> dict:
    rep = json.loads(json.dumps(rep))
    for k in ("log", "format", "lines", "start_time_s", "figures"):
        rep.pop(k, None)
    rep["error_frames"] = {"count": rep["error_frames"]["count"]}   # classes do not survive ASC/BLF
    rep["unparsed_lines"] = rep["unparsed_lines"]["count"]
    rep.pop("channel")                       # channel names are the format's ("vcan0", "0")
    rep["channels"] = list(rep["channels"].values())

    def drop_lines(x):
        if isinstance(x, dict):
            return {k: drop_lines(v) for k, v in x.items() if k != "line"}
        if isinstance(x, list):
            return [drop_lines(v) for v in x]
        return x
    return drop_lines(rep)


def test_asc_and_blf_give_the_same_report_as_the_log(tmp_path):
    msgs = synth_messages(3.0, t0=T0)
    crc_at = next(i for i in range(40, 80) if msgs[i].arbitration_id == 0x110)
    msgs[crc_at].data[0] ^= 1                                 # a CRC error (Imu: BrakeCmd has a MAC, no CRC)
    del msgs[500:503]                                         # dropped frames
    msgs.insert(700, can.Message(timestamp=msgs[700].timestamp, arbitration_id=0x555, data=b"\1"))
    msgs.insert(900, can.Message(timestamp=msgs[900].timestamp, is_error_frame=True, arbitration_id=0x80,
                                 data=bytes(8), dlc=8))
    for m in msgs:
        m.channel = 0
    reports = {}
    for suffix in (".log", ".asc", ".blf"):
        p = tmp_path / f"same{suffix}"
        if suffix == ".log":
            write_candump(p, msgs)
        else:
            with can.Logger(str(p)) as lg:
                for m in msgs:
                    lg.on_message_received(m)
        reports[suffix] = analyze_log(p)
    base = _strip(reports[".log"])
    assert base["e2e_errors"]["crc"] == 1 and base["unknown_ids"]["count"] == 1 and base["error_frames"]["count"] == 1
    for suffix in (".asc", ".blf"):
        assert _strip(reports[suffix]) == base, suffix
    assert reports[".asc"]["format"] == ".asc"


def test_cli_json_is_one_object_and_figures(defect_log, tmp_path):
    p = argparse.ArgumentParser()
    analyze.add_arguments(p)
    assert "examples" in p.epilog
    args = p.parse_args([str(defect_log), "--json", "--out", str(tmp_path / "figs")])
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert analyze.run(args) == 0
    rep = json.loads(buf.getvalue())
    for k in ("messages", "e2e_errors", "unparsed_lines", "error_frames", "bus_load", "ri_peak_abs",
              "interventions", "lift_intervals"):
        assert k in rep
    assert sorted(Path(f).name for f in rep["figures"]) == ["periods.png", "ri_brakes.png"]
    assert all(Path(f).stat().st_size > 10_000 for f in rep["figures"])
    text = format_report(analyze_log(defect_log))
    assert "Steering" in text and "unparsed lines: 3" in text and "error frames: 2" in text
