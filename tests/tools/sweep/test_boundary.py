"""The boundary search against known outcome functions (no simulation)."""
import random

import pytest

from tools.sweep.boundary import BoundarySearch, coarse_amplitudes
from tools.sweep.case import Case

BASE = Case("dlc", 13.9, 0.0, "off")


def _drive(search: BoundarySearch, level_of, shuffle: int | None = None) -> list[float]:
    """Feed the search until done, each round's outcomes in order (or shuffled by the seed
    ``shuffle``, as workers may return them); returns the amplitudes it asked for."""
    rng = random.Random(shuffle)
    asked = []
    while not search.done:
        want = search.wanted()
        assert want, "search stalled"
        if shuffle is not None:
            rng.shuffle(want)
        for a in want:
            asked.append(a)
            search.observe(a, level_of(a))
    return asked


def test_coarse_amplitudes_are_geometric_and_span_the_bracket():
    c = coarse_amplitudes(0.5, 30.0, 24)
    assert c[0] == 0.5 and c[-1] == 30.0 and len(c) == 24
    ratios = [b / a for a, b in zip(c, c[1:])]
    assert max(ratios) - min(ratios) < 1e-3


@pytest.mark.parametrize("lift, roll", [(3.19, 3.75), (0.8, 29.0), (12.345, 12.4)])
def test_finds_both_onsets_to_the_tolerance(lift, roll):
    s = BoundarySearch(BASE, coarse_amplitudes(0.5, 30.0, 24), 0.02)
    _drive(s, lambda a: 2 if a >= roll else 1 if a >= lift else 0)
    r = s.result()
    assert lift <= r["lift_onset_deg"] <= lift + 0.02
    assert roll <= r["rollover_onset_deg"] <= roll + 0.02
    assert not r["nonmonotonic"] and r["notes"] == []
    lo, hi = r["lift_bracket_deg"]
    assert lo < lift <= hi and hi - lo <= 0.02 + 1e-9


def test_probes_count_is_coarse_plus_two_bisections():
    coarse = coarse_amplitudes(0.5, 30.0, 24)
    s = BoundarySearch(BASE, coarse, 0.02)
    asked = _drive(s, lambda a: 2 if a >= 3.75 else 1 if a >= 3.19 else 0)
    assert len(asked) == len(set(asked))            # never the same amplitude twice
    assert 24 < len(asked) <= 24 + 2 * 7            # log2(0.2 * 3.5 / 0.02) < 6 steps each


def test_no_onset_in_the_bracket_is_null_with_a_note():
    s = BoundarySearch(BASE, coarse_amplitudes(0.5, 30.0, 10), 0.02)
    _drive(s, lambda a: 1 if a >= 2.0 else 0)
    r = s.result()
    assert r["rollover_onset_deg"] is None and "no rollover up to 30" in " ".join(r["notes"])
    assert r["lift_onset_deg"] is not None


def test_non_monotonic_outcome_is_reported():
    # a law that fails at 5-6 deg but holds again from 8 deg: lift onset is the first change
    s = BoundarySearch(BASE, coarse_amplitudes(1.0, 20.0, 16), 0.02)
    _drive(s, lambda a: 1 if 5.0 <= a < 8.0 or a >= 15.0 else 0)
    r = s.result()
    assert 5.0 <= r["lift_onset_deg"] <= 5.02
    assert r["nonmonotonic"] and any("non-monotonic" in n for n in r["notes"])


def test_lift_probe_that_rolls_over_narrows_the_rollover_bracket_too():
    s = BoundarySearch(BASE, coarse_amplitudes(0.5, 30.0, 24), 0.02)
    seen = _drive(s, lambda a: 2 if a >= 3.3 else 1 if a >= 3.2 else 0)
    r = s.result()
    assert 3.2 <= r["lift_onset_deg"] <= 3.22 and 3.3 <= r["rollover_onset_deg"] <= 3.32
    assert len(seen) < 24 + 2 * 7


def test_error_row_stops_that_bisection_with_a_note():
    s = BoundarySearch(BASE, coarse_amplitudes(0.5, 30.0, 12), 0.02)
    _drive(s, lambda a: None if 3.0 < a < 3.9 and round(a, 1) != a else 2 if a >= 3.75 else 1 if a >= 3.19 else 0)
    r = s.result()
    assert any("error" in n for n in r["notes"])


def test_a_rollover_met_below_a_lift_only_pocket_moves_the_rollover_onset_down():
    # wet-road fishhook (law5's trace): rolls over from 2.80, only lifts at 3.20-3.30, rolls
    # over again from 3.35: a coarse point in the pocket must not hide the first rollover
    def level(a):
        if a < 2.65:
            return 0
        if a < 2.80 or 3.20 <= a < 3.35:
            return 1
        return 2
    coarse = coarse_amplitudes(1.0, 10.0, 8)          # 1.0 1.39 1.93 2.68 3.73 ...: no point in the pocket
    coarse = tuple(sorted(set(coarse) | {3.25}))      # ... and one inside it, as the sweep's was
    s = BoundarySearch(BASE, coarse, 0.02)
    _drive(s, level)
    r = s.result()
    assert 2.65 <= r["lift_onset_deg"] <= 2.67
    assert 2.80 <= r["rollover_onset_deg"] <= 2.82
    assert r["nonmonotonic"] and any("no rollover at 3.25" in n for n in r["notes"])


def test_a_rollover_only_between_coarse_points_is_found_by_the_lift_search():
    # no coarse point rolls over, but a lift-bisection probe does: the onset is not null
    s = BoundarySearch(BASE, (1.0, 2.0, 4.0), 0.02)
    _drive(s, lambda a: 0 if a < 2.9 else 2 if a < 3.0 else 1)
    r = s.result()
    assert 2.9 <= r["lift_onset_deg"] <= 2.92
    assert 2.9 <= r["rollover_onset_deg"] <= 2.92
    assert not any("no rollover up to" in n for n in r["notes"])
    assert r["nonmonotonic"]


@pytest.mark.parametrize("lift, roll", [(2.65, 2.80), (3.19, 3.75), (6.25, 10.58)])
def test_the_result_does_not_depend_on_the_order_outcomes_arrive_in(lift, roll):
    def level(a):
        return 0 if a < lift else 1 if a < roll or 1.2 * roll <= a < 1.25 * roll else 2
    coarse = coarse_amplitudes(0.5, 30.0, 12)
    runs = []
    for shuffle in (None, 1, 2, 3, 4, 5):
        s = BoundarySearch(BASE, coarse, 0.02)
        runs.append((sorted(_drive(s, level, shuffle)), s.result()))
    assert all(r == runs[0] for r in runs[1:])


def test_a_round_is_asked_only_when_the_last_is_observed():
    s = BoundarySearch(BASE, (1.0, 2.0, 4.0, 8.0), 0.02)
    first = s.wanted()
    assert first == [1.0, 2.0, 4.0, 8.0] and s.wanted() == []
    for a in first[:-1]:
        s.observe(a, 0 if a < 3 else 2)
    assert s.wanted() == []
    s.observe(8.0, 2)
    assert s.wanted()
