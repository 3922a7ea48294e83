"""firmware_py/realtime.py: every option is reported, none skipped silently; the CLI
spelling maps onto the options and rejects nonsense before anything is applied."""
import argparse
import os
import threading

import pytest

from firmware_py.realtime import (FIFO_PRIORITY, RealtimeOptions, add_realtime_arguments, apply_realtime,
                                  loop_gc, options_from_args)


def _args(*argv):
    p = argparse.ArgumentParser()
    add_realtime_arguments(p)
    return p.parse_args(list(argv))


def test_realtime_flag_is_the_deployed_set_and_single_options_override_it():
    o = options_from_args(_args("--realtime"))
    assert o.fifo == FIFO_PRIORITY and o.mlock and o.timer_slack_ns == 1 and o.gc_control
    assert o.cpu == max(os.sched_getaffinity(0))
    o = options_from_args(_args("--realtime", "--fifo", "10", "--no-gc-control"))
    assert o.fifo == 10 and not o.gc_control and o.mlock
    assert options_from_args(_args()) == RealtimeOptions()


@pytest.mark.parametrize("argv", [("--fifo", "0"), ("--fifo", "100"), ("--pin", "4096"), ("--timer-slack", "0")])
def test_nonsense_is_a_usage_error(argv):
    with pytest.raises(ValueError):
        options_from_args(_args(*argv))


def test_every_option_is_reported_in_a_thread_without_touching_the_caller():
    out = {}

    def worker():
        out["rep"] = apply_realtime(RealtimeOptions(fifo=1, cpu=min(os.sched_getaffinity(0)), mlock=False,
                                                    timer_slack_ns=1000))
        out["policy"] = os.sched_getscheduler(0)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    rep = out["rep"]
    assert set(rep) == {"warm_up", "sched_fifo", "cpu_affinity", "mlockall", "timer_slack", "cpu_latency", "gc"}
    assert rep["cpu_latency"].startswith("not requested")
    for k in ("sched_fifo", "cpu_affinity", "timer_slack"):
        assert rep[k].startswith(("applied", "refused: ")), rep[k]
    if rep["sched_fifo"].startswith("applied"):
        assert out["policy"] == os.SCHED_FIFO
    assert rep["mlockall"].startswith("not requested")


def test_loop_gc_freezes_and_restores():
    import gc

    assert gc.isenabled()
    with loop_gc(RealtimeOptions()):
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    with loop_gc(RealtimeOptions(gc_control=False)):
        assert gc.isenabled()


def test_cpu_latency_request_writes_the_pm_qos_value_and_holds_the_file(tmp_path):
    from firmware_py import realtime

    path = tmp_path / "cpu_dma_latency"
    path.write_bytes(b"")
    rep = realtime._apply_cpu_latency(0, str(path))
    assert rep.startswith("applied (0 us")
    assert path.read_bytes() == (0).to_bytes(4, "little", signed=True)
    held = realtime._cpu_latency_request.pop()
    assert not held.closed          # the request lasts while the file is open
    held.close()
    assert realtime._apply_cpu_latency(5, str(tmp_path / "no" / "such")).startswith("refused: ")
    assert realtime._apply_cpu_latency(None).startswith("not requested")


@pytest.mark.parametrize("argv", [(), ("--realtime",), ("--realtime", "--no-gc-control", "--cpu-latency", "10"),
                                  ("--fifo", "7", "--pin", "0", "--timer-slack", "3", "--mlock")])
def test_options_to_argv_round_trips(argv):
    from firmware_py.realtime import options_to_argv

    o = options_from_args(_args(*argv))
    assert options_from_args(_args(*options_to_argv(o))) == o
