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
- ``predictive`` (ours, derived in docs/control.md): predicts the rollover index a
  horizon ahead from the steering (bicycle model), the body's roll on its tyres and the
  pitch load transfer (:mod:`.ri_prediction`), and commands a slip-limited pulse on the
  OUTER rear wheel only when the same prediction shows it lowers the coming peak (a
  delta trike's deceleration lowers the lift threshold, eq. 20, and a pulse excites the
  roll mode). Nothing on a straight road or in a gentle manoeuvre.
- ``off``: never brakes (open loop, for comparison).

The registry :data:`LAWS` is the one list of law names and their DBC codes
(``RcuStatus.ControlLaw``): CLIs, the demo, the campaigns and the sweep import it.

Every law returns a request; the one allocation stage applies limits and rate limits.
Laws run only on validated data: the supervisor decides whether they run at all.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple, Protocol, Sequence

from .brake_allocation import NO_BRAKING, BrakeRequest
from .calibration import Calibration
from .ri_prediction import NO_PLAN, Plan, RiPredictor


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



class SteerOnsetPulse:
    """An emergency steer: brake the outer rear wheel of the coming turn at once, briefly.

    When the driver steers away from centre faster than ``onset_steer_rate`` (more than twice
    a brisk lane change) while the rear axle is still evenly loaded (|RI| < ``ri_screen``),
    the outer wheel of the turn gets ``pulse_pressure_bar`` for ``onset_pulse_time``:

    - the deceleration costs almost no margin *now* (Delta RI / RI = h F / (m g l_f), and RI is
      still small), and it is off again before the lobe peaks;
    - the yaw moment out of the turn (M_z = b_outer F, eq. 10) lowers the lobe's peak yaw rate
      and a_y, hence the roll energy a counter-steer would swing across (the roll mode, §2);
    - the still lightly loaded tyre may lock for a few cycles (mu F_z ~ 4.7 bar at even load):
      a locked rear tyre drops its share of the lateral force, which lowers a_y too; the slip
      limiter releases it.

    It is the form of every causal optimum the oracle found (docs/control.md §4): the first
    lobe's outer wheel from the first instant of the steer for 0.15-0.2 s. The plan search
    cannot choose it: at the onset the amplitude is unknown, and its extrapolated future
    saturates a_y at mu g, where a pulse only adds deceleration in the model. One pulse per
    steer direction: a new one needs the steer to reverse.
    """

    def __init__(self, cal: Calibration) -> None:
        p = cal.control.predictive
        self.rate, self.duration, self.ri_max = p.onset_steer_rate, p.onset_pulse_time, p.ri_screen
        self.reset()

    def reset(self) -> None:
        self.side = 0          # the wheel being braked: +1 left, -1 right, 0 none
        self.left = 0.0        # s of the pulse still to go
        self.direction = 0     # the steer direction the last pulse answered (+1: to the left)

    def update(self, steer_angle: float, steer_rate: float, ri: float, dt: float) -> int:
        """The wheel to brake this cycle (+1 left, -1 right), 0 for none."""
        d = 1 if steer_rate > 0 else -1
        if (self.duration > 0 and abs(steer_rate) >= self.rate and steer_angle * steer_rate >= 0
                and abs(ri) < self.ri_max and d != self.direction):
            # a steer to the left (rate > 0) loads the right wheel: brake the right one (-1)
            self.side, self.left, self.direction = -d, self.duration, d
        if self.side and self.left <= 1e-9:
            self.side = 0
        self.left -= dt
        return self.side


class LiftRecovery:
    """Once a wheel is up, bring it down: brake the loaded outer rear wheel.

    With the inner rear wheel off the ground (the observer's |RI| >= ``lift_ri_on``) the
    outer one carries the whole rear-axle load F_zr = m g l_f / l (eq. 21) and the peak is
    *now*: no pulse of the plan search can lower it. What is left is to end the lift before
    it becomes a rollover. The outer wheel braked at a fraction u of its friction there,

        P = u mu F_zr / brake_gain        (eq. 19 at |RI| = 1; 7.1 bar for Table I, u = 0.75)

    yaws the vehicle out of the turn (M_z = b_outer F, eq. 10) and takes speed off while the
    turn lasts (steady a_y ~ v^2 / (l + K v^2)), and leaves the tyre sqrt(1 - u^2) of its
    lateral force (friction ellipse: 2/3 at u = 0.75; a locked wheel would lose it all and let
    the rear slide out). Its cost, the deceleration's load transfer to the front wheel
    (eq. 20), lowers the threshold of a lift that has already happened. Released below
    ``lift_ri_off`` or when the load changes side. It never acts below ``lift_ri_on``: the
    amplitude at which a wheel first lifts is the plan search's alone. The pressure is sized
    for the calibrated friction; on a road that cannot carry it (wet) a slip limit of its own,
    ``lift_slip_max`` (90 % of the peak force, below the peak slip), cuts it to what the road
    carries before the one loaded rear tyre slides and the rear swings out.
    """

    def __init__(self, cal: Calibration) -> None:
        p, v = cal.control.predictive, cal.vehicle
        self.ri_on, self.ri_off = p.lift_ri_on, p.lift_ri_off
        self.pressure_bar = p.lift_brake_utilisation * p.tyre_friction * v.m * v.g * v.l_f / (v.l_f + v.l_r) \
            / cal.actuator.brake_gain
        self.reset()

    def reset(self) -> None:
        self.side = 0       # the loaded wheel being braked: +1 left (RI > 0), -1 right, 0 none

    def update(self, ri: float) -> int:
        """The wheel to brake (+1 left, -1 right) for the index ``ri`` now, 0 for none."""
        side = 1 if ri > 0 else -1
        if self.side == 0 and abs(ri) >= self.ri_on:
            self.side = side
        elif self.side and (abs(ri) < self.ri_off or side != self.side):
            self.side = 0
        return self.side


class PredictiveLaw(_Registered):
    """Predict the index with the body's roll and pitch modes; brake the outer rear wheel
    only with a pulse the prediction shows lowers the coming peak (docs/control.md).

    Each cycle :class:`~firmware_py.ri_prediction.LoadTransfer` follows the roll moment and
    the load transfer on the measured a_y, a_x. While the index now or the steady state of
    the (extrapolated) steering is above ``ri_screen``, or a brake is on, the predictor gives
    the peak |RI| over ``horizon`` with the brakes released now. Below ``ri_act`` the law
    releases. Above it, it predicts the peak for every pulse of the plan set -- the outer
    wheel of the predicted peak (RI < 0: load on the right, brake right), pressures
    ``pulse_pressure_bar k / pulse_levels``, durations ``pulse_time_max k / pulse_durations``
    -- and commands the best (peak + ``brake_cost`` bar s) for this cycle if it lowers the
    predicted peak by at least ``min_gain``; the next cycle plans again (receding horizon).
    A pulse therefore never brakes where the model says its deceleration (eq. 20, through
    the pitch mode), its excitation of the roll mode or the lateral force the braked tyre
    loses would cost more than its yaw moment buys. Every wheel: ``P_i <= mu F_zi / gain``
    (eq. 19) and a :class:`WheelSlipLimiter` on the slip corrected for each rear wheel's
    path (``slip_l - r b_l / v``, ``slip_r + r b_r / v``). Never the inner wheel, never both.
    """

    name = "predictive"

    def __init__(self, cal: Calibration) -> None:
        self.p = cal.control.predictive
        v = cal.vehicle
        self.b_l, self.b_r = v.b_l, v.b_r
        self.gain = cal.actuator.brake_gain
        self.use_ax = cal.control.ri_with_accel_long
        self.predictor = RiPredictor(cal)
        self.lift = LiftRecovery(cal)
        self.onset = SteerOnsetPulse(cal)
        self.p_max = cal.actuator.pressure_max_bar
        p = self.p
        self.plans = [(k * p.pulse_pressure_bar / p.pulse_levels, j * p.pulse_time_max / p.pulse_durations)
                      for k in range(1, p.pulse_levels + 1) for j in range(1, p.pulse_durations + 1)]
        self.reset()

    def reset(self) -> None:
        self.slip = WheelSlipLimiter(self.p.slip_max, self.p.slip_release_bar_per_s,
                                     self.p.slip_recover_bar_per_s, self.p_max)
        self.lift_slip = WheelSlipLimiter(self.p.lift_slip_max, self.p.slip_release_bar_per_s,
                                          self.p.slip_recover_bar_per_s, self.p_max)
        self.predictor.load.reset()
        self.lift.reset()
        self.onset.reset()
        self.ri_predicted = 0.0      # predicted peak without braking (last cycle it was computed)
        self.plan = NO_PLAN

    def _choose(self, inp: LawInput, ri_now: float) -> Plan:
        """The plan to command this cycle (class docstring)."""
        p, pred = self.p, self.predictor
        v = inp.speed
        a_x = inp.accel_long if self.use_ax else 0.0
        steer_final = inp.steer_angle + inp.steer_rate * p.steer_rate_time
        ri_ss = pred.index.from_accel(pred.steady_gain(v) * steer_final)
        braking = max(inp.pressure_left, inp.pressure_right) > p.pressure_on_bar or self.plan.side != 0
        if not braking and max(abs(ri_now), abs(ri_ss)) < p.ri_screen:
            self.ri_predicted = ri_now
            return NO_PLAN
        # two futures of the steering: its measured rate goes on (fading), or it stops now
        futures = [(v, inp.steer_angle, rate, inp.yaw_rate, inp.accel_lat, a_x,
                    (inp.pressure_left, inp.pressure_right)) for rate in (inp.steer_rate, 0.0)]
        base = [pred.predict(*f).peak_ri for f in futures]
        worst = max(base, key=abs)
        self.ri_predicted = worst
        if abs(worst) < p.ri_act:
            return NO_PLAN
        side = -1 if worst < 0 else 1          # RI < 0: load on the right: brake the right wheel
        # a plan may not raise either future's peak above max(its peak unbraked, ri_safe)
        limits = [max(abs(b), p.ri_safe) for b in base]
        best, best_cost, best_peak = NO_PLAN, abs(worst), abs(worst)
        for level, dur in self.plans:
            plan = Plan(side, level, dur)
            peaks = [abs(pred.predict(*f, plan=plan).peak_ri) for f in futures]
            if any(pk > lim for pk, lim in zip(peaks, limits)):
                continue
            c = max(peaks) + p.brake_cost * level * dur
            if c < best_cost:
                best, best_cost, best_peak = plan, c, max(peaks)
        return best if abs(worst) - best_peak >= p.min_gain else NO_PLAN

    def step(self, inp: LawInput, dt: float) -> BrakeRequest:
        if not (inp.speed > 0 and all(map(math.isfinite, inp))):
            self.reset()         # a signal with a value fault is nan: never brake on it
            return NO_BRAKING
        v, r = inp.speed, inp.yaw_rate
        pred = self.predictor
        pred.load.observe(inp.accel_lat, inp.accel_long, dt)
        slips = (inp.slip_left - r * self.b_l / v, inp.slip_right + r * self.b_r / v)
        applied = (inp.pressure_left, inp.pressure_right)
        caps = self.slip.update(slips, dt, applied)
        lift_caps = self.lift_slip.update(slips, dt, applied)
        ri_now = pred.index_now()
        onset = self.onset.update(inp.steer_angle, inp.steer_rate, ri_now, dt)
        if self.lift.update(ri_now):          # a wheel is up: no plan can lower a peak that is now
            self.plan, self.ri_predicted = NO_PLAN, ri_now
            side, pressure = self.lift.side, self.lift.pressure_bar
        elif onset:                           # an emergency steer: its pulse; no plan to weigh against it
            self.plan = NO_PLAN
            return self._request(onset, self.p.pulse_pressure_bar, caps)
        else:
            self.plan = plan = self._choose(inp, ri_now)
            side, pressure = plan.side, plan.pressure_bar
        if not side:
            return NO_BRAKING
        a_lt = pred.load.pitch[0] if self.use_ax else 0.0
        fz_l, fz_r = pred.wheel_loads(ri_now, a_lt)
        k = self.p.tyre_friction / self.gain
        if self.lift.side:   # the wheel carrying the whole rear axle keeps its lateral force on any road
            caps = (min(caps[0], lift_caps[0]), min(caps[1], lift_caps[1]))
        return self._request(side, pressure, (min(k * fz_l, caps[0]), min(k * fz_r, caps[1])))

    def _request(self, side: int, pressure: float, caps: Sequence[float]) -> BrakeRequest:
        """``pressure`` (bar) on the ``side`` wheel (+1 left) as a yaw moment (eq. 10), with per-wheel caps."""
        m_z = (self.b_l if side > 0 else -self.b_r) * self.gain * pressure
        return BrakeRequest(yaw_moment=m_z, cap_left_bar=caps[0], cap_right_bar=caps[1])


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
