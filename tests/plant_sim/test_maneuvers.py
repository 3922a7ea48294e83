"""Manoeuvre shapes, registry, CSV, ISO 3888-1 course and driver."""
import math

import pytest

from plant_sim.maneuvers import (DLC_DEFAULT_AMPLITUDE, NAMES, REGISTRY, Iso3888Course, make_maneuver)
from plant_sim.simulation import Plant

D = math.radians


def test_registry_names_and_defaults():
    for n in REGISTRY:
        m = make_maneuver(n)
        assert m.duration > 0 and m.speed == 13.9
    assert set(NAMES) >= {"dlc", "iso3888-1", "fishhook", "step-steer", "sine-dwell", "ramp-steer", "constant"}
    with pytest.raises(ValueError, match="unknown manoeuvre"):
        make_maneuver("slalom")
    with pytest.raises(ValueError, match="amplitude"):
        make_maneuver("dlc", amplitude_deg=90)


def test_dlc_two_opposite_full_sines():
    m = make_maneuver("dlc", amplitude_deg=3.0)
    a = D(3.0)
    assert m.delta(0.5) == 0.0
    assert m.delta(1.5) == pytest.approx(a)          # first quarter: left
    assert m.delta(2.5) == pytest.approx(-a)
    assert m.delta(3.5) == pytest.approx(-a)         # second period starts to the right
    assert m.delta(4.5) == pytest.approx(a)
    assert m.delta(5.5) == 0.0
    assert make_maneuver("dlc").amplitude_deg == DLC_DEFAULT_AMPLITUDE
    assert make_maneuver("dlc", amplitude_deg=-3.0).delta(1.5) == -m.delta(1.5)


def test_sine_with_dwell():
    m = make_maneuver("sine-dwell", amplitude_deg=5.0)
    t0, f = 0.5, 0.7
    assert m.delta(t0 + 0.25 / f) == pytest.approx(D(5.0))
    for dt in (0.0, 0.2, 0.49):                      # 500 ms dwell at the second peak
        assert m.delta(t0 + 0.75 / f + dt) == pytest.approx(-D(5.0))
    assert m.delta(t0 + 1 / f + 0.5 + 0.01) == 0.0


def test_fishhook_and_step_and_ramp():
    fh = make_maneuver("fishhook", amplitude_deg=6.0)
    ts = [i * 0.01 for i in range(800)]
    ds = [fh.delta(t) for t in ts]
    assert max(ds) == pytest.approx(D(6.0)) and min(ds) == pytest.approx(-D(6.0))
    assert ds.index(max(ds)) < ds.index(min(ds))
    st = make_maneuver("step-steer", amplitude_deg=2.0)
    assert st.delta(0.4) == 0.0 and st.delta(1.0) == pytest.approx(D(2.0))
    rp = make_maneuver("ramp-steer", amplitude_deg=4.0)
    assert rp.delta(2.5) == pytest.approx(D(2.0)) and rp.delta(20) == pytest.approx(D(4.0))


def test_csv_profile(tmp_path):
    f = tmp_path / "s.csv"
    f.write_text("t,delta_deg\n0,0\n1,2\n2,-2\n")
    m = make_maneuver(f"csv:{f}")
    assert m.delta(0.5) == pytest.approx(D(1.0)) and m.delta(5) == pytest.approx(D(-2.0))
    assert m.duration == 2.0
    assert make_maneuver(f"csv:{f}", amplitude_deg=4.0).delta(1.0) == pytest.approx(D(4.0))
    (tmp_path / "r.csv").write_text("t,delta_rad\n0,0\n1,0.1\n")
    assert make_maneuver(f"csv:{tmp_path / 'r.csv'}").delta(1.0) == pytest.approx(0.1)
    (tmp_path / "bad.csv").write_text("0,0\n0,1\n")
    with pytest.raises(ValueError, match="does not increase"):
        make_maneuver(f"csv:{tmp_path / 'bad.csv'}")


def test_iso3888_course_geometry():
    c = Iso3888Course(vehicle_width=1.3)
    wa, wb, wc = c.widths
    assert wb == pytest.approx(1.2 * 1.3 + 0.25)
    yb, yc = c.offsets
    assert yb == pytest.approx(3.5 + wb / 2) and yc == pytest.approx((wc - wa) / 2)
    s = c.sections
    assert [b - a for a, b in zip(s, s[1:])] == pytest.approx([15, 30, 25, 25, 15])
    assert c.centreline(s[2] + 1) == pytest.approx(yb)


def test_iso3888_driver_stays_in_the_lanes(table1):
    p = Plant(table1, make_maneuver("iso3888-1", speed=10.0), seed=0)
    c = p.maneuver.course
    s = c.sections
    worst = 0.0
    while p.t < p.maneuver.duration and not p.rolled_over:
        p.step(0.01)
        x = p.x_pos
        for lo, hi, yc, w in ((s[0], s[1], 0.0, c.widths[0]), (s[2], s[3], c.offsets[0], c.widths[1]),
                              (s[4], s[5], c.offsets[1], c.widths[2])):
            if lo <= x <= hi:
                worst = max(worst, abs(p.y_pos - yc) - w / 2)
    assert p.x_pos > s[5]
    assert worst < 0.3          # CoG within 0.3 m of each lane boundary (a tight course at 10 m/s)
