"""``trike analyze``: signal plots, exports, MF4, foreign and CAN FD DBCs, several channels,
candump's screen format."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from dbc.codec import load_contract
from tools.logs.analyze import analyze_log
from tools.logs.logio import read_log, write_candump
from tools.logs.logsynth import synth_messages

C = load_contract()
ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("out") / "small.log"
    write_candump(p, synth_messages(1.0))
    return p


def _trike(*args, check=True):
    r = subprocess.run([sys.executable, "-m", "tools.cli", "analyze", *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    if check:
        assert r.returncode == 0, r.stderr
    return r


def test_plot_wildcards_one_axis_per_unit(small_log, tmp_path):
    from tools.logs.signal_plot import match_signals
    got = match_signals(C, "Imu.*Rate,BrakeCmd.PressureDemand*")
    assert got == [("Imu", "YawRate"), ("BrakeCmd", "PressureDemandLeft"), ("BrakeCmd", "PressureDemandRight")]
    with pytest.raises(ValueError, match="Nope"):
        match_signals(C, "Imu.*,Nope.*")
    out = tmp_path / "sig.png"
    rep = analyze_log(small_log, plot="Imu.*,BrakeCmd.PressureDemand*", plot_file=out)
    assert str(out) in rep["figures"] and out.stat().st_size > 10_000
    import matplotlib.image as mpimg
    h, w = mpimg.imread(out).shape[:2]
    assert h > w / 2        # rad/s, m/s^2, "" (ImuStatus), bar: four stacked axes
    r = _trike(small_log, "--plot", "Bogus.x", check=False)
    assert r.returncode == 2 and "Bogus.x" in r.stderr and "Traceback" not in r.stderr


def _cantools_rows(path):
    """(time ns, message, signal, value) of every frame, decoded by cantools one by one."""
    db = cantools.database.load_file(str(ROOT / "dbc" / "trike.dbc"))
    out = []
    for m in can.LogReader(str(path)):
        msg = db.get_message_by_frame_id(m.arbitration_id)
        for s, v in msg.decode(m.data, decode_choices=False).items():
            out.append((round(m.timestamp * 1e6) * 1000, msg.name, s, float(v)))
    return out


def test_export_csv_and_parquet_equal_cantools(small_log, tmp_path):
    ref = _cantools_rows(small_log)
    csv_path, pq_path = tmp_path / "d.csv", tmp_path / "d.parquet"
    rep = analyze_log(small_log, export=csv_path)
    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    assert rep["export"]["rows"] == len(rows) == len(ref)
    got = [(int(r["time_s"].replace(".", "")), r["message"], r["signal"], float(r["value"])) for r in rows]
    assert got == ref          # same values, same order: file order, signals in DBC order
    analyze_log(small_log, export=pq_path)
    import pyarrow.parquet as pq
    t = pq.read_table(pq_path).to_pydict()
    times = pq.read_table(pq_path).column("time").cast("int64").to_pylist()
    assert list(zip(times, t["message"], t["signal"], t["value"])) == ref
    assert not list(tmp_path.glob("*.part*"))


def test_export_error_leaves_no_file(small_log, tmp_path):
    r = _trike(small_log, "--export", tmp_path / "x.xlsx", check=False)
    assert r.returncode == 2 and "x.xlsx" in r.stderr and "Traceback" not in r.stderr
    assert not list(tmp_path.iterdir())


def test_mf4_written_by_python_can_gives_the_same_report_and_mf4_export(small_log, tmp_path):
    from dbc.mf4_support import mf4_module
    MF4Writer = mf4_module().MF4Writer
    frames, _ = read_log(small_log)
    p = tmp_path / "run.mf4"
    with MF4Writer(str(p)) as w:
        for m in frames.to_messages():
            w.on_message_received(m)
    base, mf4 = analyze_log(small_log), analyze_log(p)
    assert mf4["frames"] == base["frames"] == len(frames)
    for k in ("e2e_errors", "ri_peak_abs", "interventions", "lift_intervals", "mode_changes"):
        assert json.dumps(mf4[k], sort_keys=True) == json.dumps(base[k], sort_keys=True), k
    assert {n: d["count"] for n, d in mf4["messages"].items()} == {n: d["count"] for n, d in base["messages"].items()}
    # and through the CLI (the dispatcher defers asammdf until the MF4 is read)
    r = _trike(p, "--json", "--export", tmp_path / "dec.mf4")
    assert json.loads(r.stdout)["frames"] == len(frames)
    from asammdf import MDF
    with MDF(str(tmp_path / "dec.mf4")) as mdf:
        yaw = mdf.get("Imu.YawRate")
        ref = [v for (_, m, s, v) in _cantools_rows(small_log) if (m, s) == ("Imu", "YawRate")]
        assert np.array_equal(yaw.samples, ref) and yaw.unit == "rad/s"


FD_DBC = '''VERSION ""

BU_: A B

BO_ 1024 Long: 64 A
 SG_ First : 0|16@1+ (0.5,0) [0|32767] "bar" B
 SG_ Deep : 400|12@1- (1,0) [-2048|2047] "" B
 SG_ Last : 504|8@1+ (1,0) [0|255] "" B
 SG_ BigEnd : 439|16@0+ (1,0) [0|65535] "" B

BO_ 256 Short: 8 A
 SG_ X : 0|8@1+ (1,0) [0|255] "" B

BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","StandardCAN_FD","ExtendedCAN_FD";
BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_ "VFrameFormat" BO_ 1024 14;
'''


def test_can_fd_dbc_long_messages_decode_and_fd_at_a_classic_id_is_not_classic(tmp_path):
    dbc = tmp_path / "fd.dbc"
    dbc.write_text(FD_DBC)
    db = cantools.database.load_file(str(dbc))
    long_m, short_m = db.get_message_by_name("Long"), db.get_message_by_name("Short")
    assert long_m.is_fd and not short_m.is_fd
    rng = np.random.default_rng(3)
    msgs = []
    for k in range(60):
        data = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
        msgs.append(can.Message(timestamp=1.0 + k * 0.01, arbitration_id=1024, is_extended_id=False, is_fd=True, data=data))
        msgs.append(can.Message(timestamp=1.0 + k * 0.01 + 0.001, arbitration_id=256, is_extended_id=False, data=bytes([k]) * 8))
    msgs.append(can.Message(timestamp=2.0, arbitration_id=256, is_extended_id=False, is_fd=True, data=bytes(8)))   # FD at a classic ID
    log = tmp_path / "fd.log"
    write_candump(log, msgs)
    rep = analyze_log(log, dbc=dbc)
    assert rep["messages"]["Long"]["count"] == 60 and rep["messages"]["Short"]["count"] == 60
    assert rep["frame_format_errors"] == {"count": 1, "by_message": {"Short": 1}}
    assert rep["ri_peak_abs"] is None and rep["interventions"] == []       # no trike views here
    out = tmp_path / "fd.csv"
    analyze_log(log, dbc=dbc, export=out)
    with open(out) as f:
        rows = [r for r in csv.DictReader(f) if r["message"] == "Long"]
    ref = [(s, float(v)) for m in msgs[:-1:2] for s, v in long_m.decode(m.data, decode_choices=False).items()]
    assert [(r["signal"], float(r["value"])) for r in rows] == ref


def test_dbc_only_loadable_leniently_is_analysed_and_a_broken_one_is_one_line(tmp_path, small_log):
    overlap = tmp_path / "overlap.dbc"     # overlapping signals: cantools refuses it unless strict=False
    overlap.write_text('VERSION ""\n\nBU_: A\n\nBO_ 256 Steering: 8 A\n SG_ P : 0|16@1+ (1,0) [0|65535] "" A\n'
                       ' SG_ Q : 8|16@1+ (1,0) [0|65535] "" A\n')
    with pytest.raises(Exception):
        cantools.database.load_file(str(overlap))
    rep = analyze_log(small_log, dbc=overlap)
    assert rep["messages"]["Steering"]["count"] == 100 and rep["unknown_ids"]["count"] > 0
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ 1 X: 99999 nonsense\n SG_ ???\n")
    r = _trike(small_log, "--dbc", bad, check=False)
    assert r.returncode == 2 and "bad.dbc" in r.stderr and "Traceback" not in r.stderr


def test_two_channels_are_reported_apart(tmp_path):
    msgs = synth_messages(1.0)
    log = tmp_path / "two.log"
    with open(log, "w") as f:
        from tools.logs.candump import format_candump_line
        for m in msgs:       # the same bus logged on can0 and can1: merged, every counter would repeat
            f.write(format_candump_line(m, "can0").replace(" vcan0 ", " can0 "))
            f.write(format_candump_line(m, "can1").replace(" vcan0 ", " can1 "))
    rep = analyze_log(log)
    assert set(rep["channels"]) == {"can0", "can1"}
    for ch in rep["channels"].values():
        assert ch["frames"] == len(msgs) and ch["e2e_errors"]["counter_repeated"] == 0
        assert ch["messages"]["Imu"]["count"] == 100
    assert rep["e2e_errors"]["counter_repeated"] == 0


def test_candump_screen_format_is_a_hint_not_zero_frames(tmp_path):
    log = tmp_path / "screen.log"
    log.write_text("  vcan0  110   [8]  00 11 22 33 44 55 66 77\n"
                   " (1700000000.123456)  vcan0  100   [8]  00 11 22 33 44 55 66 77\n" * 3)
    r = _trike(log, check=False)
    assert r.returncode == 1 and "candump -L" in r.stderr and "Traceback" not in r.stderr


def test_progress_on_large_logs_only_and_never_with_quiet(small_log, monkeypatch, capsys):
    import tools.logs.analyze as A
    analyze_log(small_log, quiet=False)
    assert capsys.readouterr().err == ""                  # a small log: no progress
    monkeypatch.setattr(A, "PROGRESS_FRAMES", 10)         # as if the log were large
    rep = analyze_log(small_log, quiet=False)
    err = capsys.readouterr().err
    assert f"analyze {small_log.name}: {rep['frames']} frames" in err and "\r" not in err   # plain lines off a TTY
    analyze_log(small_log, quiet=True)
    assert capsys.readouterr().err == ""


def test_an_accumulator_plugs_in_with_its_own_option(small_log, monkeypatch):
    """The extension point (for example an authentication view with --key)."""
    import tools.logs.analyze as A
    from tools.logs.accumulator import Accumulator

    class CountBrakeCmd(Accumulator):
        def __init__(self, tag):
            self.tag, self.n = tag, 0

        @classmethod
        def build(cls, contract, options):
            return cls(options["tag"]) if options.get("tag") and "BrakeCmd" in contract.by_name else None

        def feed(self, batch):
            self.n += batch.accepted.get("BrakeCmd", np.zeros(0)).size

        def report(self, time):
            return {"brakecmd_seen": {"key": self.tag, "frames": self.n}}

    monkeypatch.setattr(A, "ACCUMULATORS", A.ACCUMULATORS + (CountBrakeCmd,))
    assert "brakecmd_seen" not in analyze_log(small_log)
    rep = analyze_log(small_log, options={"tag": "k1"})   # ("key" is the SecOC view's own option)
    assert rep["brakecmd_seen"] == {"key": "k1", "frames": rep["messages"]["BrakeCmd"]["count"]}
