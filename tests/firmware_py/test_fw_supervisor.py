"""Mode machine: INIT -> STANDBY/ACTIVE, DEGRADED, FAILSAFE and recovery."""
import pytest

from firmware_py.calibration import load_calibration
from firmware_py.supervisor import Mode, SpeedGate, Supervisor

CAL = load_calibration()
DT = 0.01
OK = dict(critical=False, all_seen=True, degraded=False, use_measured=False, speed_ok=True)


def run(sup, n, t0, **kw):
    args = {**OK, **kw}
    d = None
    for i in range(n):
        d = sup.step(t0 + i * DT, DT, **args)
    return d, t0 + n * DT


def test_init_to_active_and_standby():
    sup = Supervisor(CAL)
    d = sup.step(0.0, DT, **{**OK, "all_seen": False})
    assert d.mode is Mode.INIT and not d.control
    d = sup.step(DT, DT, **OK)
    assert d.mode is Mode.ACTIVE and d.control and d.pressure_scale == 1.0
    d = sup.step(2 * DT, DT, **{**OK, "speed_ok": False})
    assert d.mode is Mode.STANDBY and not d.control


def test_init_timeout_goes_failsafe():
    sup = Supervisor(CAL)
    d, t = run(sup, round(CAL.supervisor.init_timeout / DT) + 1, 0.0, all_seen=False)
    assert d.mode is Mode.FAILSAFE


def test_failsafe_and_recovery_after_valid_run():
    sup = Supervisor(CAL)
    _, t = run(sup, 5, 0.0)
    d = sup.step(t, DT, **{**OK, "critical": True})
    assert d.mode is Mode.FAILSAFE and not d.control
    n_rec = round(CAL.supervisor.recovery_time / DT)
    d, t = run(sup, n_rec - 1, t + DT)
    assert d.mode is Mode.FAILSAFE
    # an invalid cycle restarts the run
    d = sup.step(t, DT, **{**OK, "critical": True})
    d, t = run(sup, n_rec - 1, t + DT)
    assert d.mode is Mode.FAILSAFE
    d, t = run(sup, 1, t)
    assert d.mode is Mode.ACTIVE


def test_degraded_scales_and_switches_to_measured():
    sup = Supervisor(CAL)
    run(sup, 2, 0.0)
    d = sup.step(0.1, DT, **{**OK, "degraded": True, "use_measured": True})
    assert d.mode is Mode.DEGRADED and d.control and d.use_measured
    assert d.pressure_scale == CAL.supervisor.degraded_pressure_scale
    assert sup.step(0.11, DT, **OK).mode is Mode.ACTIVE


def test_force_failsafe():
    sup = Supervisor(CAL)
    run(sup, 3, 0.0)
    sup.force_failsafe(0.05, "boom")
    assert sup.mode is Mode.FAILSAFE and sup.transitions[-1][2] == "FAILSAFE"


def test_speed_gate_hysteresis():
    g = SpeedGate(3.0, 0.5)
    assert [g.update(v) for v in (2.0, 3.2, 3.6, 3.2, 2.9, 3.4, 3.5)] == [False, False, True, True, False, False, True]


def test_warning_hold_stays_raised_for_its_hold_time():
    from firmware_py.supervisor import WarningHold
    w = WarningHold(1.0)
    assert not w.update(0.0, False)
    assert w.update(0.5, True) and w.update(1.49, False) and not w.update(1.5, False)
    assert w.update(2.0, True) and w.update(2.9, False)


def test_cycle_warnings_flag_new_misses_and_sync_jumps_only():
    from firmware_py.supervisor import WARNING_HOLD, CycleWarnings
    cw = CycleWarnings()
    assert cw.update(0.0, 0, 0, False) == (False, False)
    assert cw.update(0.1, 2, 0, False) == (True, False)          # two new misses
    assert cw.update(0.1 + WARNING_HOLD, 2, 0, False) == (False, False)   # no new one: the hold ran out
    assert cw.update(2.0, 2, 1, False) == (False, True)          # a SyncCounter jump
    assert cw.update(3.5, 2, 1, True) == (False, True)           # a Sync lost by the runner
    assert cw.update(4.5, 2, 1, False) == (False, False)
