"""HIL with one OS process per node on python-can's udp_multicast interface: natively,
no kernel module, no VM. Lock-step must give `trike sim`'s summary key by key."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace

import pytest

from tools.bench.closed_loop import SimConfig, run_closed_loop

pytest.importorskip("msgpack", reason="udp_multicast needs msgpack (a dependency in pyproject.toml)")

COMPARE = ("peak_abs_ri_true", "peak_abs_ri_est", "ri_rmse", "beta_rmse_rad", "wheel_lift_s", "lift_ay_mps2",
           "rolled_over", "min_speed_mps", "max_brake_bar", "max_brake_demand_bar", "brake_work_bar_s",
           "max_lateral_deviation_m", "frames_rejected", "frames")
TRIKE = [sys.executable, "-m", "tools.cli"]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update(extra)
    return env


def _hil(*args: str, env: dict[str, str] | None = None, timeout: float = 300) -> dict:
    r = subprocess.run(TRIKE + ["hil", "--json", *args], capture_output=True, text=True, timeout=timeout,
                       env=env or _env())
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


def _sim(cfg: SimConfig) -> dict:
    ref = run_closed_loop(replace(cfg, law="off"))
    return run_closed_loop(cfg, reference_path=(ref.series.x, ref.series.y)).metrics


@pytest.mark.parametrize("law,seed,maneuver", [("threshold", 3, "dlc"), ("paper", 1, "fishhook")])
def test_hil_lockstep_one_process_per_node_equals_sim(law, seed, maneuver):
    hil = _hil("--interface", "udp_multicast", "--clock", "lockstep", "--duration", "2",
               "--seed", str(seed), "--law", law, "--maneuver", maneuver)
    assert hil["hil"]["nodes"] == "processes" and hil["hil"]["interface"] == "udp_multicast"
    sim = _sim(SimConfig(maneuver=maneuver, duration=2.0, law=law, seed=seed))
    for k in COMPARE:
        assert hil[k] == sim[k], (k, hil[k], sim[k])
    assert hil["hil"]["controller"]["cycles"] == hil["hil"]["plant"]["ticks"] + 1   # one cycle per Sync


def test_hil_takes_the_bus_from_python_can_configuration_like_every_command():
    hil = _hil("--clock", "lockstep", "--duration", "0.5", env=_env(CAN_INTERFACE="udp_multicast"))
    assert hil["hil"]["interface"] == "udp_multicast" and hil["hil"]["nodes"] == "processes"
    assert "python-can configuration" in hil["hil"]["bus"]


@pytest.mark.parametrize("cmd", [["hil"], ["controller", "--duration", "0.1"], ["plant", "--duration", "0.1"]])
def test_a_misconfigured_bus_is_an_error_not_the_virtual_bus(cmd):
    r = subprocess.run(TRIKE + cmd, capture_output=True, text=True, timeout=60, env=_env(CAN_INTERFACE="nonsense"))
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "nonsense" in lines[0] and "Traceback" not in r.stderr


def test_configured_channel_applies_to_an_explicit_interface(monkeypatch):
    """CAN_CHANNEL=vcan0 trike controller -i socketcan: binds vcan0 (here: no CAN in the
    kernel, so one line naming vcan0 and exit 1, no traceback)."""
    from dbc.bus import resolve_bus_config

    r = subprocess.run(TRIKE + ["controller", "-i", "socketcan", "--duration", "0.1"], capture_output=True,
                       text=True, timeout=60, env=_env(CAN_CHANNEL="vcan0"))
    if r.returncode == 0:      # a kernel with vcan0: it ran on it
        assert "vcan0" in r.stderr
    else:
        assert r.returncode == 1 and "vcan0" in r.stderr and "Traceback" not in r.stderr, r.stderr
    for k in [k for k in os.environ if k.startswith("CAN_")]:
        monkeypatch.delenv(k)
    monkeypatch.setenv("CAN_CHANNEL", "vcan7")
    assert resolve_bus_config("socketcan", None).channel == "vcan7"
    assert resolve_bus_config("socketcan", "vcan1").channel == "vcan1"     # the option wins
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    assert resolve_bus_config("socketcan", None).channel == "vcan0"        # config for another interface


def test_udp_node_does_not_receive_its_own_frames_and_others_do():
    import can

    from dbc.bus import free_udp_port, open_bus

    port = free_udp_port()
    a = open_bus("udp_multicast", None, port=port, hop_limit=0)
    b = open_bus("udp_multicast", None, port=port, hop_limit=0)
    try:
        for i in range(5):
            a.send(can.Message(arbitration_id=0x100 + i, data=bytes([i]), is_extended_id=False))
        got = []
        while (m := b.recv(timeout=0.5)) is not None:
            got.append(m.arbitration_id)
            if len(got) == 5:
                break
        assert got == [0x100 + i for i in range(5)]
        assert a.recv(timeout=0.1) is None and a.own_skipped == 5
    finally:
        a.shutdown()
        b.shutdown()
