"""Steering manoeuvres: the front road-wheel angle delta(t), in rad, + = left.

Amplitudes are given in DEGREES at the road wheel and are signed (+ = first steer to
the left). ``make_maneuver(name, amplitude_deg=None, speed=13.9, duration=None)``
builds one from the registry; ``None`` takes the manoeuvre's default.

=============  ========================================================  ===========
name           shape                                                     default A
=============  ========================================================  ===========
dlc            the paper's double lane change (Fig. 5): after 1 s         3.5 deg
               straight, one full sine period (T = 2 s) then the
               opposite one: delta = A sin(2 pi t'/T), then -A sin(...)
iso3888-1      closed loop: a preview driver follows the ISO 3888-1       25 deg
               cone path (15/30/25/25/15 m; lane B offset 3.5 m + half   (steer limit)
               its width 1.2 w + 0.25; lane C offset (w_C - w_A)/2);
               sign of A = side of the lane change
fishhook       NHTSA fishhook: ramp to A at 45 deg/s (720 deg/s at a     11.7 deg
               16:1 hand wheel), 250 ms dwell, ramp to -A, 3 s hold,
               back to 0; A = 6.5 x delta(0.3 g) for Table I at 13.9 m/s
step-steer     ramp to A at 40 deg/s from t = 0.5 s, hold. Table I at        2 deg
               13.9 m/s: outcomes depend on roll compliance (see tests)
sine-dwell     FMVSS 126: 0.7 Hz sine, 500 ms dwell at its second peak    11.7 deg
               (3/4 period), then the last quarter; A = 6.5 x delta(0.3 g)
ramp-steer     slowly increasing steer, 1 deg/s from t = 0.5 s up to A,   8 deg
               then held (quasi-static: ISO 4138 / NHTSA SIS)
constant       delta = A from t = 0                                       1 deg
csv:FILE       (time s, delta) rows, linear interpolation, held after    profile
               the end; delta in degrees (header ``t,delta_rad`` for rad);
               A given: the profile is scaled so its peak |delta| = |A|
=============  ========================================================  ===========

Default dlc amplitude: 3.5 deg, the paper-demo amplitude the issues' bars are written for.
With the compliant body (roll on the tyres, tyre relaxation; Table I, 13.9 m/s, no
controller; tests/plant_sim/test_dynamics.py checks 2.6 / 3.2 / 3.6 deg): first lift between
2.8 and 2.9 deg, lift and touchdown up to 3.4 deg, rollover from ~3.45 deg, so 3.5 deg rolls
the uncontrolled trike over. The rigid body of the earlier plant lifted at 3.19 deg and
rolled from 3.75 deg: the ~1.5 deg of body roll at lift costs ~5 % of the lift threshold
and the lightly damped roll mode overshoots.

delta(0.3 g) = 0.3 g / (G_r v) = 1.80 deg for Table I at 13.9 m/s (G_r = 6.73 1/s).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

DEFAULT_SPEED = 13.9
_D2R = math.pi / 180.0

DLC_DEFAULT_AMPLITUDE = 3.5   # deg; lifts from ~2.85, rolls over from ~3.45 (Table I, 13.9 m/s)


@dataclass
class Maneuver:
    """A steering manoeuvre. ``delta(t, plant=None)`` returns the road-wheel angle in rad;
    closed-loop manoeuvres (``needs_state``) read the plant's position and heading."""

    name: str
    amplitude_deg: float
    speed: float
    duration: float
    profile: Callable[[float], float] = field(repr=False, default=lambda t: 0.0)
    needs_state: bool = False
    description: str = ""
    throttle: str | None = None     # driver throttle mode this manoeuvre needs (None: the vehicle file's)

    def delta(self, t: float, plant=None) -> float:
        return self.profile(t)

    def reset(self) -> None:
        """Forget any internal state (closed-loop drivers); called when a plant starts."""

    def mirrored(self) -> "Maneuver":
        return make_maneuver(self.name, amplitude_deg=-self.amplitude_deg, speed=self.speed,
                             duration=self.duration)


# ---------------------------------------------------------------- open-loop shapes
def _dlc(A: float, t0: float = 1.0, period: float = 2.0) -> Callable[[float], float]:
    a = A * _D2R
    w = 2.0 * math.pi / period

    def f(t: float) -> float:
        tt = t - t0
        if tt <= 0.0 or tt >= 2.0 * period:
            return 0.0
        if tt < period:
            return a * math.sin(w * tt)
        return -a * math.sin(w * (tt - period))
    return f


def _ramp_hold(A: float, t0: float, rate_deg_s: float) -> Callable[[float], float]:
    a = A * _D2R
    t_rise = abs(A) / rate_deg_s if rate_deg_s > 0 else 0.0

    def f(t: float) -> float:
        tt = t - t0
        if tt <= 0.0:
            return 0.0
        if tt >= t_rise:
            return a
        return a * tt / t_rise
    return f


def _fishhook(A: float, t0: float = 0.5, rate_deg_s: float = 45.0, dwell: float = 0.25,
              hold: float = 3.0) -> Callable[[float], float]:
    a = A * _D2R
    rate = rate_deg_s * _D2R
    t1 = abs(a) / rate               # 0 -> A
    t2 = t1 + dwell                  # dwell
    t3 = t2 + 2.0 * abs(a) / rate    # A -> -A
    t4 = t3 + hold                   # hold -A
    t5 = t4 + abs(a) / rate          # back to 0
    sgn = 1.0 if a >= 0 else -1.0

    def f(t: float) -> float:
        tt = t - t0
        if tt <= 0.0 or tt >= t5:
            return 0.0
        if tt < t1:
            return sgn * rate * tt
        if tt < t2:
            return a
        if tt < t3:
            return a - sgn * rate * (tt - t2)
        if tt < t4:
            return -a
        return -a + sgn * rate * (tt - t4)
    return f


def _sine_dwell(A: float, t0: float = 0.5, freq: float = 0.7, dwell: float = 0.5) -> Callable[[float], float]:
    a = A * _D2R
    w = 2.0 * math.pi * freq
    t_peak2 = 0.75 / freq            # second peak (-A) at 3/4 period
    t_end = 1.0 / freq + dwell

    def f(t: float) -> float:
        tt = t - t0
        if tt <= 0.0 or tt >= t_end:
            return 0.0
        if tt < t_peak2:
            return a * math.sin(w * tt)
        if tt < t_peak2 + dwell:
            return -a
        return a * math.sin(w * (tt - dwell))
    return f


def _constant(A: float) -> Callable[[float], float]:
    a = A * _D2R
    return lambda t: a


MAX_ROAD_WHEEL_ANGLE_DEG = 45.0   # |delta| any manoeuvre may ask for (amplitude or CSV profile)


def load_csv_profile(path: str | Path) -> tuple[list[float], list[float]]:
    """(times, deltas in rad) from a CSV of (time, delta). A first row that is not numeric
    is a header; a header naming ``delta_rad`` (or ``rad``) means radians, else degrees."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"manoeuvre file {p} not found")
    ts: list[float] = []
    ds: list[float] = []
    scale = _D2R
    try:
        with open(p, newline="", encoding="utf-8") as fh:
            rows = list(enumerate(csv.reader(fh)))
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a CSV text file (binary data)") from None
    for i, row in rows:
        if not row or row[0].strip().startswith("#"):
            continue
        try:
            t, d = float(row[0]), float(row[1])
        except (ValueError, IndexError):
            if i == 0 or not ts:
                if any("rad" in c.lower() and "deg" not in c.lower() for c in row[1:2]):
                    scale = 1.0
                continue
            raise ValueError(f"{p}: line {i + 1}: expected 'time, delta', got {row!r}") from None
        if ts and t <= ts[-1]:
            raise ValueError(f"{p}: line {i + 1}: time {t} does not increase")
        if not (math.isfinite(t) and math.isfinite(d)):
            raise ValueError(f"{p}: line {i + 1}: non-finite value")
        if abs(d * scale) > MAX_ROAD_WHEEL_ANGLE_DEG * _D2R + 1e-12:
            unit = "rad" if scale == 1.0 else "deg"
            raise ValueError(f"{p}: line {i + 1}: delta {d:g} {unit} is beyond the "
                             f"±{MAX_ROAD_WHEEL_ANGLE_DEG:g} deg road-wheel limit")
        ts.append(t)
        ds.append(d)
    if len(ts) < 2:
        raise ValueError(f"{p}: needs at least two (time, delta) rows")
    return ts, [d * scale for d in ds]


def _interp(ts: list[float], ds: list[float]) -> Callable[[float], float]:
    import bisect

    def f(t: float) -> float:
        if t <= ts[0]:
            return ds[0]
        if t >= ts[-1]:
            return ds[-1]
        i = bisect.bisect_right(ts, t)
        t0, t1 = ts[i - 1], ts[i]
        return ds[i - 1] + (ds[i] - ds[i - 1]) * (t - t0) / (t1 - t0)
    return f


# ------------------------------------------------------------------- ISO 3888-1
@dataclass(frozen=True)
class Iso3888Course:
    """ISO 3888-1 double lane change geometry (facts.md; as Project Chrono codes it)."""

    vehicle_width: float = 1.3
    start: float = 20.0              # x of the entry of lane A (run-up before it)
    left: bool = True

    @property
    def widths(self) -> tuple[float, float, float]:
        w = self.vehicle_width
        return 1.1 * w + 0.25, 1.2 * w + 0.25, 1.3 * w + 0.25

    @property
    def sections(self) -> tuple[float, ...]:
        """x of: A entry, A exit, B entry, B exit, C entry, C exit (15/30/25/25/15 m)."""
        s = self.start
        return (s, s + 15.0, s + 45.0, s + 70.0, s + 95.0, s + 110.0)

    @property
    def offsets(self) -> tuple[float, float]:
        """Lateral centre-line offsets of lanes B and C from lane A."""
        wa, wb, wc = self.widths
        sgn = 1.0 if self.left else -1.0
        return sgn * (wb / 2.0 + 3.5), sgn * (wc - wa) / 2.0

    def centreline(self, x: float) -> float:
        """Lane centre y(x), with half-cosine transitions across the two gaps."""
        a0, a1, b0, b1, c0, _ = self.sections
        yb, yc = self.offsets
        if x <= a1:
            return 0.0
        if x < b0:
            return yb * 0.5 * (1.0 - math.cos(math.pi * (x - a1) / (b0 - a1)))
        if x <= b1:
            return yb
        if x < c0:
            return yb + (yc - yb) * 0.5 * (1.0 - math.cos(math.pi * (x - b1) / (c0 - b1)))
        return yc

    def cones(self) -> list[tuple[float, float, float]]:
        """(x, y_left_boundary, y_right_boundary) at the six gate lines."""
        wa, wb, wc = self.widths
        yb, yc = self.offsets
        xs = self.sections
        out = []
        for x, yc_, w in zip(xs, (0.0, 0.0, yb, yb, yc, yc), (wa, wa, wb, wb, wc, wc)):
            out.append((x, yc_ + w / 2.0, yc_ - w / 2.0))
        return out


class Iso3888Maneuver(Maneuver):
    """Closed loop: the preview driver of :mod:`.driver` follows the course centre line."""

    def __init__(self, amplitude_deg: float, speed: float, duration: float | None,
                 vehicle_width: float = 1.3) -> None:
        course = Iso3888Course(vehicle_width=vehicle_width, left=amplitude_deg >= 0)
        dur = duration if duration is not None else (course.sections[-1] + 25.0) / max(speed, 1.0)
        super().__init__("iso3888-1", amplitude_deg, speed, dur, needs_state=True,
                         description="ISO 3888-1 double lane change, preview driver")
        self.course = course
        self._driver = None

    def reset(self) -> None:
        self._driver = None

    def delta(self, t: float, plant=None) -> float:
        if plant is None:
            raise ValueError("iso3888-1 is closed loop: delta() needs the plant (position, heading)")
        if self._driver is None:
            from .driver import PreviewDriver

            cfg = plant.config
            if abs(cfg.vehicle.width - self.course.vehicle_width) > 1e-9:
                self.course = Iso3888Course(vehicle_width=cfg.vehicle.width, left=self.course.left)
            self._driver = PreviewDriver(self.course.centreline, cfg.vehicle.l, cfg.driver,
                                         abs(self.amplitude_deg) * _D2R)
        return self._driver.steer(t, plant.x_pos, plant.y_pos, plant.psi, plant.speed)

    def mirrored(self) -> "Maneuver":
        return Iso3888Maneuver(-self.amplitude_deg, self.speed, self.duration, self.course.vehicle_width)


# --------------------------------------------------------------------- registry
@dataclass(frozen=True)
class _Entry:
    default_amplitude: float
    default_duration: Callable[[float], float]   # of |A|
    build: Callable[[float], Callable[[float], float]]
    description: str
    throttle: str | None = None


REGISTRY: dict[str, _Entry] = {
    "dlc": _Entry(DLC_DEFAULT_AMPLITUDE, lambda A: 6.0, _dlc,
                  "double lane change: two opposite full sine periods (T = 2 s) after 1 s"),
    "fishhook": _Entry(11.7, lambda A: 0.5 + 4 * A / 45.0 + 0.25 + 3.0 + 1.0, _fishhook,
                       "NHTSA fishhook: 45 deg/s to A, 250 ms dwell, to -A, 3 s hold"),
    "step-steer": _Entry(2.0, lambda A: 4.0, lambda A: _ramp_hold(A, 0.5, 40.0),
                         "step steer: ramp to A at 40 deg/s at t = 0.5 s, hold"),
    "sine-dwell": _Entry(11.7, lambda A: 4.0, _sine_dwell,
                         "FMVSS 126 sine with dwell: 0.7 Hz, 500 ms dwell at the second peak"),
    "ramp-steer": _Entry(8.0, lambda A: 0.5 + A / 1.0 + 1.0, lambda A: _ramp_hold(A, 0.5, 1.0),
                         "slowly increasing steer, 1 deg/s up to A, then held, at constant speed "
                         "(speed-holding driver: its lift a_y is the quasi-static threshold)", "speed"),
    "constant": _Entry(1.0, lambda A: 5.0, _constant, "constant steer A"),
}
NAMES = tuple(REGISTRY) + ("iso3888-1", "csv:FILE")


def make_maneuver(name: str, amplitude_deg: float | None = None, speed: float = DEFAULT_SPEED,
                  duration: float | None = None, vehicle_width: float = 1.3) -> Maneuver:
    """A manoeuvre by name (see the module table). ``amplitude_deg`` signed, at the road
    wheel; ``speed`` is the initial speed (m/s); ``duration`` in s (None: default)."""
    if speed is None:
        speed = DEFAULT_SPEED
    if not (math.isfinite(speed) and 0.0 <= speed <= 60.0):
        raise ValueError(f"speed {speed} m/s is out of range (allowed: 0 .. 60 m/s)")
    lim = MAX_ROAD_WHEEL_ANGLE_DEG
    if amplitude_deg is not None and not (math.isfinite(amplitude_deg) and abs(amplitude_deg) <= lim):
        raise ValueError(f"amplitude {amplitude_deg} deg is out of range (allowed: -{lim:g} .. {lim:g} deg "
                         "at the road wheel)")
    if duration is not None and not (math.isfinite(duration) and 0.0 < duration <= 3600.0):
        raise ValueError(f"duration {duration} s is out of range (allowed: 0 .. 3600 s)")
    if name.startswith("csv:"):
        ts, ds = load_csv_profile(name[4:])
        if amplitude_deg is not None:
            peak = max(abs(d) for d in ds)
            if peak > 0:
                k = abs(amplitude_deg) * _D2R / peak * (1.0 if amplitude_deg >= 0 else -1.0)
                ds = [d * k for d in ds]
        A = max((abs(d) for d in ds), default=0.0) / _D2R if amplitude_deg is None else amplitude_deg
        return Maneuver(name, A, speed, duration if duration is not None else ts[-1], _interp(ts, ds),
                        description=f"steering profile from {name[4:]}")
    if name == "iso3888-1":
        A = 25.0 if amplitude_deg is None else amplitude_deg
        return Iso3888Maneuver(A, speed, duration, vehicle_width)
    if name not in REGISTRY:
        raise ValueError(f"unknown manoeuvre {name!r} (allowed: {', '.join(NAMES)})")
    e = REGISTRY[name]
    A = e.default_amplitude if amplitude_deg is None else float(amplitude_deg)
    dur = duration if duration is not None else e.default_duration(abs(A))
    return Maneuver(name, A, speed, dur, e.build(A), description=e.description, throttle=e.throttle)
