"""The cycle's fast paths change nothing: the RCU on the fast codec against the cantools
reference codec, the array-free ZOH against the arrays, the filter step's in-place
matrices, and the min()/max() written out against the builtins."""
from __future__ import annotations

import math
import random

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from dbc.codec import FrameDecoder, FrameEncoder
from firmware_py.bicycle_model import BicycleModel, DiscreteStep
from firmware_py.brake_allocation import BrakeAllocator, BrakeRequest, _limit
from firmware_py.calibration import load_calibration
from firmware_py.input_validation import CONSUMED
from firmware_py.state_estimator import StateEstimator

from .fw_helpers import CONTRACT, Bench, secoc_sync

CAL = load_calibration()
MODEL = BicycleModel(CAL.vehicle)
EDGE = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-300, 200.0, 250.0, math.inf, -math.inf, math.nan]
num = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(EDGE))


def _sent(bench: Bench) -> list[tuple]:
    out = []
    while (m := bench.node.recv(timeout=0)) is not None:
        out.append((m.arbitration_id, bytes(m.data), m.dlc))
    return out


def test_rcu_on_the_fast_codec_sends_what_it_sends_on_cantools():
    """Same frames in, with drops, corruption, repeats and junk: bit-identical frames
    out and the same internal state, cycle by cycle, for both codec paths."""
    rnd = random.Random(4)
    benches = [Bench(law="threshold"), Bench(law="threshold")]
    ref = benches[1].rcu
    ref._encoder = FrameEncoder(CONTRACT, fast=False)
    ref._decoder = FrameDecoder(CONTRACT, consumed=CONSUMED, fast=False)
    assert benches[0].rcu._decoder._fast and not ref._decoder._fast
    enc = FrameEncoder(CONTRACT, fast=False)
    modes, peak = set(), 0.0
    try:
        for k in range(400):
            t = 0.01 * k
            r = 0.6 * math.sin(2 * math.pi * 0.5 * t)
            v = 13.9 if k < 300 else 2.0
            vals = {"Steering": {"SteerAngle": r / MODEL.steady_state_yaw_rate(1.0, 13.9)},
                    "Imu": {"YawRate": r, "AccelLat": v * r, "AccelLong": rnd.choice([0.0, -2.0])},
                    "WheelSpeeds": {"WheelSpeedFront": v, "WheelSpeedRearLeft": v * rnd.choice([1, 1, 0.7]),
                                    "WheelSpeedRearRight": v},
                    "BrakeStatus": dict(zip(("PressureLeft", "PressureRight"), ref.last_demand)),
                    "Sync": {"SyncCounter": k, "SimTime": t}}
            msgs = [secoc_sync(benches[0].unit, t)] if k % 10 == 0 else []   # the brake unit's epochs
            for name, vv in vals.items():
                if rnd.random() < 0.03:
                    continue                                   # lost frame
                m = enc.encode(name, vv, timestamp=t, counter=rnd.randrange(16) if rnd.random() < 0.02 else None)
                data = bytearray(m.data)
                if rnd.random() < 0.02:
                    data[rnd.randrange(8)] ^= 1 << rnd.randrange(8)   # corrupted
                if rnd.random() < 0.01:
                    data = data[:5]                                 # wrong DLC
                msgs.append(can.Message(arbitration_id=m.arbitration_id, data=data, is_extended_id=False,
                                        timestamp=t))
            if rnd.random() < 0.05:
                msgs.append(can.Message(arbitration_id=rnd.choice([0x555, 0x300, 0x7F1]),
                                        data=bytes(rnd.randrange(256) for _ in range(8)), is_extended_id=False))
            for b in benches:
                for m in msgs:
                    b.node.send(m)
                b.rcu.service_sync()
            a, b = benches[0].rcu, ref
            assert _sent(benches[0]) == _sent(benches[1]), k
            assert (a.mode, a.fault_bits, a.reasons, a.counters, a.filter_state) == \
                   (b.mode, b.fault_bits, b.reasons, b.counters, b.filter_state), k
            assert [repr(x) for x in a.estimate + a.last_demand + a.nis] == \
                   [repr(x) for x in b.estimate + b.last_demand + b.nis], k
            modes.add(a.mode.name)
            peak = max(peak, *a.last_demand)
        assert {"crc_error", "wrong_dlc"} <= {kind for per in a.counters.values() for kind in per}
        assert {"ACTIVE", "FAILSAFE"} <= modes and peak > 5.0, (modes, peak)   # it braked, and it failed safe
    finally:
        for b in benches:
            b.close()


@pytest.mark.parametrize("v", [0.5, 3.0, 5.0, 9.3, 13.9, 18.0, 25.0, 60.0])
@pytest.mark.parametrize("T", [0.001, 0.01, 0.02, 0.1])
def test_zoh_is_discretize_without_arrays(v, T):
    a, b = MODEL.zoh(v, T), MODEL.discretize(v, T)
    assert isinstance(a, DiscreteStep) and (a.T, a.v) == (b.T, b.v)
    assert [repr(x) for x in a.raw] == [repr(x) for x in b.raw]
    assert b.raw == tuple(b.Phi.ravel()) + tuple(b.Gamma.ravel()) + tuple(b.Psi.ravel())


def test_filter_step_is_the_same_with_either_model_form():
    """dm=None, a DiscreteModel and a DiscreteStep give bit-identical estimates, on the
    generated step and on filterpy, and the reference step's Phi, Gamma, Q are in kf.F,
    kf.B, kf.Q (what filterpy's predict used)."""
    rng = np.random.default_rng(1)
    for fast in (True, False):
        ests = [StateEstimator(CAL, fast=fast) for _ in range(3)]
        for k in range(300):
            v = 13.9 + 3 * math.sin(0.01 * k)
            delta, m_z = 0.02 * math.sin(0.05 * k), -800.0 * max(0.0, math.sin(0.02 * k))
            z = None if k % 7 == 3 else (float(rng.normal(0.2, 0.05)), float(rng.normal(2.5, 0.3)))
            outs = [ests[0].step(0.01, v, delta, m_z, z, active=True),
                    ests[1].step(0.01, v, delta, m_z, z, active=True, dm=MODEL.discretize(v, 0.01)),
                    ests[2].step(0.01, v, delta, m_z, z, active=True, dm=MODEL.zoh(v, 0.01))]
            assert len({repr(tuple(o)) for o in outs}) == 1, k
            assert len({repr(e.P) for e in ests}) == 1
    dm = MODEL.discretize(v, 0.01)
    kf = ests[2].kf
    assert np.array_equal(kf.F, dm.Phi) and np.array_equal(kf.B, dm.Gamma)
    assert np.array_equal(kf.Q, ests[2].process_noise(dm, v))
    assert np.allclose(kf.SI @ kf.S, np.eye(2), rtol=0, atol=1e-12)   # the closed-form inverse, in place
    assert kf.P.ravel().tolist() == list(ests[2].P)


# --- min()/max() written out: exactly the builtins, NaN, infinities and signed zeros included

def _same(a, b) -> bool:
    return repr(a) == repr(b) and type(a) is type(b)


def _limit_builtins(target, prev, up, down, cap):
    target = min(max(target, 0.0), cap)
    out = min(max(target, prev - down), prev + up)
    return max(0.0, out)


@settings(max_examples=3000, deadline=None)
@given(num, num, num, num, num)
def test_rate_limit_equals_the_builtin_form(target, prev, up, down, cap):
    assert _same(_limit(target, prev, up, down, cap), _limit_builtins(target, prev, up, down, cap))


class _AllocatorBuiltins(BrakeAllocator):
    """The allocation as written before, with min()/max()."""

    def tyre_limited_moment(self, left_bar, right_bar, ri, rear_load, mu):
        g = self.act.brake_gain
        ri = min(max(ri, -1.0), 1.0) if math.isfinite(ri) else 0.0
        f_l = min(g * max(left_bar, 0.0), mu * rear_load * (1.0 + ri) * 0.5)
        f_r = min(g * max(right_bar, 0.0), mu * rear_load * (1.0 - ri) * 0.5)
        return self.b_l * f_l - self.b_r * f_r

    def step(self, req, dt, scale=1.0):
        dt = dt if dt > 0 and math.isfinite(dt) else 0.0
        cap = min(self.act.pressure_max_bar, req.pressure_cap_bar) * max(0.0, min(1.0, scale))
        if not math.isfinite(cap) or cap < 0:
            cap = 0.0
        m = req.yaw_moment if math.isfinite(req.yaw_moment) else 0.0
        sym = req.symmetric_bar if math.isfinite(req.symmetric_bar) else 0.0
        sym = min(max(sym, 0.0), cap)
        tl, tr = self.pressures_for(m)
        want = 1 if tl > 0 else (-1 if tr > 0 else 0)
        tl, tr = min(tl + sym, cap), min(tr + sym, cap)
        if req.cap_left_bar < tl:
            tl = max(req.cap_left_bar, 0.0)
        if req.cap_right_bar < tr:
            tr = max(req.cap_right_bar, 0.0)
        if want == 1 and self.right > sym:
            tl, tr = min(tl, max(sym, self.left if self.side == 1 else sym)), sym
        elif want == -1 and self.left > sym:
            tl, tr = sym, min(tr, max(sym, self.right if self.side == -1 else sym))
        up, down = self.act.rate_up_bar_per_s * dt, self.act.rate_down_bar_per_s * dt
        self.left = _limit_builtins(tl, self.left, up, down, cap)
        self.right = _limit_builtins(tr, self.right, up, down, cap)
        self.side = 1 if self.left > self.right else (-1 if self.right > self.left else 0)
        return self.left, self.right


@settings(max_examples=1000, deadline=None)
@given(st.lists(st.tuples(num, num, num, num, num, num, num), min_size=1, max_size=12),
       st.lists(st.tuples(num, num, num, num), min_size=1, max_size=4))
def test_allocation_equals_the_builtin_form(requests, tyre_cases):
    a = BrakeAllocator(CAL.vehicle, CAL.actuator)
    b = _AllocatorBuiltins(CAL.vehicle, CAL.actuator)
    for m, sym, cap, cl, cr, dt, scale in requests:
        req = BrakeRequest(m * 1e3 if math.isfinite(m) else m, sym, cap, cl, cr)
        out_a, out_b = a.step(req, dt, scale), b.step(req, dt, scale)
        assert all(_same(x, y) for x, y in zip(out_a, out_b)) and a.side == b.side
    for left, right, ri, mu in tyre_cases:
        assert _same(a.tyre_limited_moment(left, right, ri, 3000.0, mu),
                     b.tyre_limited_moment(left, right, ri, 3000.0, mu))


@settings(max_examples=2000, deadline=None)
@given(num, num, num)
def test_speed_median_equals_the_builtin_form(front, left, right):
    from firmware_py.input_validation import InputValidator
    val = InputValidator(CAL, CONTRACT)
    val.monitors["WheelSpeeds"].values = {"WheelSpeedFront": front, "WheelSpeedRearLeft": left,
                                          "WheelSpeedRearRight": right}
    median = max(min(front, left), min(max(front, left), right))
    assert _same(val.speed(), front if front >= median else median)
