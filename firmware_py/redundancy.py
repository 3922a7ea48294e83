"""Analytic redundancy against value faults: a sensor that keeps a valid CRC but lies.

A gyro bias, a drifting gyro, a frozen output, a steering-angle or lateral-accelerometer
offset pass every transport check. A delta trike measures its motion twice over,
through different physics, and this monitor compares the copies:

- **yaw rate from the rear wheel speeds** (rigid-body kinematics of the rear axle; the
  wheels roll along the body x axis, so lateral slip does not enter)::

      r_w = (v_rr - v_rl) / (b_l + b_r)                                        (W1)

  valid only while neither rear wheel is braked (measured pressure below
  ``wheel_yaw_pressure_max_bar`` for ``wheel_yaw_settle_time``: a braked tyre slips,
  380 N/bar at ~35 kN per unit slip is 0.15 rad/s of error per bar at 14 m/s), and
  while the inner wheel is loaded (|RI| from a_y below ``wheel_yaw_ri_max``: an
  unloaded driven wheel slips, a lifted one stops).
- **yaw rate from the lateral acceleration**, a_y = v (beta_dot + r), so
  ``r - a_y / v = -beta_dot``                                                  (W2)
  exact but for the sideslip rate, which the band allows for: the rate of the
  sideslip the linear tyre model gives for the measured a_y, delta and r
  (beta_a = (a_y - D delta - h_r r) / h_b, eq. 28), times ``accel_yaw_allowance_gain``.
- **the steering model** in quasi-steady state: the steady-state yaw rate of the
  bicycle model, r_ss = v delta / (l (1 + K v^2)), against the (validated) yaw rate;
  this checks the steering angle (W3). K is the understeer gradient of the calibration.
- **a noisy sensor never repeats itself**: a MEMS gyro with noise sigma quantised to q
  repeats its last value with probability p = q / (2 sqrt(pi) sigma) (the density of
  the difference of two samples at 0, times q); n samples in a row bit-identical have
  probability p^(n-1). ``repeat_false_alarm`` fixes n: a frozen output is found in
  n frames, whatever the vehicle does (S: stuck).

Bands are derived, not tuned: each residual is low-passed with time constant tau
(``redundancy_filter_time``; a first-order filter with a = T/tau passes
sigma^2 a / (2 - a) of white noise of variance sigma^2), and the band is
``redundancy_sigmas`` filtered standard deviations of the residual's noise
(from the calibration's ``[sensors]`` figures) plus the named systematic allowance.
See docs/safety.md for the numbers.

Attribution: W1 decides between the gyro and a_y when it is valid (gyro against
wheels out of band: the gyro; W2 out of band while the gyro-vs-wheels residual explains
less than half of it: a_y). Without W1 a
disagreement of W2 cannot be attributed: both IMU signals are suspect
(``imu_inconsistent``: the RCU goes FAILSAFE, as before). A detected value fault is
held until the residual has been back in band for ``value_fault_recovery_time``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .calibration import Calibration


class ValueFaults(NamedTuple):
    """This cycle's verdict. ``gyro``/``accel_lat``/``steer``: that signal is invalid
    (a value fault); ``imu_inconsistent``: gyro and a_y disagree and nothing tells which
    is wrong. ``gyro_bias``: the yaw-rate residual against the wheels (rad/s, low-passed;
    nan while W1 is not valid). ``reasons``: one text per new finding."""

    gyro: bool
    accel_lat: bool
    steer: bool
    imu_inconsistent: bool
    gyro_bias: float
    reasons: tuple[str, ...]


NO_VALUE_FAULTS = ValueFaults(False, False, False, False, math.nan, ())


def filtered_sigma(sigma: float, period: float, tau: float) -> float:
    """Standard deviation of white noise (std ``sigma``, sampled every ``period`` s)
    after the first-order low-pass y += a (x - y), a = period / tau (a <= 1)."""
    a = min(1.0, period / tau)
    return sigma * math.sqrt(a / (2.0 - a))


def repeat_count(sigma: float, resolution: float, false_alarm: float) -> int:
    """Samples in a row, bit-identical, that a sensor with white noise ``sigma``
    quantised to ``resolution`` shows with probability below ``false_alarm``:
    p = resolution / (2 sqrt(pi) sigma) per repeat, n - 1 repeats."""
    p = min(0.999, resolution / (2.0 * math.sqrt(math.pi) * sigma))
    return 1 + max(1, math.ceil(math.log(false_alarm) / math.log(p)))


class Bands(NamedTuple):
    """The monitor's bands, derived from the calibration (module docstring)."""

    wheel_yaw: float          # rad/s, |r_gyro - r_w| (W1); W2's depends on v: accel_yaw_band(v)
    steer: float              # rad, |delta - delta_ss| absolute part (W3)
    repeats: dict[str, int]   # S: frames in a row bit-identical = frozen


class _Residual:
    """Low-passed residual with a band and a debounce. It (re)starts from 0, the value
    it has without a fault: starting from one noisy sample would be a false alarm."""

    __slots__ = ("value", "out_since")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.value, self.out_since = 0.0, None

    def update(self, x: float, a: float, band: float, now: float, debounce: float) -> bool:
        self.value += a * (x - self.value)
        if abs(self.value) > band:
            if self.out_since is None:
                self.out_since = now
            return now - self.out_since >= debounce - 1e-9
        self.out_since = None
        return False


class _Latch:
    """A value fault held until ``recovery`` s of clean cycles."""

    __slots__ = ("on", "clean_since")

    def __init__(self) -> None:
        self.on, self.clean_since = False, None

    def update(self, bad: bool, now: float, recovery: float) -> bool:
        if bad:
            self.on, self.clean_since = True, None
        elif self.on:
            if self.clean_since is None:
                self.clean_since = now
            if now - self.clean_since >= recovery - 1e-9:
                self.on, self.clean_since = False, None
        return self.on


class _Repeats:
    """Run length of bit-identical fresh samples of one signal."""

    __slots__ = ("last", "n")

    def __init__(self) -> None:
        self.last, self.n = None, 0

    def feed(self, x: float) -> int:
        if x == self.last:
            self.n += 1
        else:
            self.last, self.n = x, 1
        return self.n


class AnalyticRedundancy:
    """The value-fault monitor (module docstring). One :meth:`update` per cycle."""

    def __init__(self, cal: Calibration, period: float, resolution: dict[str, float]) -> None:
        p, s, vc = cal.vehicle, cal.sensors, cal.validation
        self.period = period
        self.vc = vc
        self.track = p.b_l + p.b_r
        self.l = p.l
        # understeer gradient K (s^2/m^2): r_ss = v delta / (l (1 + K v^2))
        self.K = p.m * (p.l_r * p.C_alpha_r - p.l_f * p.C_alpha_f) / (p.l ** 2 * p.C_alpha_f * p.C_alpha_r)
        self.hb = -(p.C_alpha_f + p.C_alpha_r) / p.m
        self.cd_m = (p.l_r * p.C_alpha_r - p.l_f * p.C_alpha_f) / p.m
        self.D = p.C_alpha_f / p.m
        self.rear_share = p.l_f / p.l           # the rear axle's share of m a_y (steady state)
        # yaw stiffness l_f^2 C_af + l_r^2 C_ar (N m/rad): J v / this is the yaw time constant
        self.yaw_stiffness = p.l_f ** 2 * p.C_alpha_f + p.l_r ** 2 * p.C_alpha_r
        # steady-state steering angle per unit brake yaw moment (rad/(N m)), see _steer_ss
        self.steer_per_moment = (p.C_alpha_f + p.C_alpha_r) / (p.l * p.C_alpha_f * p.C_alpha_r)
        tau, n = vc.redundancy_filter_time, vc.redundancy_sigmas
        self.a = min(1.0, period / tau)
        self.sr, self.say = s.yaw_rate, s.accel_lat
        sw = math.hypot(s.yaw_rate, math.sqrt(2.0) * s.wheel_speed / self.track)
        self.k_noise = n * filtered_sigma(1.0, period, tau)       # n sigma_f per unit sigma
        self.bands = Bands(
            wheel_yaw=self.k_noise * sw + vc.wheel_yaw_allowance,
            steer=self.k_noise * s.steer_angle + vc.steer_model_allowance,
            repeats={sig: repeat_count(sd, resolution[sig], vc.repeat_false_alarm)
                     for sig, sd in (("YawRate", s.yaw_rate), ("AccelLat", s.accel_lat),
                                     ("SteerAngle", s.steer_angle))})
        self._w1, self._w2, self._w3 = _Residual(), _Residual(), _Residual()
        self._beta_prev: float | None = None
        self._beta_rate = 0.0                    # rad/s, low-passed rate of the model sideslip
        self._moment_abs = 0.0                   # N m, low-passed |brake yaw moment|
        self._delta_prev: float | None = None
        self._delta_rate = 0.0                   # rad/s, low-passed steering rate
        self._slide_until = -math.inf
        self._unbraked_since: float | None = None
        self._latch = {k: _Latch() for k in ("gyro", "accel_lat", "steer", "imu")}
        self._rep = {k: _Repeats() for k in self.bands.repeats}
        self.gyro_bias = math.nan

    # --- witnesses -------------------------------------------------------------------
    def wheel_yaw_valid(self, now: float, pressure_max_bar: float, ri: float, rear_slip: float = 0.0) -> bool:
        """W1's validity: for the settle time, rear wheels unbraked, the inner wheel loaded
        (|RI| small: an unloaded or lifted driven wheel spins up and needs time to come
        back) and neither rear wheel slipping against the front one."""
        vc = self.vc
        if (pressure_max_bar > vc.wheel_yaw_pressure_max_bar or abs(ri) > vc.wheel_yaw_ri_max
                or rear_slip > vc.wheel_yaw_slip_max):
            self._unbraked_since = None
            return False
        if self._unbraked_since is None:
            self._unbraked_since = now
        return now - self._unbraked_since >= vc.wheel_yaw_settle_time - 1e-9

    def accel_yaw_band(self, v: float) -> float:
        """W2's band (rad/s) at speed v: the noise of r - a_y/v, plus the sideslip rate
        the residual contains by physics: the modelled one (linear tyres), and the one
        a brake yaw moment M_b causes before the tyres turn it into lateral force -- the
        yaw acceleration M_b/J over the yaw time constant J v / (l_f^2 C_af + l_r^2 C_ar)
        (low-passed |M_b|: a bang-bang law such as ``paper`` keeps the tyres in transients)."""
        vc = self.vc
        brake = vc.accel_yaw_brake_margin * v * self._moment_abs / self.yaw_stiffness
        return self.accel_yaw_band_quiet(v) + vc.accel_yaw_allowance_gain * abs(self._beta_rate) + brake

    def steer_ss(self, r: float, v: float, brake_moment: float) -> float:
        """Steady-state front-wheel angle (rad) of the linear bicycle model that gives
        yaw rate r at speed v with the brake yaw moment M_b (N m)::

            delta_ss = r l (1 + K v^2) / v - M_b (C_af + C_ar) / (l C_af C_ar)
        """
        return r * self.l * (1.0 + self.K * v * v) / v - brake_moment * self.steer_per_moment

    def _sliding(self, now: float, rear_slip: float) -> bool:
        """A rear tyre braked past its peak (or was, within the settle time): it has lost
        its lateral force, the rear slides, and the linear model's sideslip rate does not
        hold -- by at most the rear axle's lateral force m a_y l_f / l over m v."""
        if rear_slip > self.vc.accel_yaw_slip_max:
            self._slide_until = now + self.vc.wheel_yaw_settle_time
        return now < self._slide_until

    def _steer_rate(self, delta: float, dt: float) -> None:
        if self._delta_prev is not None:
            self._delta_rate += self.a * ((delta - self._delta_prev) / dt - self._delta_rate)
        self._delta_prev = delta

    def _sideslip_rate(self, ay: float, r: float, delta: float, v: float, dt: float) -> None:
        beta = (ay - self.D * delta - self.cd_m / v * r) / self.hb
        if self._beta_prev is not None and dt > 0:
            self._beta_rate += self.a * ((beta - self._beta_prev) / dt - self._beta_rate)
        self._beta_prev = beta

    def detection_band(self, signal: str, v: float) -> float:
        """The band a fault's effect on ``signal`` must exceed to be detectable in quiet
        driving at speed v (m/s): the widest of its witnesses' bands (the gyro: W1;
        a_y: W2 in m/s^2; the steering angle: W3)."""
        if signal == "YawRate":
            return max(self.bands.wheel_yaw, self.accel_yaw_band_quiet(v))
        if signal == "AccelLat":
            return v * self.accel_yaw_band_quiet(v)
        if signal == "SteerAngle":
            return self.bands.steer
        raise ValueError(f"no value-fault band for {signal!r}")

    def accel_yaw_band_quiet(self, v: float) -> float:
        """W2's band without a sideslip rate (straight or steady driving)."""
        return self.k_noise * math.hypot(self.sr, self.say / v) + self.vc.accel_yaw_allowance

    def frozen(self) -> bool:
        """A signal is frozen now (repeat count at or above its limit)."""
        return any(self._rep[k].n >= n for k, n in self.bands.repeats.items())

    # --- the cycle -------------------------------------------------------------------
    def reset(self) -> None:
        """Below the minimum speed or with invalid inputs: residuals restart (latches stay)."""
        for r in (self._w1, self._w2, self._w3):
            r.reset()
        self._beta_prev, self._beta_rate = None, 0.0
        self._moment_abs = 0.0
        self._delta_prev, self._delta_rate = None, 0.0
        self._unbraked_since = None
        self.gyro_bias = math.nan

    def update(self, now: float, dt: float, active: bool, imu_fresh: bool, steer_fresh: bool, yaw_rate: float,
               accel_lat: float, delta: float, wheel_rl: float, wheel_rr: float, v: float,
               pressure_max_bar: float, brake_moment: float, ri: float, rear_slip: float) -> ValueFaults:
        """One cycle. ``active``: inputs valid and above the minimum speed (else only the
        repeat counters run). Values in SI units, pressure in bar, ``brake_moment`` the
        yaw moment of the measured pressures (N m, tyre-limited), ``ri`` from a_y,
        ``rear_slip`` the larger longitudinal slip of the rear wheels (-)."""
        vc = self.vc
        reasons: list[str] = []
        stuck = self._repeats(imu_fresh, steer_fresh, yaw_rate, accel_lat, delta, reasons)
        gyro_bad = stuck["YawRate"]
        ay_bad = stuck["AccelLat"]
        steer_bad = stuck["SteerAngle"]
        inconsistent = False
        if active and dt > 0:
            self._moment_abs += self.a * (abs(brake_moment) - self._moment_abs)
            self._steer_rate(delta, dt)
            g, a_bad, s_bad, inc = self._residuals(now, dt, yaw_rate, accel_lat, delta, wheel_rl, wheel_rr, v,
                                                   pressure_max_bar, brake_moment, ri, rear_slip, reasons)
            gyro_bad, ay_bad, steer_bad, inconsistent = gyro_bad or g, ay_bad or a_bad, steer_bad or s_bad, inc
        else:
            self.reset()
        rec = vc.value_fault_recovery_time
        latch = self._latch
        return ValueFaults(latch["gyro"].update(gyro_bad, now, rec), latch["accel_lat"].update(ay_bad, now, rec),
                           latch["steer"].update(steer_bad, now, rec), latch["imu"].update(inconsistent, now, rec),
                           self.gyro_bias, tuple(reasons))

    def _repeats(self, imu_fresh: bool, steer_fresh: bool, yaw_rate: float, accel_lat: float, delta: float,
                 reasons: list[str]) -> dict[str, bool]:
        out = {}
        for sig, x, fresh in (("YawRate", yaw_rate, imu_fresh), ("AccelLat", accel_lat, imu_fresh),
                              ("SteerAngle", delta, steer_fresh)):
            rep = self._rep[sig]
            n = rep.feed(x) if fresh else rep.n
            out[sig] = n >= self.bands.repeats[sig]
            if out[sig] and fresh and n == self.bands.repeats[sig]:
                reasons.append(f"{sig} frozen ({n} identical samples)")
        return out

    def _residuals(self, now: float, dt: float, r: float, ay: float, delta: float, v_rl: float, v_rr: float,
                   v: float, pressure_max_bar: float, brake_moment: float, ri: float, rear_slip: float,
                   reasons: list[str]) -> tuple[bool, bool, bool, bool]:
        vc, a = self.vc, self.a
        deb = vc.redundancy_debounce_time
        self._sideslip_rate(ay, r, delta, v, dt)
        gyro_bad = ay_bad = steer_bad = inconsistent = False
        # W1: gyro against the rear wheels
        w1 = self.wheel_yaw_valid(now, pressure_max_bar, ri, rear_slip)
        if w1:
            r_w = (v_rr - v_rl) / self.track
            band = self.bands.wheel_yaw + vc.wheel_yaw_allowance_ri * abs(ri)   # drive slip grows with load transfer
            gyro_bad = self._w1.update(r - r_w, a, band, now, deb)
            self.gyro_bias = self._w1.value
            if gyro_bad:
                reasons.append(f"yaw rate disagrees with the rear wheels by {self._w1.value:+.3f} rad/s")
        else:
            self._w1.reset()
            self.gyro_bias = math.nan
        # W2: gyro against a_y / v (the same residual, in m/s^2, judges a_y once W1 clears the
        # gyro); not near a lift, where the rolling body tilts the accelerometer (g sin phi),
        # nor with a rear tyre braked past its peak (no cornering stiffness: the rear slides)
        w2 = self._w2
        # a rear tyre past its peak, or all tyres beyond the linear range: the rear slides
        sliding = self._sliding(now, rear_slip if abs(ay) <= vc.steer_check_accel_max else math.inf)
        # and only quasi-steady: a counter-steer drives a sideslip rate through a_y = 0
        if (abs(ri) <= vc.accel_yaw_ri_max and abs(ay) <= vc.accel_yaw_accel_max
                and abs(self._delta_rate) <= vc.accel_yaw_steer_rate_max):
            band = self.accel_yaw_band(v) + (abs(ay) * self.rear_share / v if sliding else 0.0)
            w2_bad = w2.update(r - ay / v, a, band, now, deb)
        else:
            w2.update(r - ay / v, a, math.inf, now, deb)
            w2_bad = False
        if w2_bad:
            # with a faulty gyro both residuals carry its error (same filter); with a faulty
            # a_y the wheels side with the gyro: its residual explains under half of W2's
            if w1 and not gyro_bad and abs(self._w1.value) < 0.5 * abs(w2.value):
                ay_bad = True
                reasons.append(f"a_y disagrees with v x yaw rate by {-self._w2.value * v:+.2f} m/s^2")
            elif not w1:
                inconsistent = True     # nothing tells which of the two is wrong
                reasons.append("yaw rate disagrees with a_y / v (redundancy W2, no wheel witness)")
        # W3: steering angle against the steady-state steering model (linear, quasi-steady)
        if not (gyro_bad or inconsistent) and abs(ay) <= vc.steer_check_accel_max:
            r_ref = r_w if w1 else r
            from_yaw = self.steer_ss(r_ref, v, 0.0)
            from_moment = brake_moment * self.steer_per_moment
            delta_ss = from_yaw - from_moment
            # the brake moment's part is only as good as the tyre-limited moment: allowed in full
            band = self.bands.steer + vc.steer_model_allowance_rel * abs(from_yaw) + abs(from_moment)
            # quasi-steady, and no sliding rear: the yaw rate then comes from the steering
            quasi_steady = (abs(self._beta_rate) <= vc.steer_check_beta_rate_max
                            and abs(self._delta_rate) <= vc.steer_check_steer_rate_max and not sliding)
            if quasi_steady:
                steer_bad = self._w3.update(delta - delta_ss, a, band, now, deb)
                if steer_bad:
                    reasons.append(f"steering angle disagrees with the yaw rate by {self._w3.value:+.4f} rad")
            else:
                self._w3.reset()
        else:
            self._w3.reset()
        return gyro_bad, ay_bad, steer_bad, inconsistent
