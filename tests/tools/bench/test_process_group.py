"""HIL orchestration: a child that dies is reported with its reason, the others are stopped."""
import sys
import time

from tools.bench.process_group import ProcessGroup

SLEEPER = [sys.executable, "-c", "import time\nwhile True: time.sleep(0.05)"]
CRASHER = [sys.executable, "-c", "import sys, time\ntime.sleep(0.3)\nprint('boom: lost the bus', file=sys.stderr)\nsys.exit(7)"]


def test_crashing_child_is_reported_and_others_stopped():
    g = ProcessGroup()
    sleeper = g.start("controller", SLEEPER)
    g.start("plant", CRASHER)
    deadline = time.monotonic() + 20
    bad = None
    while bad is None and time.monotonic() < deadline:
        bad = g.unexpected_exit()
        time.sleep(0.05)
    assert bad is not None and bad.name == "plant"
    text = bad.describe_exit()
    assert "exited with status 7" in text and "boom: lost the bus" in text
    g.stop_all(grace=2)
    assert sleeper.returncode() is not None
    assert g.alive() == []


def test_wait_returns_the_other_child_that_died():
    g = ProcessGroup()
    g.start("plant", SLEEPER)
    g.start("controller", CRASHER)
    bad = g.wait("plant", timeout=20)
    assert bad is not None and bad.name == "controller"
    g.stop_all(grace=2)
    assert g.alive() == []


def test_stop_escalates_to_kill_for_a_child_that_ignores_signals():
    stubborn = [sys.executable, "-c",
                "import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n"
                "signal.signal(signal.SIGTERM, signal.SIG_IGN)\nprint('up', flush=True)\nwhile True: time.sleep(0.05)"]
    g = ProcessGroup()
    c = g.start("stubborn", stubborn)
    end = time.monotonic() + 20
    while "up" not in c.stdout() and time.monotonic() < end:
        time.sleep(0.05)
    rc = g.stop("stubborn", grace=0.3)
    assert rc == -9


def test_children_get_default_signal_dispositions_even_from_a_shell_background_job(tmp_path):
    """`trike hil ... &` from a non-interactive shell starts with SIGINT ignored; the
    children must still hear SIGINT (print their summary and stop), not inherit SIG_IGN."""
    import subprocess
    import textwrap

    parent = textwrap.dedent(f"""
        import signal, sys, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)       # what `cmd &` does
        from tools.bench.process_group import ProcessGroup
        g = ProcessGroup()
        c = g.start("child", [sys.executable, "-c",
            "import signal, sys, time\\nprint('ready', flush=True)\\n"
            "try:\\n    time.sleep(30)\\nexcept KeyboardInterrupt:\\n    print('summary', flush=True)"])
        for _ in range(200):
            if 'ready' in c.stdout():
                break
            time.sleep(0.05)
        g.stop("child", grace=5)
        print(c.stdout().split(), c.returncode())
    """)
    r = subprocess.run([sys.executable, "-c", parent], capture_output=True, text=True, timeout=60)
    assert "['ready', 'summary'] 0" in r.stdout, (r.stdout, r.stderr)


def test_close_stops_the_children_and_removes_the_work_directory():
    with ProcessGroup() as g:
        c = g.start("sleeper", SLEEPER)
        workdir = g.workdir
        assert (workdir / "sleeper.stdout").exists()
    assert c.returncode() is not None and not workdir.exists()


def test_the_work_directory_goes_when_the_interpreter_exits(tmp_path):
    """A parent that never calls close() (an exception, a forgotten path) leaves no /tmp/trike-hil-*."""
    import subprocess

    r = subprocess.run([sys.executable, "-c", "from tools.bench.process_group import ProcessGroup\n"
                        "g = ProcessGroup()\ng.start('quick', ['true'])\ng.wait('quick', timeout=20)\n"
                        "print(g.workdir)"], capture_output=True, text=True, timeout=60)
    from pathlib import Path
    workdir = Path(r.stdout.strip())
    assert r.returncode == 0 and workdir.name.startswith("trike-hil-") and not workdir.exists(), r.stderr
