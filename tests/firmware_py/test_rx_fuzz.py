"""Property tests of the RCU's receive path (hypothesis): random and mutated frames on a
real virtual bus never raise out of the loop, never yield pressure from invalid data,
and every frame is counted exactly once."""
import math
import random

from hypothesis import HealthCheck, example, given, settings, strategies as st

from dbc.codec import load_contract
from firmware_py.supervisor import Mode
from tools.safety.rx_fuzz import (INVALID_MUTATIONS, REQUIRED, RxBench, counter_balance, junk_frame, mutate_invalid,
                           out_of_range, random_frame)

C = load_contract()
WARMUP = 30          # cycles of clean data: INIT -> ACTIVE, the paper law braking
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _no_internal_error(bench):
    c = bench.rcu.counters
    assert c.get("rcu", {}).get("exception", 0) == 0, bench.rcu.last_error


def _balanced(bench):
    bal = counter_balance(bench.rcu.counters)
    assert bal.per_message_ok, bal.mismatches
    assert bal.counted == bench.fed, (bal.counted, bench.fed, bench.rcu.counters)


def _status_every_cycle(bench):
    assert all(set(h.sent) == {"BrakeCmd", "RcuStatus", "RcuEstimate"} for h in bench.history)


def _warm_up(bench):
    """Clean cycles until ACTIVE and braking; returns the last frames the RCU got."""
    for _ in range(WARMUP):
        g = bench.genuine()
        bench.cycle(list(g.values()))
    assert bench.history[-1].mode == Mode.ACTIVE
    assert max(bench.history[-1].demand) > 10.0       # the paper law is braking: a target to break
    return g


@settings(max_examples=60, **SETTINGS)
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(0, 40), min_size=1, max_size=40))
def test_random_frames_never_raise_never_brake_and_add_up(seed, per_cycle):
    rng = random.Random(seed)
    with RxBench() as b:
        for n in per_cycle:
            out = b.cycle([random_frame(rng) for _ in range(n)])
            assert out.demand == (0.0, 0.0)
        b.settle()
        _no_internal_error(b)
        _status_every_cycle(b)
        _balanced(b)
        assert b.rcu.mode in (Mode.INIT, Mode.FAILSAFE)


@settings(max_examples=40, **SETTINGS)
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(0, 12), min_size=30, max_size=30))
def test_junk_beside_a_valid_stream_changes_nothing(seed, junk_per_cycle):
    """Frames the RCU does not consume (other IDs, other nodes' messages even with a
    valid CRC, 29-bit IDs, error frames) change no output, only counters."""
    rng = random.Random(seed)
    with RxBench() as clean, RxBench() as dirty:
        _warm_up(clean)
        _warm_up(dirty)
        for n in junk_per_cycle:
            a = clean.cycle(list(clean.genuine().values()))
            junk = [junk_frame(rng, C) for _ in range(n)]
            frames = list(dirty.genuine().values())
            for j in junk:
                frames.insert(rng.randrange(len(frames) + 1), j)
            d = dirty.cycle(frames)
            assert (d.demand, d.mode, d.fault_bits) == (a.demand, a.mode, a.fault_bits)
        _no_internal_error(dirty)
        _balanced(dirty)


replacements = st.dictionaries(
    st.tuples(st.integers(0, 49), st.sampled_from(REQUIRED)), st.sampled_from(INVALID_MUTATIONS), max_size=25)


@settings(max_examples=60, **SETTINGS)
@given(st.integers(0, 2**32 - 1), replacements)
@example(0, {(5, "Imu"): "crc", (6, "Imu"): "bit_flip", (7, "Imu"): "dlc", (8, "Imu"): "remote"})
@example(1, {(k, "BrakeStatus"): "repeat" for k in range(10, 20)})
def test_an_invalid_frame_acts_exactly_like_a_lost_one(seed, repl):
    """Differential: run A gets the invalid frames, twin B simply loses them. The
    invalid data must not reach the computation: the demands are bit-identical until
    A's extra error tally makes it fail safe earlier than B (never the reverse)."""
    rng = random.Random(seed)
    with RxBench() as a, RxBench() as b:
        prev = _warm_up(a)     # per message, the last frame the RCU received intact
        _warm_up(b)
        diverged = False
        for k in range(50):
            ga, gb = a.genuine(), b.genuine()
            fa, fb = [], []
            for name in ga:
                how = repl.get((k, name))
                if how is None:
                    fa.append(ga[name])
                    fb.append(gb[name])
                    prev[name] = ga[name]
                else:
                    fa.append(mutate_invalid(ga[name], how, rng, prev[name], C))
            oa, ob = a.cycle(fa), b.cycle(fb)
            if not diverged and oa.mode != ob.mode:
                diverged = True
                assert oa.mode == Mode.FAILSAFE, (k, oa, ob)   # A failed safe earlier, not later
            if not diverged:
                assert oa.demand == ob.demand, (k, oa, ob)
            if oa.mode == Mode.FAILSAFE:
                assert oa.demand[0] <= a.history[-2].demand[0] and oa.demand[1] <= a.history[-2].demand[1]
        _no_internal_error(a)
        _status_every_cycle(a)
        _balanced(a)
        n_bad = sum(a.rcu.counters.get(n, {}).get(kind, 0) for n in REQUIRED
                    for kind in ("crc_error", "wrong_dlc", "remote_frame", "counter_repeated"))
        assert n_bad == len(repl)          # every invalid frame rejected, under its own kind


@settings(max_examples=30, **SETTINGS)
@given(st.integers(0, 2**32 - 1), st.sets(st.tuples(st.integers(0, 39), st.sampled_from(REQUIRED)), max_size=15))
def test_out_of_range_values_with_a_valid_crc_are_never_used(seed, hits):
    rng = random.Random(seed)
    with RxBench() as b:
        _warm_up(b)
        p_max = b.cal.actuator.pressure_max_bar
        for k in range(40):
            frames = [out_of_range(m, rng, C) if (k, n) in hits else m for n, m in b.genuine().items()]
            out = b.cycle(frames)
            assert all(0.0 <= p <= p_max for p in out.demand)
            for n in REQUIRED:
                for sig, lo, hi in C[n].ranges:
                    v = b.rcu._val.monitors[n].values.get(sig)
                    assert v is None or lo <= v <= hi, (n, sig, v)
        got = sum(b.rcu.counters.get(n, {}).get("out_of_range", 0) for n in REQUIRED)
        assert got == len(hits)
        _no_internal_error(b)
        _balanced(b)


def _dither_bar(cal) -> float:
    """Paper-law pressure (bar) of the bench's dither: 1 LSB of yaw rate, 2 for the estimate's lag."""
    p = cal.vehicle
    return 2e-4 * abs(cal.control.paper.k) * p.J / (p.b_r * cal.actuator.brake_gain) + 1e-9


@settings(max_examples=40, **SETTINGS)
@given(st.integers(0, 2**32 - 1), st.sampled_from(REQUIRED + ("all",)))
def test_once_inputs_are_invalid_the_demand_only_ramps_to_zero(seed, which):
    """No pressure from invalid data: from the first invalid cycle the demand never
    rises, FAILSAFE comes within 3 cycles, and the ramp reaches zero."""
    rng = random.Random(seed)
    with RxBench() as b:
        prev = _warm_up(b)     # the last intact frames: a "repeat" repeats one of these
        cal = b.cal
        start = b.history[-1].demand
        ramp_cycles = math.ceil(max(start) / cal.actuator.failsafe_ramp_bar_per_s / b.period)
        for k in range(3 + ramp_cycles + 5):
            g = b.genuine()
            frames = [mutate_invalid(m, rng.choice(INVALID_MUTATIONS), rng, prev[n], C)
                      if which in ("all", n) else m for n, m in g.items()]
            out = b.cycle(frames)
            last = b.history[-2].demand
            # before FAILSAFE the law still runs on the last valid values, whose one-LSB
            # dither (a noise-free sensor reads as frozen) moves the paper law by <= this:
            slack = 0.0 if out.mode == Mode.FAILSAFE else _dither_bar(cal)
            assert out.demand[0] <= last[0] + slack and out.demand[1] <= last[1] + slack, (k, out, last)
            if k >= 2:
                assert out.mode == Mode.FAILSAFE, (k, out)
        assert b.history[-1].demand == (0.0, 0.0)
        _status_every_cycle(b)
        _balanced(b)


def test_a_flood_larger_than_one_drain_is_counted_and_the_status_keeps_flowing():
    rng = random.Random(1)
    with RxBench() as b:
        _warm_up(b)
        out = b.cycle([junk_frame(rng, C) for _ in range(5000)] + list(b.genuine().values()))
        assert out.sent == ("BrakeCmd", "RcuStatus", "RcuEstimate")
        b.settle()
        _no_internal_error(b)
        _balanced(b)
