"""trike timing: the figures are computed right and reported completely.

The machine is shared, so no test asserts a timing figure: the statistics are
checked on synthetic data, the real-time runs only for structure and honesty
(every option reported, every run labelled, no CPU hog left behind)."""
import argparse
import json
import os
import threading

import numpy as np
import pytest

from dbc.codec import FrameEncoder, load_contract
from tools.bench.timing import (CpuHogs, RealtimeOptions, add_arguments, apply_realtime, bus_timing, machine, percentiles,
                          run)

C = load_contract()


def _args(*argv):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(list(argv))


def test_percentiles_in_microseconds():
    xs = np.arange(1, 1001) * 1e-6          # 1..1000 us
    p = percentiles(xs)
    assert p["p50"] == pytest.approx(500.5, abs=0.1) and p["max"] == pytest.approx(1000.0)
    assert p["p99"] == pytest.approx(990.01, abs=0.1) and p["p99.9"] == pytest.approx(999.0, abs=0.1)
    assert p["n"] == 1000
    assert percentiles([]) == {"p50": None, "p99": None, "p99.9": None, "max": None, "n": 0}


def _frames(period=0.01, n=50, late_every=10, lag=0.003):
    """A plant that publishes Imu then Sync each tick, one tick in ``late_every`` 2 ms
    late, and an RCU whose BrakeCmd echoes the tick ``lag`` s after it."""
    enc = FrameEncoder(C)
    out = []
    for k in range(n):
        t = k * period + (0.002 if k % late_every == 5 else 0.0)
        for name, vals in (("Imu", {}), ("Sync", {"SyncCounter": k})):
            m = enc.encode(name, vals, timestamp=t)
            out.append(m)
        out.append(enc.encode("BrakeCmd", {"SyncEcho": k}, timestamp=t + lag))
        out.append(enc.encode("BrakeCmd", {"SyncEcho": k}, timestamp=t + lag + 0.001))   # not the first: ignored
    return out


def test_bus_timing_jitter_and_latency_from_synthetic_frames():
    bt = bus_timing(_frames(), 0.01, starts=[k * 0.01 + 0.001 for k in range(50)])
    imu = bt["jitter"]["Imu"]
    assert imu["frames"] == 50 and imu["mean_period_ms"] == pytest.approx(10.0, abs=0.01)
    dev = imu["abs_deviation_us"]
    assert dev["max"] == pytest.approx(2000.0, abs=1.0) and dev["p50"] == pytest.approx(0.0, abs=1.0)
    lat = bt["latency_us"]
    assert lat["Imu"]["n"] == 50 and lat["Imu"]["p50"] == pytest.approx(3000.0, abs=1.0)
    assert lat["imu_age_at_cycle_start"]["p50"] == pytest.approx(1000.0, abs=1.0)
    assert lat["cycle_start_to_brakecmd"]["p50"] == pytest.approx(2000.0, abs=1.0)


def test_a_sensor_frame_counts_once_when_it_is_new_in_one_tick_of_ten():
    """1 kHz with 10 ms sensors (the DBC's cycle time): only the tick whose Sync follows
    a new Imu frame measures its latency; the nine ticks after it have no new data."""
    enc = FrameEncoder(C)
    frames = []
    for k in range(100):
        t = k * 0.001
        if k % 10 == 0:
            frames.append(enc.encode("Imu", {}, timestamp=t))
        frames.append(enc.encode("Sync", {"SyncCounter": k}, timestamp=t))
        frames.append(enc.encode("BrakeCmd", {"SyncEcho": k}, timestamp=t + 0.0004))
    bt = bus_timing(frames, 0.001, starts=[k * 0.001 + 0.0001 for k in range(100)])
    lat = bt["latency_us"]
    assert lat["Imu"]["n"] == 10 and lat["Imu"]["max"] == pytest.approx(400.0, abs=1.0)
    # each message's period deviation against its own period (Imu 10 ms, Sync 1 ms)
    assert bt["jitter"]["Imu"]["period_ms"] == 10.0 and bt["jitter"]["Imu"]["abs_deviation_us"]["max"] < 1.0
    assert bt["jitter"]["Sync"]["period_ms"] == 1.0 and bt["jitter"]["Sync"]["abs_deviation_us"]["max"] < 1.0


def _in_thread(fn):
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("r", fn()))
    t.start()
    t.join()
    return out["r"]


def test_realtime_options_are_reported_applied_or_refused():
    rep = _in_thread(lambda: apply_realtime(RealtimeOptions(fifo=1000, cpu=99999, gc_control=False,
                                                            timer_slack_ns=50_000)))
    assert rep["sched_fifo"].startswith("refused")     # priority 1000 is invalid everywhere
    assert rep["cpu_affinity"].startswith("refused")
    assert rep["timer_slack"].startswith("applied") and rep["gc"].startswith("not requested")
    rep = _in_thread(lambda: apply_realtime(RealtimeOptions()))
    assert all(v.startswith("not requested") for k, v in rep.items() if k not in ("gc", "warm_up"))


def test_machine_is_recorded():
    m = machine()
    assert m["kernel"] and m["python"] and m["cpus"] >= 1 and len(m["loadavg_at_start"]) == 3


def _children() -> set[int]:
    return {int(p) for p in os.listdir("/proc") if p.isdigit()
            and _ppid(p) == os.getpid()}


def _ppid(pid: str) -> int:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return -1


def test_cpu_hogs_start_and_are_all_stopped():
    before = _children()
    with CpuHogs(2) as h:
        assert len(h.group.children) == 2
        assert all(c.returncode() is None for c in h.group.children.values())
    assert all(c.returncode() is not None for c in h.group.children.values())
    assert _children() <= before


def test_cli_json_is_one_object_with_every_figure(tmp_path, capsys):
    png = tmp_path / "t.png"
    rc = run(_args("--duration", "0.6", "--load", "1", "--json", "--plot", str(png)))
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    rep = json.loads(out)
    assert rc == 0
    assert [r["load_processes"] for r in rep["runs"]] == [0, 1]
    for r in rep["runs"]:
        c = r["controller"]
        for key in ("wakeup_lateness_us", "cycle_cpu_us", "cycle_wall_us"):
            assert set(c[key]) == {"p50", "p99", "p99.9", "max", "n"} and c[key]["n"] > 0, key
        assert c["ticks"] > 0 and c["error"] == "" and set(c["options"]) == {"sched_fifo", "cpu_affinity",
                                                                           "mlockall", "timer_slack", "cpu_latency",
                                                                           "gc", "warm_up"}
        assert r["latency_sensor_to_brakecmd_us"]["all_sensors"]["n"] > 0
        assert {"Imu", "Sync", "BrakeCmd", "RcuStatus"} <= set(r["jitter"])
        assert r["frames"] > 0 and "_samples" not in r
    assert rep["machine"]["kernel"] and png.stat().st_size > 10_000


def test_processes_json_keeps_the_shape_and_adds_each_process(tmp_path, capsys):
    """--processes: the RCU and the plant are OS processes on udp_multicast; the JSON has
    today's keys plus each process's applied options and RSS; a refused option says so."""
    pytest.importorskip("msgpack")
    png = tmp_path / "p.png"
    rc = run(_args("--processes", "--duration", "1.5", "--fifo", "53", "--mlock", "--witness", "--json", "--plot",
                   str(png)))
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and rep["interface"] == "udp_multicast" and rep["processes"] is True
    (r,) = rep["runs"]
    c = r["controller"]
    assert c["error"] == "" and c["ticks"] >= 140 and c["wakeup_lateness_us"]["n"] == c["cycle_cpu_us"]["n"] > 100
    assert r["latency_sensor_to_brakecmd_us"]["all_sensors"]["n"] > 100 and isinstance(c["deadline_misses"], int)
    p = r["processes"]
    assert p["rcu"]["options"] == c["options"] and p["rcu"]["pid"] != os.getpid()
    assert c["options"]["sched_fifo"].startswith(("applied", "refused"))
    assert c["options"]["mlockall"].startswith(("applied", "refused"))
    assert c["options"]["cpu_affinity"].startswith("not requested")
    po = p["plant"]["options"]
    assert po["policy"].startswith("SCHED_OTHER") and set(po) == {"policy", "nice", "slice", "timer_slack"}
    assert all(po[k].startswith(("applied", "refused")) for k in ("nice", "slice", "timer_slack"))
    # the kernel filters: the RCU never received the truth channel, the plant only BrakeCmd
    assert p["rcu"]["receive_filter"].startswith("applied (6 IDs") and p["plant"]["receive_filter"].startswith(
        "applied (1 IDs")
    seen = p["rcu"]["counters"]["counters"]
    assert not {"PlantTruthA", "PlantTruthB", "PlantTruthC", "unknown"} & set(seen) and seen["Imu"]["accepted"] > 100
    assert {"rcu", "plant", "recorder"} <= set(p["rss"]) and all(v["samples"] > 0 for v in p["rss"].values())
    assert {"rcu", "plant", "recorder"} <= set(p["cpu"]) and all(0 <= v["share_of_a_core"] <= 2.5
                                                                  for v in p["cpu"].values())
    assert r["e2e"]["statuses"]["Sync"]["ok"] > 100 and r["plant"]["ticks"] > 100
    # the phase: measured from the Syncs before the loop (stated rule, applied value), re-estimated in it
    ph = p["rcu"]["phase"]
    assert ph["source"] == "measured" and ph["warmup_syncs"] >= 200 and ph["applied_us"] >= 250
    assert ph["loop_syncs"] > 100 and 0 <= ph["syncs_after_the_cycle_start_pct"] <= 100
    assert r["plant_sync_delay_us"]["n"] > 300 and isinstance(p["rcu"]["misses"], list)
    w = p["witness"]     # the bare loop beside it ran the whole time, on a CPU of its own
    assert w["wakeups"] > 3000 and w["options"]["sched_fifo"].startswith(("applied (priority 52)", "refused"))
    assert w["stalls_over_300us"] >= 0 and w["cpu"] in os.sched_getaffinity(0)
    assert png.stat().st_size > 10_000


def test_bad_maneuver_fails_at_once_not_in_a_child():
    with pytest.raises(ValueError, match="nope"):
        run(_args("--processes", "--maneuver", "nope"))


def test_first_slot_keeps_the_phase_and_lies_ahead():
    from tools.bench.timing_node import first_slot

    assert first_slot(10.0, 0.0005, 0.01, now=9.0) == pytest.approx(10.0005)
    t0 = first_slot(10.0, 0.0005, 0.01, now=10.0337)
    assert t0 > 10.0337 and (t0 - 10.0005) / 0.01 == pytest.approx(round((t0 - 10.0005) / 0.01))


def test_bad_arguments_are_clear():
    with pytest.raises(ValueError, match="outside 50..1000"):
        run(_args("--rate", "5000"))
    with pytest.raises(ValueError, match="duration"):
        run(_args("--duration", "0"))


def test_plant_grid_is_marked_by_the_least_late_sync():
    from tools.bench.timing_node import plant_grid

    period = 0.01
    # the grid is 5.000 + k * period; the first Sync came 2.2 ms late, others 0.1-3 ms late,
    # one of them on time: the grid is found whatever the first one's lateness
    late = [0.0022, 0.0004, 0.0030, 0.0, 0.0011, 0.0049]
    arrivals = [5.0 + k * period + d for k, d in enumerate(late)]
    t = plant_grid(arrivals, period)
    assert ((t - 5.0 + period / 2) % period) - period / 2 == pytest.approx(0.0, abs=1e-12)
    # lateness just under half a period still counts as lateness, not as an early Sync
    t = plant_grid([1.0 + 0.0049, 1.01], period)
    assert ((t - 1.0 + period / 2) % period) - period / 2 == pytest.approx(0.0, abs=1e-12)
    # beside CPU hogs: wake-ups up to 7 ms late (beyond half the period), most of them soon
    late = [0.0064, 0.0001, 0.0003, 0.0071, 0.0, 0.0002, 0.0055, 0.0004, 0.0038, 0.0012]
    t = plant_grid([2.0 + k * period + d for k, d in enumerate(late)], period)
    assert ((t - 2.0 + period / 2) % period) - period / 2 == pytest.approx(0.0, abs=1e-12)
