"""Analytic redundancy against value faults: a sensor that keeps a valid CRC but lies.

A gyro bias, a drifting gyro, a frozen output, a steering-angle or lateral-accelerometer
offset pass every transport check. A delta trike measures its motion several times
over, through different physics, and this monitor compares the copies. Slip angles
(front ``alpha_f = delta - (v_y + l_f r)/v``, rear axle ``alpha_r = -(v_y - l_r r)/v``)
come from the lateral forces the measurements imply (the linear tyres of the
calibration), so the witnesses hold in manoeuvres, not only in steady state::

    F_yf = (m a_y l_r + J r_dot - M_b) / l      F_yr = (m a_y l_f - J r_dot + M_b) / l
    alpha_f = F_yf / C_af                       alpha_r = F_yr / C_ar

(M_b the brake yaw moment of the measured pressures, eq. 10; sums of the two axle
equations F_yf + F_yr = m a_y and l_f F_yf - l_r F_yr + M_b = J r_dot).

- **W1, the rear wheels** (rigid rear axle, wheels along the body x axis)::

      r_w = (v_rr - v_rl) / (b_l + b_r)

  valid only while neither rear wheel is braked (for ``wheel_yaw_settle_time``), the
  inner one is loaded (|RI| small) and neither slips against the front wheel.
- **W2, the sideslip kinematics**: a_y = v (beta_dot + r) with the sideslip of the two
  axles' kinematics, l beta = l_r delta - l_r alpha_f - l_f alpha_r, so::

      r - a_y / v + beta_dot = 0,   beta = (l_r delta - (l_r alpha_f + l_f alpha_r)) / l

  It checks the gyro against a_y in transients (the old a_y/v check needed
  quasi-steady driving); a steering offset does not enter (only delta_dot does).
- **W3, the front-axle kinematics** (the front wheel is never braked by the RCU; its
  speed is v): l r / v = delta - alpha_f + alpha_r, so::

      r_k = v (delta - alpha_f + alpha_r) / l

  It checks the gyro and the steering angle, in manoeuvres and under rear braking
  (the brake moment enters the slip angles); a_y hardly enters, by
  m (l_r/C_af - l_f/C_ar) / l = 2e-4 rad per m/s^2 (Table I is nearly neutral).
- **S: a noisy sensor never repeats itself**: a MEMS gyro with noise sigma quantised to q
  repeats its last value with probability p = q / (2 sqrt(pi) sigma); n samples in a row
  bit-identical have probability p^(n-1); ``repeat_false_alarm`` fixes n.

Tyre relaxation (``tyre_relaxation_length`` sigma): the forces follow the kinematic slip
angles through a first-order lag sigma / v, so W2 and W3 compare the lagged kinematic
side, L[r], L[delta], L[a_y/v], with the forces (no derivative of a force is needed).

Bands are derived, not tuned: each residual is low-passed (``redundancy_filter_time``
tau; y += a (x - y), a = T/tau) and the band is ``redundancy_sigmas`` filtered standard
deviations of its noise (``[sensors]``, through the residual's own difference kernel:
:func:`kernel_sigma`), plus named allowances: what the linear tyre misses -- the extra
slip angle of a Magic-Formula tyre (shape ``tyre_shape_factor``) at its utilisation on
the lowest design friction ``tyre_friction_min`` (:func:`slip_ratio`); the brake moment's
uncertainty; the body roll the accelerometer sees near a lift. Beyond
``tyre_utilisation_max`` on that friction no linear model is a witness (W2, W3 pause).

Attribution (signatures): a gyro fault moves W1, W2 and W3; a steering offset only W3;
an a_y offset only W2. Gyro: W1 out, or W2 and W3 out with the same sign. Steering: W3
out while W2 (or W1) agrees with the gyro; a_y: W2 out while W3 (or W1) agrees. A
disagreement nothing attributes is ``imu_inconsistent`` (the RCU goes FAILSAFE). A
detected value fault is held until ``value_fault_recovery_time`` of cycles in a row in
which a witness judged the signal clean (a paused witness vouches for nothing).

A rear wheel past its peak (locked, or spinning) leaves the axle's side force on the
other one, whose load is its share of the rear axle's, b_r/b + RI/2 for the left one
(:meth:`AnalyticRedundancy.carrier_share`): a locked outer wheel in a turn leaves it on
the unloaded inner wheel, whose friction on mu_min the gate checks; beyond it, W2 and W3
pause for the settle time (the slip angle comes back only as the wheel spins up).
See docs/safety.md for the numbers.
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



def kernel_sigma(g0: float, g1: float, a: float) -> float:
    """Standard deviation, per unit sigma of white input noise x, of the low-passed
    two-tap signal g0 x_k + g1 x_(k-1) (y += a (s - y)): the impulse response is
    a g0, then a (1 - a)^(j-1) ((1 - a) g0 + g1), so its energy is
    a^2 g0^2 + a ((1 - a) g0 + g1)^2 / (2 - a). (g0, g1) = (1, 0) gives
    :func:`filtered_sigma`; (1/T, -1/T) a low-passed difference quotient."""
    return math.sqrt(a * a * g0 * g0 + a * ((1.0 - a) * g0 + g1) ** 2 / (2.0 - a))


def slip_ratio(u: float, shape: float) -> float:
    """Slip angle of a Magic-Formula tyre F = D sin(C atan(B alpha)) over the linear
    one F / (B C D) at utilisation u = F / D (0 <= u < 1; shape C > 1)::

        x = B alpha = tan(asin(u) / C),   ratio = C x / u   (-> 1 as u -> 0)

    e.g. C = 1.3: 1.11 at u = 0.5, 1.26 at 0.7, 1.68 at 0.9, 3.4 at 1."""
    u = min(abs(u), 1.0)
    if u < 1e-6:
        return 1.0
    return shape * math.tan(math.asin(u) / shape) / u


class Bands(NamedTuple):
    """The monitor's fixed bands, derived from the calibration (module docstring);
    those of W2 and W3 depend on the speed and the tyres' state: see
    :meth:`AnalyticRedundancy.sideslip_band_quiet`, :meth:`AnalyticRedundancy.kinematic_band_quiet`."""

    wheel_yaw: float          # rad/s, |r_gyro - r_w| (W1), without the speed-proportional drive-slip part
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
    """A value fault held until ``recovery`` s of clean cycles in a row, clean meaning a
    witness judged the signal and found it in band: a paused witness vouches for nothing
    (a fault found on the straight must not expire while the manoeuvre pauses W2 and W3)."""

    __slots__ = ("on", "clean_since")

    def __init__(self) -> None:
        self.on, self.clean_since = False, None

    def update(self, bad: bool, now: float, recovery: float, judged: bool = True) -> bool:
        if bad:
            self.on, self.clean_since = True, None
        elif self.on and not judged:
            self.clean_since = None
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


class _Lag:
    """The tyres' relaxation: y += a_s (x - y), a_s = dt v / sigma, from the first sample."""

    __slots__ = ("y",)

    def __init__(self) -> None:
        self.y: float | None = None

    def step(self, x: float, a_s: float) -> float:
        self.y = x if self.y is None else self.y + a_s * (x - self.y)
        return self.y


def _explained(a: tuple[bool | None, float], b: tuple[bool | None, float], e: float) -> bool:
    """The other witnesses (verdict, residual; verdict None: not valid) agree with the
    checked signal: at least one is valid and each valid one explains under half of e."""
    valid = [x for ok, x in (a, b) if ok is not None]
    return bool(valid) and all(abs(x) < 0.5 * abs(e) for x in valid)


class Kinematics(NamedTuple):
    """One cycle of the axle kinematics (W2, W3): residual samples (rad/s), their
    allowances by physics (rad/s, low-passed) and whether the linear tyre holds."""

    w2: float
    w3: float
    allow2: float
    allow3: float
    valid: bool
    front_linear: bool   # the front tyre in its linear range on mu_min: W3 alone can judge the steering angle


class AnalyticRedundancy:
    """The value-fault monitor (module docstring). One :meth:`update` per cycle."""

    def __init__(self, cal: Calibration, period: float, resolution: dict[str, float]) -> None:
        p, s, vc = cal.vehicle, cal.sensors, cal.validation
        self.period = period
        self.vc = vc
        self.p = p
        self.track = p.b_l + p.b_r
        self.l = p.l
        self.g = p.g
        # static axle loads (N): the tyres' utilisation on the lowest design friction
        self.fz_f, self.fz_r = p.m * p.g * p.l_r / p.l, p.m * p.g * p.l_f / p.l
        tau, n = vc.redundancy_filter_time, vc.redundancy_sigmas
        self.a = min(1.0, period / tau)
        self.s = s
        sw = math.hypot(s.yaw_rate, math.sqrt(2.0) * s.wheel_speed / self.track)
        self.bands = Bands(
            wheel_yaw=n * filtered_sigma(sw, period, tau) + vc.wheel_yaw_allowance,
            repeats={sig: repeat_count(sd, resolution[sig], vc.repeat_false_alarm)
                     for sig, sd in (("YawRate", s.yaw_rate), ("AccelLat", s.accel_lat),
                                     ("SteerAngle", s.steer_angle))})
        self._w1, self._w2, self._w3 = _Residual(), _Residual(), _Residual()
        self._lag_r, self._lag_d, self._lag_y = _Lag(), _Lag(), _Lag()
        self._r_prev: float | None = None
        self._rdots = (0.0, 0.0, 0.0)               # rad/s^2, the last three yaw accelerations
        self._rd = 0.0                              # rad/s^2, their median, low-passed
        self._beta_prev: float | None = None     # rad, W2's kinematic sideslip last cycle
        self._excess_prev: float | None = None   # rad, W2's Magic-Formula sideslip excess last cycle
        self._brake_beta_prev: float | None = None
        self._allow = [0.0, 0.0, 0.0]            # low-passed: sideslip-excess rate, brake-sideslip rate, W3 tyre excess
        self._moment_abs = 0.0                   # N m, low-passed |brake yaw moment|
        self._ax = 0.0                           # m/s^2, this cycle's longitudinal acceleration
        self._v_front = math.nan
        self._drive_slip = 0.0                   # low-passed mean slip of the rear wheels against the front (-)
        self._slide_until = -math.inf
        self._lift_until = -math.inf
        # W2, W3 wait after a lift for the body to roll back and land: one period of its roll mode
        # on the tyres (0.43 s for Table I), at least the wheel-yaw settle time
        self.lift_settle_time = max(vc.wheel_yaw_settle_time, p.roll_period)
        self._was_sliding = False
        self._unbraked_since: float | None = None
        self._latch = {k: _Latch() for k in ("gyro", "accel_lat", "steer", "imu")}
        self._judged = (False, False, False)      # W1, W2, W3 judged this cycle (valid)
        self._rep = {k: _Repeats() for k in self.bands.repeats}
        self.gyro_bias = math.nan

    # --- bands -----------------------------------------------------------------------
    def left_share(self, ri: float) -> float:
        """The left rear wheel's share of the rear axle's load, b_r/b + RI/2 (eq. 19 and
        the offset CoG), kept within [0.05, 0.95]."""
        return min(0.95, max(0.05, self.p.b_r / self.track + 0.5 * (ri if math.isfinite(ri) else 0.0)))

    def wheel_yaw_band(self, v: float, ri: float, drive_slip: float = 0.0) -> float:
        """W1's band (rad/s): noise, the named allowances, and the unequal drive slip of
        the two rear wheels. Both carry the same drive force on unequal loads (shares
        s_l = b_r/b + RI/2 and s_r = 1 - s_l, eq. 19 and the offset CoG), so with the
        measured mean drive slip kappa (rear wheels ahead of the front one; at most the
        slip at equal loads) their slips differ by kappa |1/s_l - 1/s_r| / 2: a speed
        difference of that times v, over the track."""
        vc = self.vc
        s_l = self.left_share(ri)
        unequal = abs(drive_slip) * 0.5 * abs(1.0 / s_l - 1.0 / (1.0 - s_l)) * v / self.track
        return self.bands.wheel_yaw + unequal + vc.wheel_yaw_allowance_ri * abs(ri)

    def sideslip_band_quiet(self, v: float) -> float:
        """W2's band (rad/s) without allowances by physics: n sigma of the low-passed
        r - a_y/v + beta_dot (gyro white; a_y through -(1/v) a_k - c_b (a_k - a_(k-1))/T
        with c_b = m (l_r^2/C_af + l_f^2/C_ar)/l^2; delta through (l_r/l)(delta_k -
        delta_(k-1))/T) plus ``accel_yaw_allowance``."""
        p, s, T, a = self.p, self.s, self.period, self.a
        c_b = p.m * (p.l_r ** 2 / p.C_alpha_f + p.l_f ** 2 / p.C_alpha_r) / p.l ** 2
        var = ((s.yaw_rate * kernel_sigma(1.0, 0.0, a)) ** 2
               + (s.accel_lat * kernel_sigma(-(1.0 / v + c_b / T), c_b / T, a)) ** 2
               + (s.steer_angle * kernel_sigma(p.l_r / (p.l * T), -p.l_r / (p.l * T), a)) ** 2)
        return self.vc.redundancy_sigmas * math.sqrt(var) + self.vc.accel_yaw_allowance

    def kinematic_band_quiet(self, v: float) -> float:
        """W3's band (rad/s) without allowances by physics: n sigma of the low-passed
        r + c r_dot - v delta / l + ... (gyro through (1 + c/T) r_k - (c/T) r_(k-1) with
        c = v J (1/C_af + 1/C_ar) / l^2, the yaw acceleration's share of the slip angles;
        delta and a_y white) plus ``kinematic_allowance``."""
        p, s, T, a = self.p, self.s, self.period, self.a
        c = v * p.J * (1.0 / p.C_alpha_f + 1.0 / p.C_alpha_r) / p.l ** 2
        k1 = p.m * (p.l_r / p.C_alpha_f - p.l_f / p.C_alpha_r) / p.l
        white = kernel_sigma(1.0, 0.0, a)
        var = ((s.yaw_rate * kernel_sigma(1.0 + c / T, -c / T, a)) ** 2
               + (v / p.l * s.steer_angle * white) ** 2 + (v / p.l * k1 * s.accel_lat * white) ** 2)
        return self.vc.redundancy_sigmas * math.sqrt(var) + self.vc.kinematic_allowance

    def detection_band(self, signal: str, v: float) -> float:
        """The band a fault's effect on ``signal`` must exceed to be detectable in quiet
        driving at speed v (m/s), in the signal's unit: the widest of its witnesses' bands
        (the gyro: W1, W2, W3; a_y: W2 times v; the steering angle: W3 times l/v)."""
        if signal == "YawRate":
            return max(self.wheel_yaw_band(v, 0.0), self.sideslip_band_quiet(v), self.kinematic_band_quiet(v))
        if signal == "AccelLat":
            return v * self.sideslip_band_quiet(v)
        if signal == "SteerAngle":
            return self.kinematic_band_quiet(v) * self.l / v
        raise ValueError(f"no value-fault band for {signal!r}")

    def steer_for(self, r: float, v: float, accel_lat: float, brake_moment: float = 0.0) -> float:
        """The front-wheel angle (rad) W3 expects in steady state (r_dot = 0) at yaw rate
        r, speed v, lateral acceleration a_y and brake yaw moment M_b:
        delta = l r / v + alpha_f - alpha_r."""
        p = self.p
        f_f = (p.m * accel_lat * p.l_r - brake_moment) / p.l
        f_r = (p.m * accel_lat * p.l_f + brake_moment) / p.l
        return p.l * r / v + f_f / p.C_alpha_f - f_r / p.C_alpha_r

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

    def _sliding(self, now: float, rear_slip: float) -> bool:
        """A rear tyre braked past its peak (or was, within the settle time): it has lost
        its lateral force and the other rear tyre carries the axle's."""
        if rear_slip > self.vc.accel_yaw_slip_max:
            self._slide_until = now + self.vc.wheel_yaw_settle_time
        return now < self._slide_until

    def carrier_share(self, ri: float, v_rl: float, v_rr: float, v_front: float) -> float:
        """The share of the rear axle's load on the wheel that carries its lateral force
        while the other one slides (the one further from the front wheel's speed): the
        lateral load transfer moves the left share to s_l = b_r/b + RI/2 (eq. 19), so a
        locked outer wheel leaves the axle's side force on the unloaded inner one."""
        s_l = self.left_share(ri)
        return 1.0 - s_l if abs(v_rl - v_front) > abs(v_rr - v_front) else s_l

    def frozen(self) -> bool:
        """A signal is frozen now (repeat count at or above its limit)."""
        return any(self._rep[k].n >= n for k, n in self.bands.repeats.items())

    def _rate(self, x: float, prev: float | None, dt: float) -> float:
        return 0.0 if prev is None else (x - prev) / dt

    def _kinematics(self, r: float, ay: float, delta: float, v: float, dt: float, brake_moment: float,
                    sliding: bool, carrier: float) -> Kinematics:
        """This cycle's W2 and W3 residual samples and allowances (module docstring).
        ``carrier``: while a rear wheel slides, the share of the rear axle's load on the
        other one (:meth:`carrier_share`)."""
        p, vc, a = self.p, self.vc, self.a
        sigma = vc.tyre_relaxation_length
        a_s = 1.0 if sigma <= 0.0 else min(1.0, dt * v / sigma)
        # the front wheel's speed v is along its plane: the body's forward speed is v cos(delta)
        lr, ld = self._lag_r.step(r, a_s), self._lag_d.step(delta, a_s)
        ly = self._lag_y.step(ay / (v * math.cos(delta)), a_s)
        rdot = self._rate(r, self._r_prev, dt)
        self._r_prev = r
        # a rear tyre past its peak carries no lateral force: the other one carries the axle's,
        # modelled at its static half of the stiffness (a model that does not jump when the
        # sliding wheel changes sides: beta_dot would see the jump), on its own load: the
        # friction it has (the gate) and the stiffness error (the allowance) follow that load
        share = 0.5 if sliding else 1.0
        c_r = share * p.C_alpha_r
        # axle loads with the longitudinal load transfer m a_x h / l (braking loads the front)
        shift = p.m * self._ax * p.h / p.l
        fz_f = max(self.fz_f - shift, 0.1 * self.fz_f)
        fz_r = max(self.fz_r + shift, 0.1 * self.fz_r) * (carrier if sliding else 1.0)
        if sliding != self._was_sliding:      # the model switched: no rate across the switch
            self._beta_prev = self._excess_prev = self._brake_beta_prev = None
            self._was_sliding = sliding
        mb = brake_moment
        # W3: l r / v = delta - alpha_f + alpha_r, forces with this cycle's yaw acceleration
        f_f = (p.m * ay * p.l_r + p.J * rdot - mb) / p.l
        f_r = (p.m * ay * p.l_f - p.J * rdot + mb) / p.l
        w3 = lr - v / p.l * (math.sin(ld) - (f_f / p.C_alpha_f - f_r / c_r) * math.cos(ld))
        # W2: l beta = l_r delta - l_r alpha_f - l_f alpha_r (r_dot's share is l_r/C_af - l_f/C_ar: ~0)
        f_f0, f_r0 = (p.m * ay * p.l_r - mb) / p.l, (p.m * ay * p.l_f + mb) / p.l
        beta = (p.l_r * ld - p.l_r * f_f0 / p.C_alpha_f - p.l_f * f_r0 / c_r) / p.l
        w2 = lr - ly + self._rate(beta, self._beta_prev, dt)
        self._beta_prev = beta
        # the linear tyres' error on the lowest design friction
        mu = vc.tyre_friction_min
        # the yaw acceleration's share from the median of the last three (a gyro step is one sample)
        self._rdots = (self._rdots[1], self._rdots[2], rdot)
        self._rd += a * (sorted(self._rdots)[1] - self._rd)
        sf, sr = f_f0 + p.J * self._rd / p.l, f_r0 - p.J * self._rd / p.l
        u_f, u_r = abs(sf) / (mu * fz_f), abs(sr) / (mu * fz_r)
        valid = max(u_f, u_r) <= vc.tyre_utilisation_max
        shape = vc.tyre_shape_factor
        # cornering stiffness taken as proportional to the axle load (load sensitivity 0: the widest)
        lt_f, lt_r = abs(fz_f / self.fz_f - 1.0), abs(fz_r / (self.fz_r * share) - 1.0)
        x_f = (slip_ratio(u_f, shape) * (1.0 + lt_f) - 1.0) * sf / p.C_alpha_f if valid else 0.0
        x_r = (slip_ratio(u_r, shape) * (1.0 + lt_r) - 1.0) * sr / c_r if valid else 0.0
        excess = (p.l_r * x_f + p.l_f * x_r) / p.l              # rad, sideslip the linear model misses
        brake_beta = mb * (p.l_r / p.C_alpha_f - p.l_f / c_r) / p.l ** 2
        al = self._allow
        al[0] += a * (self._rate(excess, self._excess_prev, dt) - al[0])
        al[1] += a * (self._rate(brake_beta, self._brake_beta_prev, dt) - al[1])
        al[2] += a * (abs(x_f) + abs(x_r) - al[2])
        self._excess_prev, self._brake_beta_prev = excess, brake_beta
        self._moment_abs += a * (abs(mb) - self._moment_abs)
        rel = vc.brake_moment_allowance_rel
        allow2 = abs(al[0]) + rel * abs(al[1])
        allow3 = v / p.l * (al[2] + rel * self._moment_abs * (1.0 / p.C_alpha_f + 1.0 / c_r) / p.l
                            + (0.5 * abs(sr) / c_r if sliding else 0.0))
        return Kinematics(w2, w3, allow2, allow3, valid, u_f <= vc.steer_verdict_utilisation_max)

    # --- the cycle -------------------------------------------------------------------
    def reset(self) -> None:
        """Below the minimum speed or with invalid inputs: residuals restart (latches stay)."""
        for r in (self._w1, self._w2, self._w3):
            r.reset()
        self._lag_r, self._lag_d, self._lag_y = _Lag(), _Lag(), _Lag()
        self._r_prev = self._beta_prev = self._excess_prev = self._brake_beta_prev = None
        self._allow, self._moment_abs, self._drive_slip = [0.0, 0.0, 0.0], 0.0, 0.0
        self._rdots = (0.0, 0.0, 0.0)
        self._rd = 0.0
        self._unbraked_since = None
        self.gyro_bias = math.nan

    def update(self, now: float, dt: float, active: bool, imu_fresh: bool, steer_fresh: bool, yaw_rate: float,
               accel_lat: float, delta: float, wheel_rl: float, wheel_rr: float, v: float,
               pressure_max_bar: float, brake_moment: float, ri: float, rear_slip: float,
               accel_long: float = 0.0, wheel_front: float = math.nan) -> ValueFaults:
        """One cycle. ``active``: inputs valid and above the minimum speed (else only the
        repeat counters run). Values in SI units, pressure in bar, ``brake_moment`` the
        yaw moment of the measured pressures (N m, tyre-limited), ``ri`` from a_y,
        ``rear_slip`` the larger longitudinal slip of the rear wheels (-), ``accel_long`` a_x (m/s^2:
        the load transfer between the axles), ``wheel_front`` the front wheel speed (the
        rear wheels' drive slip; nan: v)."""
        self._ax = accel_long if math.isfinite(accel_long) else 0.0
        self._v_front = wheel_front if math.isfinite(wheel_front) and wheel_front > 1.0 else math.nan
        reasons: list[str] = []
        stuck = self._repeats(imu_fresh, steer_fresh, yaw_rate, accel_lat, delta, reasons)
        gyro_bad, ay_bad, steer_bad = stuck["YawRate"], stuck["AccelLat"], stuck["SteerAngle"]
        inconsistent = False
        self._judged = (False, False, False)
        if active and dt > 0:
            g, a_bad, s_bad, inconsistent = self._residuals(now, dt, yaw_rate, accel_lat, delta, wheel_rl, wheel_rr,
                                                            v, pressure_max_bar, brake_moment, ri, rear_slip, reasons)
            gyro_bad, ay_bad, steer_bad = gyro_bad or g, ay_bad or a_bad, steer_bad or s_bad
        else:
            self.reset()
        rec = self.vc.value_fault_recovery_time
        latch, (j1, j2, j3) = self._latch, self._judged
        return ValueFaults(latch["gyro"].update(gyro_bad, now, rec, j1 or j2 or j3),
                           latch["accel_lat"].update(ay_bad, now, rec, j2),
                           latch["steer"].update(steer_bad, now, rec, j3),
                           latch["imu"].update(inconsistent, now, rec, j2 or j3),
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

    def _judge(self, res: _Residual, x: float, valid: bool, band: float, now: float) -> bool | None:
        """A witness's verdict: None while it is not valid (its residual restarts)."""
        if not valid:
            res.reset()
            return None
        return res.update(x, self.a, band, now, self.vc.redundancy_debounce_time)

    def _residuals(self, now: float, dt: float, r: float, ay: float, delta: float, v_rl: float, v_rr: float,
                   v: float, pressure_max_bar: float, brake_moment: float, ri: float, rear_slip: float,
                   reasons: list[str]) -> tuple[bool, bool, bool, bool]:
        vc = self.vc
        sliding = self._sliding(now, rear_slip)
        vf = v if math.isnan(self._v_front) else self._v_front
        k = self._kinematics(r, ay, delta, v, dt, brake_moment, sliding, self.carrier_share(ri, v_rl, v_rr, vf))
        w1_ok = self.wheel_yaw_valid(now, pressure_max_bar, ri, rear_slip)
        self._drive_slip += self.a * ((0.5 * (v_rl + v_rr) - vf) / vf - self._drive_slip)
        b1 = self._judge(self._w1, r - (v_rr - v_rl) / self.track, w1_ok, self.wheel_yaw_band(v, ri, self._drive_slip), now)
        self.gyro_bias = self._w1.value if w1_ok else math.nan
        # the rolling body tilts the accelerometer by g sin(phi) (W2's band)
        tilt = self.g * vc.body_roll_at_lift * abs(ri) / v
        # W2, W3 pause near a lift, while both rear tyres slip (one braked, the other spinning
        # unloaded: the rear axle has no cornering stiffness left) and for one roll period
        # after either (the tipped body rolls back and lands)
        lim = vc.accel_yaw_slip_max * vf
        # (one spinning while the other is braked; or both past their peak under lateral load,
        # |RI| above W1's limit: on a straight road the rear carries next to no side force)
        both = ((v_rl - vf > lim and vf - v_rr > lim) or (v_rr - vf > lim and vf - v_rl > lim)
                or (min(abs(v_rl - vf), abs(v_rr - vf)) > lim and abs(ri) > vc.wheel_yaw_ri_max))
        # (and beyond the linear range: the low-passed loads the gate sees lag the tyres by tau)
        # (and a sliding rear axle beyond the linear range: its slip angle comes back only as the
        # locked wheel spins up and the tyre relaxes, while the gate's low-passed loads lag by tau)
        if both or not abs(ri) <= vc.accel_yaw_ri_max or (sliding and not k.valid):
            self._lift_until = now + self.lift_settle_time
        settled = now >= self._lift_until
        b2 = self._judge(self._w2, k.w2, k.valid and settled,
                         self.sideslip_band_quiet(v) + k.allow2 + tilt, now)
        b3 = self._judge(self._w3, k.w3, k.valid and settled, self.kinematic_band_quiet(v) + k.allow3, now)
        self._judged = (b1 is not None, b2 is not None, b3 is not None)
        return self._attribute(b1, b2, b3, v, now, k.front_linear, reasons)

    def _attribute(self, b1: bool | None, b2: bool | None, b3: bool | None, v: float, now: float, front_linear: bool,
                   reasons: list[str]) -> tuple[bool, bool, bool, bool]:
        """Signatures: a gyro fault moves every witness the same way, a steering offset
        only W3, an a_y offset only W2. A witness 'agrees' when its residual explains less
        than half of the one out of band (the residuals share one filter). A verdict on one
        witness waits until it has been out for 1.5 tau: a steering step also kicks W2
        (through delta_dot, by (l_r/l) s/tau e^(-t/tau) against W3's (v/l) s (1 - e^(-t/tau))),
        and from 8 m/s on that kick explains less than half of W3 after 1.2 tau."""
        e1, e2, e3 = self._w1.value, self._w2.value, self._w3.value
        hold = 1.5 * self.vc.redundancy_filter_time - 1e-9
        h2 = bool(b2) and now - self._w2.out_since >= hold
        h3 = bool(b3) and now - self._w3.out_since >= hold
        gyro = bool(b1) or (bool(b2) and bool(b3) and e2 * e3 > 0.0)
        # one witness out: every other valid one (at least one) must explain under half of it
        # W3 alone out is a steering fault only while the front tyre is linear: beyond, it is
        # also what a front tyre sliding on a low-friction road looks like (no verdict)
        lone3 = h3 and front_linear
        steer = not gyro and lone3 and _explained((b1, e1), (b2, e2), e3)
        accel = not gyro and h2 and _explained((b1, e1), (b3, e3), e2)
        inconsistent = (h2 or lone3) and not (gyro or steer or accel)
        if gyro:
            which = f"the rear wheels by {e1:+.3f}" if b1 else f"a_y/v and the steering kinematics by {e2:+.3f}/{e3:+.3f}"
            reasons.append(f"yaw rate disagrees with {which} rad/s")
        if steer:
            reasons.append(f"steering angle disagrees with the yaw rate by {-e3 * self.l / v:+.4f} rad")
        if accel:
            reasons.append(f"a_y disagrees with v x (yaw rate + sideslip rate) by {-e2 * v:+.2f} m/s^2")
        if inconsistent:
            reasons.append("yaw rate disagrees with a_y / v or the steering kinematics, nothing tells which "
                           f"(W2 {e2:+.3f}, W3 {e3:+.3f} rad/s)")
        return gyro, accel, steer, inconsistent
