"""The RCU's phase in the plant's tick: from the measured Sync delays (a stated quantile
plus a margin, bounded), re-estimated in the loop slowly and within bounds."""
from __future__ import annotations

import numpy as np
import pytest

from tools.bench.cycle_phase import (PHASE_MARGIN, PHASE_MAX_SHARE, PHASE_QUANTILE, RETUNE_STEP_SHARE, PhaseChoice,
                                     PhaseTracker, bounded_phase, plant_grid, sync_delays)

PERIOD = 0.01


def _arrivals(delays, grid=100.0, period=PERIOD):
    return [grid + k * period + d for k, d in enumerate(delays)]


def test_the_phase_is_the_stated_quantile_of_the_delays_plus_the_margin():
    rng = np.random.default_rng(1)
    delays = np.concatenate([rng.uniform(0.0001, 0.0004, 970), rng.uniform(0.0010, 0.0015, 30), [0.0]])
    rng.shuffle(delays)
    arr = _arrivals(delays)
    grid = plant_grid(arr, PERIOD)
    assert sync_delays(arr, grid, PERIOD) == pytest.approx(delays, abs=1e-9)
    c = PhaseChoice.measured(arr, grid, PERIOD)
    assert c.phase == pytest.approx(np.percentile(delays, PHASE_QUANTILE) + PHASE_MARGIN, abs=1e-9)
    # 3 % of the Syncs are later than 1 ms: the phase covers them (p99.5), it is not the p50's
    assert 0.0010 + PHASE_MARGIN < c.phase < 0.0015 + PHASE_MARGIN
    d = c.describe(PERIOD)
    assert d["source"] == "measured" and d["applied_us"] == pytest.approx(c.phase * 1e6, abs=0.1)
    assert d["warmup_syncs"] == 1001 and "p99.5" in d["rule"]


def test_the_phase_is_bounded_by_the_margin_and_half_a_period():
    assert bounded_phase(0.0, PERIOD) == pytest.approx(PHASE_MARGIN)
    assert bounded_phase(0.009, PERIOD) == pytest.approx(PHASE_MAX_SHARE * PERIOD)
    arr = _arrivals([0.0] * 200)
    assert PhaseChoice.measured(arr, plant_grid(arr, PERIOD), PERIOD).phase == pytest.approx(PHASE_MARGIN)


def test_a_fixed_phase_is_kept_and_never_retuned():
    arr = _arrivals([0.0002] * 100)
    grid = plant_grid(arr, PERIOD)
    c = PhaseChoice.fixed(0.0015, arr, grid, PERIOD)
    t = PhaseTracker(c, grid, PERIOD, enabled=False)
    for k in range(2000):
        t.add(grid + k * PERIOD + 0.004)
    assert t.retune(5.0) == 0.0 and t.phase == 0.0015 and c.describe(PERIOD)["source"] == "--phase-us"
    assert t.describe()["syncs_after_the_cycle_start_pct"] == pytest.approx(100.0)


def test_retuning_follows_a_changed_jitter_in_bounded_steps():
    arr = _arrivals([0.0002] * 300)
    grid = plant_grid(arr, PERIOD)
    c = PhaseChoice.measured(arr, grid, PERIOD)
    t = PhaseTracker(c, grid, PERIOD)
    start, k, moves = t.phase, 0, []
    for step in range(40):               # the plant's delays grow to 2-3 ms (e.g. hogs started)
        for _ in range(500):
            t.add(grid + k * PERIOD + 0.002 + 0.001 * ((k * 7919) % 1000) / 1000)
            k += 1
        moves.append(t.retune(5.0 * step))
    assert max(abs(m) for m in moves) <= RETUNE_STEP_SHARE * PERIOD + 1e-12
    assert moves[0] == pytest.approx(RETUNE_STEP_SHARE * PERIOD)        # far from the target: a full step
    assert t.phase == pytest.approx(0.003 + PHASE_MARGIN, abs=5e-5)     # converged on the new p99.5
    assert t.phase > start and t.describe()["moves"] >= 5
    for _ in range(80):                  # and back when the jitter shrinks (slowly: a tail is forgotten
        #                                    at RETUNE_DECAY per re-estimate, ~4 min to drop a 4 % tail)
        for _ in range(500):
            t.add(grid + k * PERIOD + 0.0003)
            k += 1
        t.retune(0.0)
    assert t.phase == pytest.approx(0.0003 + PHASE_MARGIN, abs=5e-5)


def test_the_grid_is_read_on_the_circle_even_with_the_plant_late_by_most_of_a_period():
    late = [0.0064, 0.0001, 0.0003, 0.0071, 0.0, 0.0002, 0.0055, 0.0004, 0.0038, 0.0012]
    arr = _arrivals(late, grid=2.0)
    d = sync_delays(arr, plant_grid(arr, PERIOD), PERIOD)
    assert d == pytest.approx(late, abs=1e-9)


def test_a_sync_earlier_than_the_grid_is_early_not_a_period_late():
    grid = 50.0
    d = sync_delays([grid + 3 * PERIOD - 0.0004, grid + 7 * PERIOD + 0.0012], grid, PERIOD)
    assert d == pytest.approx([-0.0004, 0.0012], abs=1e-9)
    arr = _arrivals([0.0005] * 300, grid=grid)
    t = PhaseTracker(PhaseChoice.measured(arr, plant_grid(arr, PERIOD), PERIOD), plant_grid(arr, PERIOD), PERIOD)
    for k in range(3000):                 # the plant got 0.4 ms faster than in the warm-up: all fresh
        t.add(plant_grid(arr, PERIOD) + k * PERIOD - 0.0004)
    assert t.describe()["syncs_after_the_cycle_start_pct"] == 0.0 and t.quantile() <= 0.0005 + 1e-9
