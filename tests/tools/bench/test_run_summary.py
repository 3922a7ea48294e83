"""run_summary pairs each RCU sample with the truth of the tick it answered, whatever the
loop rate and however the recorder interleaved the two nodes' frames."""
from __future__ import annotations

import math
import random

import pytest

from dbc.codec import FrameEncoder, load_contract
from tools.bench.run_summary import echoed_tick, summarize


def _ri(k: int) -> float:
    return round(0.5 * math.sin(k / 37.0), 3)      # on both signals' grids (0.0001)


def _beta(k: int) -> float:
    return round(0.2 * math.cos(k / 23.0), 3)      # on BetaEst's 0.00025 grid


def _run(ticks: int, truth_every: int, rcu_late_share: float, seed: int = 0, wrong_unnamed: bool = False):
    """Frames of a run: the plant's tick k (truth every ``truth_every`` ticks, Sync last),
    the RCU's answer to tick k (BrakeCmd echoing it, RcuStatus and RcuEstimate with exactly
    the truth of tick k) recorded after the plant's next tick in ``rcu_late_share`` of cycles."""
    enc, rng = FrameEncoder(load_contract()), random.Random(seed)
    frames, pending = [], []
    for k in range(ticks):
        plant = []
        if k % truth_every == 0:
            plant += [enc.encode("PlantTruthA", {"RiTrue": _ri(k), "BetaTrue": _beta(k)}),
                      enc.encode("PlantTruthB", {"SpeedTrue": 10.0})]
        plant.append(enc.encode("Sync", {"SyncCounter": k % 65536, "SimTime": k * 0.001}))
        frames += plant + pending            # the RCU's late answer to the previous tick lands here
        rcu = [enc.encode("BrakeCmd", {"SyncEcho": k % 256}), enc.encode("RcuStatus", {"RiControl": _ri(k)}),
               enc.encode("RcuEstimate", {"BetaEst": _beta(k)})]
        if wrong_unnamed and k % 50 == 7:    # a cycle that sent no BrakeCmd (SecOC not ready): no tick of its own
            rcu += [enc.encode("RcuStatus", {"RiControl": 2.0}), enc.encode("RcuEstimate", {"BetaEst": 0.4})]
        if rng.random() < rcu_late_share:
            pending = rcu
        else:
            frames += rcu
            pending = []
    return frames + pending


@pytest.mark.parametrize("truth_every,late", [(1, 0.0), (1, 0.5), (10, 0.0), (10, 0.5), (10, 1.0)])
def test_each_rcu_sample_meets_the_truth_of_its_own_tick(truth_every, late):
    metrics, s = summarize(_run(700, truth_every, late, wrong_unnamed=True))   # past SyncEcho's 256-tick wrap
    assert metrics["ri_rmse"] == pytest.approx(0.0, abs=1e-9)
    assert metrics["beta_rmse_rad"] == pytest.approx(0.0, abs=1e-9)
    assert len(s.truth_tick) == 700 // truth_every
    named = [t for t in s.rcu_tick if t is not None]
    assert named == list(range(700)) and s.rcu_tick.count(None) == 14          # the unnamed cycles stay unpaired
    assert s.t_rcu[s.rcu_tick.index(699)] == pytest.approx(0.699)               # the tick's simulated time


def test_pairing_by_index_would_have_failed_here():
    """The same frames at 1 kHz paired in order (RcuStatus i with truth i) are far off:
    the test above can tell the two apart."""
    _, s = summarize(_run(700, 10, 0.0))
    n = len(s.ri_true)
    by_index = [s.ri_control[i] - s.ri_true[i] for i in range(n)]
    assert math.sqrt(sum(e * e for e in by_index) / n) > 0.05


def test_echoed_tick_resolves_the_8_bit_echo_against_the_last_sync():
    assert echoed_tick(None, 3) is None
    assert echoed_tick((300, 300 % 256), 300 % 256) == 300
    assert echoed_tick((300, 300 % 256), 299 % 256) == 299
    assert echoed_tick((256, 0), 255) == 255                  # across the wrap
    assert echoed_tick((2, 2), 200) is None                   # before the first tick: no such tick
