"""Control laws: from the (validated) estimate to a :class:`BrakeRequest`.

- ``paper`` (Section IV): ``B u = [0, k psi_dot]^T``, i.e. a demanded yaw moment
  ``M_z = k J psi_dot_hat`` (N m), k = -80 1/s, always active above the minimum speed.
  A left turn (psi_dot > 0) gives M_z < 0, which brake_allocation realises on the
  RIGHT rear wheel (eq. 10: braking on the right gives -b_r F_xrr).
- ``threshold`` (ours): brake only while the rollover risk is high. Engages when
  |RI| > ri_on, releases when |RI| < ri_off (hysteresis). While engaged, a PI law on
  the excess ``e = |RI| - ri_off`` gives the pressure of the OUTER rear wheel -- the
  heavily loaded one: RI < 0 (load on the right, left turn) -> right wheel. Braking
  it yaws the vehicle out of the turn and slows it, lowering a_y. Optionally, if
  |RI| stays above ri_on for ``speed_reduction_delay``, both rear wheels get a
  symmetric pressure until release.
- ``predictive`` (ours, derived in docs/control.md): predicts the a_y the current
  steering will produce (bicycle steady state and its first-order transient at the
  current speed), hence the RI ``lead_time`` ahead; fires a slip-limited pulse on the
  OUTER rear wheel before the lift, while the index is still low (a delta trike's
  deceleration lowers the lift threshold, eq. 20, so braking must end before the peak);
  in a held turn it brakes the outer wheel only within the deceleration the RI margin
  allows. Nothing on a straight road or in a gentle manoeuvre.
- ``off``: never brakes (open loop, for comparison).

The registry :data:`LAWS` is the one list of law names and their DBC codes
(``RcuStatus.ControlLaw``): CLIs, the demo, the campaigns and the sweep import it.

Every law returns a request; the one allocation stage applies limits and rate limits.
Laws run only on validated data: the supervisor decides whether they run at all.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple, Protocol

from .brake_allocation import NO_BRAKING, BrakeRequest
from .calibration import Calibration


class LawInput(NamedTuple):
    """What a law may use (all validated): yaw rate (rad/s), rollover index (-),
    speed (m/s), rear wheel slips (v_front - v_wheel)/v_front (-), and the raw
    measurements: road-wheel angle (rad) and its rate (rad/s), a_y and a_x (m/s^2),
    actual rear pressures (bar, BrakeStatus)."""

    yaw_rate: float
    ri: float
    speed: float
    slip_left: float = 0.0
    slip_right: float = 0.0
    steer_angle: float = 0.0
    steer_rate: float = 0.0
    accel_lat: float = 0.0
    accel_long: float = 0.0
    pressure_left: float = 0.0
    pressure_right: float = 0.0


def rear_wheel_slips(front: float, rear_left: float, rear_right: float) -> tuple[float, float]:
    """Longitudinal slip of each rear wheel, ``(v_ref - v_wheel) / v_ref`` clamped to
    [0, 1], against the unbraked front wheel's speed ``v_ref`` (m/s, at least 1 m/s so
    that a near stop does not divide by ~0). 0: rolling freely; 1: locked."""
    # min(max(x, 0.0), 1.0) written out the builtins' way (the first argument on ties)
    v_ref = 1.0 if 1.0 > front else front
    slip_l = (v_ref - rear_left) / v_ref
    slip_l = 0.0 if 0.0 > slip_l else slip_l
    slip_l = 1.0 if 1.0 < slip_l else slip_l
    slip_r = (v_ref - rear_right) / v_ref
    slip_r = 0.0 if 0.0 > slip_r else slip_r
    slip_r = 1.0 if 1.0 < slip_r else slip_r
    return slip_l, slip_r


class ControlLaw(Protocol):
    name: str
    code: int

    def step(self, inp: LawInput, dt: float) -> BrakeRequest: ...

    def reset(self) -> None: ...


class _Registered:
    """A law's DBC code (``RcuStatus.ControlLaw``), from the registry :data:`LAWS`."""

    name: str

    @property
    def code(self) -> int:
        return LAWS[self.name].code


class OffLaw(_Registered):
    name = "off"

    def step(self, inp: LawInput, dt: float) -> BrakeRequest:
        return NO_BRAKING

    def reset(self) -> None:
        pass


class PaperLaw(_Registered):
    """M_z = k J psi_dot (N m); k in 1/s, J in kg m^2."""

    name = "paper"

    def __init__(self, k: float, J: float) -> None:
        self.k, self.J = k, J

    def yaw_moment(self, yaw_rate: float) -> float:
        return self.k * self.J * yaw_rate

    def step(self, inp: LawInput, dt: float) -> BrakeRequest:
        return BrakeRequest(yaw_moment=self.yaw_moment(inp.yaw_rate))

    def reset(self) -> None:
        pass


class WheelSlipLimiter:
    """Per-wheel pressure caps (bar) from the wheel slips: a wheel whose slip exceeds
    ``slip_max`` has its cap cut at ``release`` bar/s, otherwise the cap recovers at
    ``recover`` bar/s up to ``p_max``. A locked rear wheel transmits mu F_z but loses its
    lateral force: the rear slides out and the yaw moment is lost."""

    def __init__(self, slip_max: float, release: float, recover: float, p_max: float) -> None:
        self.slip_max, self.release, self.recover, self.p_max = slip_max, release, recover, p_max
        self.reset()

    def reset(self) -> None:
        self.cap = [self.p_max, self.p_max]

    def update(self, slips: tuple[float, float], dt: float,
               applied: tuple[float, float] | None = None) -> list[float]:
        """Caps after ``dt``; with ``applied`` (the actual pressures, bar) a slipping
        wheel's cap is cut from what it has now, not from a cap far above it."""
        for i, slip in enumerate(slips):
            if slip > self.slip_max:
                c = self.cap[i] if applied is None else min(self.cap[i], applied[i])
                self.cap[i] = max(0.0, c - self.release * dt)
            else:
                self.cap[i] = min(self.p_max, self.cap[i] + self.recover * dt)
        return self.cap


class ThresholdLaw(_Registered):
    """Predictive trigger with hysteresis, PI on the excess, outer rear wheel, slip-limited.

    The trigger looks ahead: ``m = |RI| + T_p max(d|RI|/dt, 0)`` (the rising part of a
    low-passed derivative), because on a delta tricycle braking itself unloads the
    rear axle (eq. 20) and moves the lift threshold down: a law that waits for |RI| to
    reach 0.6 brakes into the lift. Engages at ``m > ri_on``, releases at ``m < ri_off``.
    A wheel-slip limiter per wheel cuts the pressure of a wheel whose slip exceeds
    ``slip_max`` and gives it back slowly: a locked rear wheel transmits μ F_z but loses
    its lateral force, the rear slides out and the yaw moment is lost (the paper's
    "tire slips" at high gain).
    """

    name = "threshold"

    def __init__(self, cal: Calibration) -> None:
        t = cal.control.threshold
        self.p = t
        self.b_l, self.b_r = cal.vehicle.b_l, cal.vehicle.b_r
        self.gain = cal.actuator.brake_gain
        self.reset()

    def reset(self) -> None:
        self.engaged = False
        self.integral = 0.0     # bar
        self.high_time = 0.0    # s with the trigger above ri_on since engagement
        self.reducing = False
        self.prev_abs_ri: float | None = None
        self.abs_ri_rate = 0.0  # 1/s, low-passed
        self.slip = WheelSlipLimiter(self.p.slip_max, self.p.slip_release_bar_per_s,
                                     self.p.slip_recover_bar_per_s, self.p.pressure_max_bar)
        self.cap = self.slip.cap   # bar, per wheel (left, right)

    def trigger(self, ri: float, dt: float) -> float:
        """``|RI| + T_p max(d|RI|/dt, 0)`` with a first-order low-pass on the rate."""
        r = abs(ri)
        if self.prev_abs_ri is not None and dt > 0:
            a = dt / (self.p.rate_filter_time + dt)
            self.abs_ri_rate += a * ((r - self.prev_abs_ri) / dt - self.abs_ri_rate)
        self.prev_abs_ri = r
        return r + self.p.prediction_time * max(self.abs_ri_rate, 0.0)

    def step(self, inp: LawInput, dt: float) -> BrakeRequest:
        p = self.p
        if not math.isfinite(inp.ri):
            self.reset()
            return NO_BRAKING
        m = self.trigger(inp.ri, dt)
        self.slip.update((inp.slip_left, inp.slip_right), dt)
        if not self.engaged and m > p.ri_on:
            self.engaged = True
        elif self.engaged and m < p.ri_off:
            self.engaged = False
            self.integral = 0.0
            self.high_time = 0.0
            self.reducing = False
        if not self.engaged:
            return NO_BRAKING
        e = m - p.ri_off
        unsat = p.kp_bar * e + self.integral
        # conditional integration (anti-windup): do not integrate further into saturation
        if not (unsat >= p.pressure_max_bar and e > 0):
            self.integral = min(max(self.integral + p.ki_bar_per_s * e * dt, 0.0), p.pressure_max_bar)
        pressure = min(max(p.kp_bar * e + self.integral, 0.0), p.pressure_max_bar)
        self.high_time = self.high_time + dt if m > p.ri_on else 0.0
        if p.speed_reduction and self.high_time >= p.speed_reduction_delay:
            self.reducing = True
        # outer wheel: RI < 0 -> load on the right -> brake right -> M_z = -b_r F (eq. 10)
        m_z = -self.b_r * self.gain * pressure if inp.ri < 0 else self.b_l * self.gain * pressure
        sym = p.speed_reduction_pressure_bar if self.reducing else 0.0
        return BrakeRequest(yaw_moment=m_z, symmetric_bar=sym, pressure_cap_bar=p.pressure_max_bar,
                            cap_left_bar=self.cap[0], cap_right_bar=self.cap[1])



class AyPredictor:
    """a_y a time T ahead from the steering now, the bicycle model at the current speed.

    The model's a_y/delta transfer function G(s) = N(s)/Delta(s) (eqs. 28, 30) is
    replaced by its steady-state gain and its mean delay, i.e. a first-order lag::

        G0  = N(0)/Delta(0)                                   (m/s^2 per rad)
        tau = Delta'(0)/Delta(0) - N'(0)/N(0)                 (s)

    With the steering extrapolated, u(t) = G0 (delta + delta_dot t), the lag
    tau y' = u - y from the measured a_y = y0 gives in closed form::

        y(T) = u0 + u_dot (T - tau) + (y0 - u0 + u_dot tau) exp(-T/tau)
    """

    def __init__(self, cal: Calibration) -> None:
        from .bicycle_model import BicycleModel   # numpy: imported when the law is built

        self.model = BicycleModel(cal.vehicle)

    def gain_and_lag(self, v: float) -> tuple[float, float]:
        """(G0 in m/s^2 per rad, tau in s) at speed v (m/s)."""
        a11, a12, a21, a22 = self.model.a_entries(v)
        c = self.model.continuous(v)
        c1, c2 = float(c.C[0]), float(c.C[1])
        h1, h2, d = float(c.H[0]), float(c.H[1]), float(c.D)
        tr, det = a11 + a22, a11 * a22 - a12 * a21
        n1 = h1 * c1 + h2 * c2 - d * tr
        n0 = -h1 * a22 * c1 + h1 * a12 * c2 + h2 * a21 * c1 - h2 * a11 * c2 + d * det
        return n0 / det, max(-tr / det - n1 / n0, 1e-3)

    def moment_gain(self, v: float) -> float:
        """Steady-state a_y per yaw moment (m/s^2 per N m) at speed v: H x_M + 0, with
        A x_M + B = 0 (eqs. 28, 30); negative: a moment out of the turn lowers a_y."""
        a11, a12, a21, a22 = self.model.a_entries(v)
        c = self.model.continuous(v)
        det = a11 * a22 - a12 * a21
        bj = float(c.B[1])
        x1, x2 = a12 * bj / det, -a11 * bj / det      # -A^-1 [0, bj]
        return float(c.H[0]) * x1 + float(c.H[1]) * x2

    def predict(self, v: float, delta: float, delta_rate: float, a_y: float, horizon: float) -> float:
        """a_y (m/s^2) ``horizon`` s ahead (class docstring)."""
        g0, tau = self.gain_and_lag(v)
        u0, du = g0 * delta, g0 * delta_rate
        return u0 + du * (horizon - tau) + (a_y - u0 + du * tau) * math.exp(-horizon / tau)


class PredictiveLaw(_Registered):
    """Predict the RI, act before the lift on the outer rear wheel (docs/control.md).

    Each cycle, with RI(a_y, a_x) of eq. (26) with eq. (20)'s a_x term:

    - ``RI_p = RI(a_y(t + lead_time), a_x')`` from :class:`AyPredictor`, with ``a_x'``
      the measured a_x less the deceleration of the law's own brakes
      (``brake_gain (P_l + P_r) / m``): a pulse ends before the turn's peak, and
      counting its deceleration would make the law feed on itself;
    - **pulse**: if ``|RI_p| >= ri_act`` while ``|RI| < ri_release``, the outer wheel of
      the predicted turn (``RI_p < 0``: load on the right, brake right) gets
      ``min(pulse_pressure_bar, pulse_gain_bar (max |RI_p| - ri_target))`` (the largest
      prediction since the pulse began), times ``min(1, rho(v))``, until the index of the measured a_y or of the
      steady state of the steering now (``G0 delta``) reaches ``ri_release``, or after
      ``pulse_time_max``. Early in
      the turn the rear is still evenly loaded, so the deceleration costs little lift
      margin, while the yaw moment out of the turn and the speed taken off lower the peak
      a_y. A wheel fires once per risk episode and re-arms when ``|RI_p|`` and ``|RI|``
      fall below ``ri_rearm``.
      ``rho(v) = accel_gain |da_y/dM_z| b m g l_f / h`` compares, per newton on the outer
      wheel at |RI| = 1, the margin its yaw moment buys with the margin its deceleration
      costs (eq. 20): 0.34 at 8 m/s, 1.0 at 13.9 m/s, 2.0 at 20 m/s for Table I. At low
      speed a pulse still on at the peak does harm, so it is weaker.
    - **hold**: in a turn above ``hold_ri_on`` the outer wheel is braked with the force the
      RI margin allows: ``RI = S / (1 + h a_x/(g l_f))`` must stay below
      ``hold_ri_limit``, so ``|a_x| <= (g l_f/h)(1 - |S|/hold_ri_limit)``, ``F = m |a_x|``.
    - every wheel: ``P_i <= mu F_zi / brake_gain`` with ``F_zi`` from RI (eq. 19), and a
      :class:`WheelSlipLimiter` on the slip corrected for the path of each rear wheel
      (``slip_l - r b_l / v``, ``slip_r + r b_r / v``).
    """

    name = "predictive"

    def __init__(self, cal: Calibration) -> None:
        from .rollover_index import RolloverIndex

        self.p = cal.control.predictive
        v = cal.vehicle
        self.b_l, self.b_r, self.m = v.b_l, v.b_r, v.m
        self.gain = cal.actuator.brake_gain
        self.rear_load = v.m * v.g * v.l_f / (v.l_f + v.l_r)   # N, eq. (21)
        self.ax_per_margin = v.g * v.l_f / v.h                   # m/s^2, eq. (20)
        self.use_ax = cal.control.ri_with_accel_long
        self.index = RolloverIndex.from_vehicle(v)
        self.predictor = AyPredictor(cal)
        self.p_max = cal.actuator.pressure_max_bar
        # rho(v) = lift margin the outer wheel's yaw moment buys / margin its deceleration
        # costs, per newton at |RI| = 1: accel_gain |da_y/dM_z| b / (h / (m g l_f))
        self._rho_k = self.index.accel_gain * min(v.b_l, v.b_r) * v.m * v.g * v.l_f / v.h
        self.reset()

    def benefit_ratio(self, v: float) -> float:
        """rho(v) (module docs): below 1 a brake force on at the turn's peak costs more
        lift margin than its yaw moment buys; the pulse pressure is scaled by min(1, rho)."""
        return self._rho_k * abs(self.predictor.moment_gain(v))

    def reset(self) -> None:
        self.slip = WheelSlipLimiter(self.p.slip_max, self.p.slip_release_bar_per_s,
                                     self.p.slip_recover_bar_per_s, self.p_max)
        self.armed = [True, True]    # left, right
        self.pulse_side = 0          # +1 left wheel, -1 right wheel, 0 none
        self.pulse_time = 0.0
        self.pulse_ri = 0.0          # largest |RI_p| of the pulse so far
        self.ri_predicted = 0.0

    def _tyre_caps(self, ri: float) -> tuple[float, float]:
        """mu F_zi / brake_gain (bar), F_zl,r = rear_load (1 +- RI)/2 (eq. 19)."""
        r = min(max(ri, -1.0), 1.0)
        k = self.p.tyre_friction * self.rear_load * 0.5 / self.gain
        return k * (1.0 + r), k * (1.0 - r)

    def _pulse(self, ri: float, ri_p: float, dt: float, rho: float) -> int:
        """Side of the pulse (+1 left, -1 right, 0 none) after this cycle's decision.
        Where rho > 1 the pulse's yaw moment outweighs its deceleration even at the peak,
        so the release index is raised by that factor."""
        p = self.p
        release = p.ri_release * (rho if rho > 1.0 else 1.0)
        if self.pulse_side:
            self.pulse_time += dt
            if abs(ri) >= release or self.pulse_time >= p.pulse_time_max:
                self.pulse_side = 0
        for i in (0, 1):
            if not self.armed[i] and abs(ri_p) < p.ri_rearm and abs(ri) < p.ri_rearm:
                self.armed[i] = True
        if not self.pulse_side and abs(ri_p) >= p.ri_act and abs(ri) < release:
            side = -1 if ri_p < 0 else 1      # RI_p < 0: load on the right: brake right
            i = 0 if side > 0 else 1
            if self.armed[i]:
                self.armed[i] = False
                self.pulse_side, self.pulse_time, self.pulse_ri = side, 0.0, 0.0
        return self.pulse_side

    def _hold_pressure(self, ri: float, a_x: float) -> float:
        """Outer-wheel pressure (bar) the RI margin allows in a held turn."""
        p = self.p
        if abs(ri) < p.hold_ri_on or p.hold_pressure_max_bar <= 0:
            return 0.0
        f_now = 1.0 + a_x / self.ax_per_margin if self.use_ax else 1.0
        s = abs(ri) * max(f_now, 0.1)      # |RI| the same a_y gives at a_x = 0
        ax_budget = self.ax_per_margin * max(0.0, 1.0 - s / p.hold_ri_limit)
        return min(self.m * ax_budget / self.gain, p.hold_pressure_max_bar)

    def step(self, inp: LawInput, dt: float) -> BrakeRequest:
        if not (math.isfinite(inp.ri) and inp.speed > 0):
            self.reset()
            return NO_BRAKING
        p = self.p
        v, r = inp.speed, inp.yaw_rate
        a_x = inp.accel_long if self.use_ax else 0.0
        ay_p = self.predictor.predict(v, inp.steer_angle, inp.steer_rate, inp.accel_lat, p.lead_time)
        # the prediction is for after the pulse: without the deceleration of our own brakes
        own = self.gain * (max(inp.pressure_left, 0.0) + max(inp.pressure_right, 0.0)) / self.m
        ax_p = min(a_x + own, max(a_x, 0.0))
        ri_p = self.ri_predicted = self.index.from_accel(ay_p, ax_p)
        caps = self.slip.update((inp.slip_left - r * self.b_l / v, inp.slip_right + r * self.b_r / v), dt,
                                (inp.pressure_left, inp.pressure_right))
        # the pulse ends once the measured a_y's index, or the steady state of the steering
        # already applied, reaches ri_release: a step steer reaches its peak within the
        # brakes' release time, and a pulse still on at the peak lowers the lift threshold
        ri_now = self.index.from_accel(inp.accel_lat, a_x)
        ri_ss = self.index.from_accel(self.predictor.gain_and_lag(v)[0] * inp.steer_angle)
        rho = self.benefit_ratio(v)
        side = self._pulse(ri_now if abs(ri_now) >= abs(ri_ss) else ri_ss, ri_p, dt, rho)
        if side:    # pressure in proportion to the pulse's largest predicted excess over the target
            self.pulse_ri = max(self.pulse_ri, abs(ri_p))
            pressure = min(p.pulse_pressure_bar, p.pulse_gain_bar * max(self.pulse_ri - p.ri_target, 0.0))
            pressure *= min(1.0, rho)
        else:
            pressure = self._hold_pressure(inp.ri, a_x)
            side = (-1 if inp.ri < 0 else 1) if pressure > 0 else 0
        if not side:
            return NO_BRAKING
        tl, tr = self._tyre_caps(inp.ri)
        m_z = self.b_l * self.gain * pressure if side > 0 else -self.b_r * self.gain * pressure
        return BrakeRequest(yaw_moment=m_z, cap_left_bar=min(tl, caps[0]), cap_right_bar=min(tr, caps[1]))


def _make_paper(cal: Calibration) -> PaperLaw:
    from .stability import check_paper_gain   # the loop it closes must be stable
    check_paper_gain(cal)
    return PaperLaw(cal.control.paper.k, cal.vehicle.J)


class LawEntry(NamedTuple):
    """One control law: its DBC code (``RcuStatus.ControlLaw``), how to build it, a line."""

    code: int
    make: Callable[[Calibration], ControlLaw]
    summary: str


#: THE registry of control laws; codes = the DBC value table of RcuStatus.ControlLaw
LAWS: dict[str, LawEntry] = {
    "off": LawEntry(0, lambda cal: OffLaw(), "open loop, never brakes"),
    "paper": LawEntry(1, lambda cal: _make_paper(cal), "the paper's M_z = k J psi_dot (Section IV)"),
    "threshold": LawEntry(2, ThresholdLaw, "PI on |RI| above a hysteresis, outer rear wheel"),
    "predictive": LawEntry(3, PredictiveLaw, "predicted RI, slip-limited outer-wheel pulse before the lift"),
}
LAW_NAMES: tuple[str, ...] = tuple(LAWS)
LAW_CODES: dict[str, int] = {n: e.code for n, e in LAWS.items()}


def make_law(name: str, cal: Calibration) -> ControlLaw:
    """Build the law ``name`` (a key of :data:`LAWS`)."""
    entry = LAWS.get(name)
    if entry is None:
        raise ValueError(f"unknown control law {name!r}; choose {', '.join(LAW_NAMES)}")
    return entry.make(cal)
