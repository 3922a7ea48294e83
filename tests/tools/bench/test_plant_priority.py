"""tools.bench.plant_priority: the plant's scheduling, applied from outside, each option
reported applied (and read back) or refused, never skipped silently."""
import os
import subprocess
import sys

from tools.bench.plant_priority import PlantPriority, apply_plant_priority


def test_applied_to_a_child_and_read_back():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        rep = apply_plant_priority(child.pid, PlantPriority(nice=5, slice_us=300, timer_slack_ns=1000))
        assert rep["policy"].startswith("SCHED_OTHER")
        assert rep["nice"] == "applied (nice 5)" and os.getpriority(os.PRIO_PROCESS, child.pid) == 5
        assert rep["slice"] in ("applied (slice 300 us)",) or rep["slice"].startswith("refused")   # kernel < 6.12
        assert rep["timer_slack"] == "applied (1000 ns)"
        with open(f"/proc/{child.pid}/timerslack_ns") as f:
            assert f.read().strip() == "1000"
        assert os.sched_getscheduler(child.pid) == os.SCHED_OTHER       # never made real-time
    finally:
        child.kill()
        child.wait()


def test_a_gone_process_is_refused_and_nothing_requested_says_so():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    rep = apply_plant_priority(child.pid, PlantPriority())
    assert all(rep[k].startswith("refused") for k in ("nice", "slice", "timer_slack")), rep
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        rep = apply_plant_priority(child.pid, PlantPriority.none())
        assert all(rep[k].startswith("not requested") for k in ("nice", "slice", "timer_slack")), rep
    finally:
        child.kill()
        child.wait()


def test_the_presets_apply_what_they_name_and_nothing_else():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        rep = apply_plant_priority(child.pid, PlantPriority.named("slice"))
        assert rep["nice"].startswith("not requested") and os.getpriority(os.PRIO_PROCESS, child.pid) == os.nice(0)
        assert rep["slice"].startswith(("applied (slice 100 us)", "refused"))
        rep = apply_plant_priority(child.pid, PlantPriority.named("nice"))
        assert rep["slice"].startswith("not requested") and rep["timer_slack"] == "applied (1 ns)"
        assert rep["nice"].startswith(("applied (nice -20)", "refused"))
    finally:
        child.kill()
        child.wait()
