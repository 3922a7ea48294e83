"""RCU calibration: the only knowledge the firmware has of the vehicle.

A calibration is a TOML file in ``firmware_py/calibration/`` (Table I of the paper by
default, ``paper_table1.toml``). It may differ from the plant's true vehicle: that is
how model mismatch is tested.

Every value is checked at start-up against the range declared next to its field
below. A wrong, missing or unknown key is a :class:`CalibrationError` naming the
file, the key, the value and the allowed range -- never a silent default. A file may
start from another one explicitly with a top-level ``base = "paper_table1.toml"``
(resolved next to the file, then in the package directory) and override only some
keys; nothing else is inherited.

Units are SI unless the key says otherwise (``_bar``, ``_bar_per_s``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dbc.params import ParamError, build, check_instance, read_toml
from dbc.params import describe as _describe_fields
from dbc.params import flag as _flag
from dbc.params import param as _p

CALIBRATION_DIR = Path(__file__).with_name("calibration")
DEFAULT_CALIBRATION = CALIBRATION_DIR / "paper_table1.toml"


class CalibrationError(ParamError):
    """A calibration file is unreadable, incomplete or has a value out of range."""


@dataclass(frozen=True)
class CalibratedVehicle:
    """The calibration's view of the vehicle: Table I of the paper (symbols as in the paper).
    The plant's true vehicle is ``plant_sim.params.VehicleParams``; the two may differ (model mismatch)."""

    m: float = _p(50, 5000, "kg", "mass m_CoG", lo_open=True)
    J: float = _p(10, 20000, "kg m^2", "yaw moment of inertia J", lo_open=True)
    l_f: float = _p(0.05, 5, "m", "CoG to front axle l_f")
    l_r: float = _p(0.05, 5, "m", "CoG to rear axle l_r")
    b_l: float = _p(0.05, 2, "m", "CoG to left rear wheel b_l")
    b_r: float = _p(0.05, 2, "m", "CoG to right rear wheel b_r")
    h: float = _p(0.05, 3, "m", "CoG height h")
    C_alpha_f: float = _p(1e3, 1e6, "N/rad", "front cornering stiffness C_alpha_f")
    C_alpha_r: float = _p(1e3, 1e6, "N/rad", "rear cornering stiffness C_alpha_r (both rear tyres)")
    g: float = _p(9.7, 9.9, "m/s^2", "gravitational acceleration g")
    # not in the paper (its 2-DOF model has no roll): the body's roll on its tyres and the
    # pitch compliance of the load transfer, which the predictive law's RI prediction uses
    I_xx: float = _p(1, 5000, "kg m^2", "roll moment of inertia about the CoG", lo_open=True)
    roll_stiffness: float = _p(1e3, 1e7, "N m/rad", "roll stiffness of the body on its rear tyres")
    roll_damping: float = _p(0, 1e5, "N m s/rad", "roll damping of the body on its rear tyres")
    pitch_freq: float = _p(0.2, 20, "Hz", "frequency of the longitudinal load-transfer (pitch) mode")
    pitch_damping: float = _p(0.01, 2, "-", "damping ratio of the pitch mode")

    @property
    def l(self) -> float:
        """Wheelbase l = l_f + l_r (m)."""
        return self.l_f + self.l_r

    @property
    def b(self) -> float:
        """Rear track b = b_l + b_r (m)."""
        return self.b_l + self.b_r

    @property
    def roll_period(self) -> float:
        """Undamped period (s) of the body's roll on its tyres about the ground line,
        (I_xx + m h^2) phi'' + (K - m g h) phi = m h a_y: 0.43 s for Table I."""
        return 2.0 * math.pi * math.sqrt((self.I_xx + self.m * self.h ** 2) / (self.roll_stiffness - self.m * self.g * self.h))


@dataclass(frozen=True)
class SensorNoise:
    """RMS noise of each sensor signal as the RCU receives it (facts.md figures)."""

    yaw_rate: float = _p(1e-5, 0.5, "rad/s", "yaw-rate noise RMS", lo_open=True)
    accel_lat: float = _p(1e-4, 5, "m/s^2", "lateral acceleration noise RMS", lo_open=True)
    steer_angle: float = _p(1e-6, 0.05, "rad", "front road-wheel angle noise RMS", lo_open=True)
    wheel_speed: float = _p(1e-4, 2, "m/s", "wheel speed noise RMS", lo_open=True)


@dataclass(frozen=True)
class EstimatorTuning:
    """Kalman filter tuning (state_estimator.py). Process noise is a white lateral force
    and a white yaw moment acting on the body, given as spectral densities so that Q
    does not depend on the loop rate."""

    lateral_force_noise_density: float = _p(0, 1e5, "N/sqrt(Hz)", "unmodelled lateral force")
    yaw_moment_noise_density: float = _p(0, 1e5, "N m/sqrt(Hz)", "unmodelled yaw moment")
    initial_beta_std: float = _p(1e-5, 1, "rad", "initial std of beta", lo_open=True)
    initial_yaw_rate_std: float = _p(1e-5, 5, "rad/s", "initial std of yaw rate", lo_open=True)
    nis_average_time: float = _p(0.01, 10, "s", "time constant of the NIS moving average", lo_open=True)
    nis_diverged: float = _p(2, 1e9, "-", "averaged NIS above which the filter is declared DIVERGED and reset")
    beta_limit: float = _p(0.01, 1.5, "rad", "|beta| above which the estimate is declared DIVERGED")
    tyre_friction: float = _p(0.05, 2, "-", "mu bounding the brake force the filter assumes (mu F_z per wheel)")


@dataclass(frozen=True)
class ActuatorParams:
    """Rear brakes: the paper's linear actuator F_x = 380 P (Section V) and limits."""

    brake_gain: float = _p(1, 1e5, "N/bar", "braking force per bar at one rear wheel", lo_open=True)
    pressure_max_bar: float = _p(0, 200, "bar", "pressure limit (BrakeCmd carries 0..200)", lo_open=True)
    rate_up_bar_per_s: float = _p(0, 1e5, "bar/s", "pressure rise rate limit", lo_open=True)
    rate_down_bar_per_s: float = _p(0, 1e5, "bar/s", "pressure release rate limit", lo_open=True)
    failsafe_ramp_bar_per_s: float = _p(0, 1e5, "bar/s", "ramp to zero on loss of a required input", lo_open=True)


@dataclass(frozen=True)
class PaperLaw:
    """The paper's law M_z = k J psi_dot (Section IV)."""

    k: float = _p(-1000, 1000, "1/s", "gain k (paper: -80); the paper law refuses a k that Routh-Hurwitz "
                  "calls unstable at a speed from control.min_speed to 60 m/s, unless allow_unstable")
    allow_unstable: bool = _flag("load a k that makes the closed loop unstable at some speed (studies of "
                                 "instability only: never on a vehicle)", default=False)


@dataclass(frozen=True)
class ThresholdLaw:
    """Our law: PI on the RI excess above an on/off hysteresis, outer rear wheel."""

    ri_on: float = _p(0.05, 1.5, "-", "|RI| that engages braking")
    ri_off: float = _p(0.0, 1.5, "-", "|RI| that releases braking (and the PI's set-point)")
    kp_bar: float = _p(0, 1e4, "bar", "proportional gain, bar per unit RI excess")
    ki_bar_per_s: float = _p(0, 1e5, "bar/s", "integral gain, bar per second per unit RI excess")
    pressure_max_bar: float = _p(0, 200, "bar", "this law's own pressure cap", lo_open=True)
    speed_reduction: bool = _flag("brake both rear wheels when |RI| stays above ri_on")
    speed_reduction_delay: float = _p(0, 10, "s", "time above ri_on before the speed reduction starts")
    speed_reduction_pressure_bar: float = _p(0, 200, "bar", "symmetric pressure of the speed reduction")
    prediction_time: float = _p(0, 2, "s", "look-ahead of the trigger: |RI| + T d|RI|/dt (rising part only)")
    rate_filter_time: float = _p(0.001, 1, "s", "time constant of the low-pass on d|RI|/dt", lo_open=True)
    slip_max: float = _p(0.01, 1, "-", "wheel slip (v_front - v_wheel)/v_front above which the wheel's pressure is cut")
    slip_release_bar_per_s: float = _p(0, 1e5, "bar/s", "how fast the slip limiter cuts a slipping wheel's pressure")
    slip_recover_bar_per_s: float = _p(0, 1e5, "bar/s", "how fast the slip limiter gives pressure back")


@dataclass(frozen=True)
class PredictiveLaw:
    """Our law (docs/control.md): predict the rollover index with the body's roll and pitch
    modes (ri_prediction.py), and brake the outer rear wheel only with a pulse that the
    prediction shows lowers the coming peak."""

    horizon: float = _p(0.1, 3, "s", "how far ahead the index is predicted")
    prediction_step: float = _p(0.002, 0.1, "s", "integration step of the prediction", lo_open=True)
    steer_rate_time: float = _p(0.01, 2, "s", "time over which the measured steering rate is extrapolated (fading)",
                                lo_open=True)
    brake_lag: float = _p(0.005, 1, "s", "the brakes' dead time and lag as one first-order lag", lo_open=True)
    ri_screen: float = _p(0.0, 1.5, "-", "below this |RI| now and in the steering's steady state nothing is predicted")
    pressure_on_bar: float = _p(0, 20, "bar", "a measured rear pressure above this counts as braking (the prediction then runs)")
    ri_act: float = _p(0.3, 1.5, "-", "predicted peak |RI| without braking from which a pulse is considered")
    ri_safe: float = _p(0.0, 1.5, "-", "a pulse may raise no future's predicted peak |RI| above max(its unbraked peak, this)")
    min_gain: float = _p(0.0, 1.0, "-", "a pulse must lower the predicted peak |RI| by at least this")
    pulse_pressure_bar: float = _p(0, 200, "bar", "largest pulse pressure considered (before the tyre and slip limits)")
    pulse_levels: int = _p(1, 20, "-", "pulse pressures considered: pulse_pressure_bar k / pulse_levels, k = 1..", kind=int)
    pulse_time_max: float = _p(0.01, 3, "s", "longest pulse considered")
    pulse_durations: int = _p(1, 20, "-", "pulse durations considered: pulse_time_max k / pulse_durations", kind=int)
    brake_cost: float = _p(0, 10, "1/(bar s)", "predicted |RI| a pulse's bar s are worth (prefers the gentler pulse)")
    tyre_friction: float = _p(0.05, 2, "-", "friction the prediction and the wheel-load cap assume: P_i <= mu F_zi / brake_gain")
    slip_max: float = _p(0.01, 1, "-", "kinematically corrected wheel slip above which the wheel's pressure is cut")
    slip_release_bar_per_s: float = _p(0, 1e5, "bar/s", "how fast the slip limiter cuts a slipping wheel's pressure")
    slip_recover_bar_per_s: float = _p(0, 1e5, "bar/s", "how fast the slip limiter gives pressure back")
    onset_steer_rate: float = _p(0.05, 10, "rad/s", "a steer away from centre faster than this (at the road wheel) is an emergency steer: an onset pulse")
    onset_pulse_time: float = _p(0.0, 1.0, "s", "how long the onset pulse holds pulse_pressure_bar on the outer wheel (0: no onset pulse)")
    lift_ri_on: float = _p(0.5, 2.0, "-", "observer's |RI| at which a wheel counts as up: the outer wheel is braked to bring it down")
    lift_ri_off: float = _p(0.0, 2.0, "-", "... until |RI| falls below this (or the load changes side)")
    lift_slip_max: float = _p(0.005, 1, "-", "the recovery's own slip limit, below the tyre's peak slip: a road that cannot carry its pressure gets less")
    lift_brake_utilisation: float = _p(0.0, 1.0, "-", "that pressure as a fraction of the outer tyre's friction with the whole rear-axle load on it")


@dataclass(frozen=True)
class ControlTuning:
    min_speed: float = _p(0.5, 20, "m/s", "below this the model is singular: no estimate, no control")
    min_speed_hysteresis: float = _p(0, 5, "m/s", "speed must exceed min_speed + this to re-arm")
    ri_with_accel_long: bool = _flag("keep eq. (20)'s a_x term in eqs. (26)/(29) (the paper sets a_x = 0)")
    paper: PaperLaw = field(default_factory=PaperLaw)
    threshold: ThresholdLaw = field(default_factory=ThresholdLaw)
    predictive: PredictiveLaw = field(default_factory=PredictiveLaw)


@dataclass(frozen=True)
class ValidationParams:
    """Input validation (input_validation.py): timeouts, ranges, rates, plausibility, stuck."""

    timeout_cycles: float = _p(1, 100, "cycles", "message timeout in its own cycle times")
    e2e_n_valid: int = _p(1, 100, "frames", "good frames in a row before a message is VALID", kind=int)
    e2e_m_invalid: int = _p(1, 100, "frames", "error tally that makes a message INVALID", kind=int)
    steer_angle_max: float = _p(0.01, 1, "rad", "|delta| range")
    steer_rate_max: float = _p(0.01, 10, "rad/s", "|SteerRate| range")
    yaw_rate_max: float = _p(0.01, 3, "rad/s", "|psi_dot| range")
    accel_lat_max: float = _p(0.1, 30, "m/s^2", "|a_y| range")
    accel_long_max: float = _p(0.1, 30, "m/s^2", "|a_x| range")
    wheel_speed_max: float = _p(1, 60, "m/s", "wheel speed range")
    brake_pressure_max_bar: float = _p(1, 250, "bar", "measured brake pressure range")
    steer_angle_rate_max: float = _p(0.01, 100, "rad/s", "max change of delta between frames, per s")
    yaw_rate_rate_max: float = _p(0.01, 1000, "rad/s^2", "max change of psi_dot between frames, per s")
    accel_lat_rate_max: float = _p(0.1, 1e4, "m/s^3", "max change of a_y between frames, per s")
    wheel_speed_rate_max: float = _p(0.1, 1e4, "m/s^2", "max change of a wheel speed between frames, per s")
    brake_pressure_rate_max_bar_per_s: float = _p(1, 1e6, "bar/s", "max change of a measured pressure, per s")
    yaw_vs_steer_band: float = _p(0.001, 3, "rad/s", "band for |psi_dot - steering model| (absolute part)")
    yaw_vs_steer_band_rel: float = _p(0, 5, "-", "band for |psi_dot - steering model| (relative part)")
    steer_check_accel_max: float = _p(0.1, 30, "m/s^2", "steering-model check only below this |a_y| (linear tyres)")
    steer_check_pressure_max_bar: float = _p(0, 200, "bar", "steering-model check only below this brake pressure")
    plausibility_filter_time: float = _p(0.001, 10, "s", "low-pass time constant of the plausibility residuals", lo_open=True)
    plausibility_debounce_time: float = _p(0, 10, "s", "residual out of band this long before a fault")
    stuck_time: float = _p(0.05, 60, "s", "bit-identical value this long while its witness moves = stuck")
    stuck_witness_accel_lat: float = _p(0.01, 30, "m/s^2", "a_y excursion that proves the yaw rate must move")
    stuck_witness_yaw_rate: float = _p(0.001, 3, "rad/s", "psi_dot excursion that proves a_y must move")
    stuck_witness_steer_rate: float = _p(0.001, 10, "rad/s", "|SteerRate| that proves delta must move")
    stuck_witness_accel_long: float = _p(0.01, 30, "m/s^2", "|a_x| that proves the wheel speeds must move")
    # analytic redundancy against value faults (redundancy.py): bands = n sigma of the filtered noise + allowance
    redundancy_filter_time: float = _p(0.01, 2, "s", "low-pass time constant of the redundancy residuals")
    redundancy_sigmas: float = _p(3, 20, "-", "band = this many standard deviations of a residual's filtered noise")
    redundancy_debounce_time: float = _p(0, 1, "s", "residual out of band this long = value fault")
    value_fault_recovery_time: float = _p(0, 60, "s", "residual back in band this long before the signal is used again")
    repeat_false_alarm: float = _p(1e-15, 1e-3, "-", "probability that a noisy sensor repeats its value n times: sets n")
    wheel_yaw_pressure_max_bar: float = _p(0, 20, "bar", "wheel yaw rate valid only while both rear pressures are below this")
    wheel_yaw_settle_time: float = _p(0, 2, "s", "... for this long (a released wheel spins back up)")
    wheel_yaw_ri_max: float = _p(0, 1, "-", "... and |RI| (from a_y) below this (the inner driven wheel keeps load)")
    wheel_yaw_allowance: float = _p(0, 0.5, "rad/s", "wheel yaw band: systematic part (tyre radii)")
    wheel_yaw_slip_max: float = _p(0, 1, "-", "... and both rear wheel slips (against the front wheel, either sign) below this")
    wheel_yaw_allowance_ri: float = _p(0, 1, "rad/s", "wheel yaw band: part per unit |RI| (the unloaded inner wheel's drive slip)")
    accel_yaw_allowance: float = _p(0, 0.5, "rad/s", "sideslip-kinematics (W2) band: systematic part (speed change, r_dot's share)")
    accel_yaw_slip_max: float = _p(0, 1, "-", "a rear wheel slip above this: that tyre is past its peak (no lateral force)")
    accel_yaw_ri_max: float = _p(0, 2, "-", "W2 only while |RI| (from a_y) is below this (near a lift the body tips)")
    body_roll_at_lift: float = _p(0, 0.5, "rad", "body roll the accelerometer sees at |RI| = 1 (W2 band: g x this x |RI| / v)")
    kinematic_allowance: float = _p(0, 0.5, "rad/s", "front-axle kinematics (W3) band: systematic part")
    brake_moment_allowance_rel: float = _p(0, 2, "-", "W2/W3 bands: share of the brake moment's modelled effect allowed for")
    tyre_relaxation_length: float = _p(0, 3, "m", "the tyres' relaxation length: forces lag the slip angles by this / v")
    tyre_shape_factor: float = _p(1.01, 2, "-", "Magic-Formula lateral shape factor C of the tyres (their nonlinearity)")
    tyre_friction_min: float = _p(0.1, 1.5, "-", "lowest road friction the kinematic witnesses must hold on")
    tyre_utilisation_max: float = _p(0.1, 0.99, "-", "W2, W3 only while each axle's lateral force is below this share of mu_min F_z")
    steer_verdict_utilisation_max: float = _p(0.05, 0.99, "-", "W3 alone judges the steering angle only while the front tyre is below this share of mu_min F_z")


@dataclass(frozen=True)
class SupervisorParams:
    init_timeout: float = _p(0.01, 60, "s",
                             "INIT -> FAILSAFE if the inputs are not all valid this long after the first input frame")
    recovery_time: float = _p(0, 60, "s", "run of valid cycles needed to leave FAILSAFE")
    degraded_pressure_scale: float = _p(0, 1, "-", "pressure limit factor in DEGRADED")


@dataclass(frozen=True)
class Calibration:
    vehicle: CalibratedVehicle
    sensors: SensorNoise
    estimator: EstimatorTuning
    actuator: ActuatorParams
    control: ControlTuning
    validation: ValidationParams
    supervisor: SupervisorParams
    source: str = ""  # file it was loaded from (for messages)

    def replace(self, **sections: Any) -> "Calibration":
        """Copy with whole sections replaced, e.g. ``cal.replace(vehicle=...)``; the
        result is validated like a loaded file."""
        new = dataclasses.replace(self, **sections)
        _check_all(new, new.source or "<replace>")
        return new


_SECTIONS: tuple[tuple[str, type], ...] = (
    ("vehicle", CalibratedVehicle), ("sensors", SensorNoise), ("estimator", EstimatorTuning),
    ("actuator", ActuatorParams), ("control", ControlTuning), ("validation", ValidationParams),
    ("supervisor", SupervisorParams),
)


_NO_DEFAULTS = " (no defaults: every value must be given, or inherited with base = ...)"


def _build(cls: type, table: Any, where: str, src: str) -> Any:
    return build(cls, table, where, src, CalibrationError, _NO_DEFAULTS)


def _check_all(cal: Calibration, src: str) -> None:
    """Range of every field (also for programmatic copies) and the cross-field rules."""
    for sname, _ in _SECTIONS:
        check_instance(getattr(cal, sname), sname, src, CalibrationError)
    th = cal.control.threshold
    if not th.ri_off < th.ri_on:
        raise CalibrationError(f"{src}: control.threshold.ri_off = {th.ri_off:g} must be below "
                               f"control.threshold.ri_on = {th.ri_on:g} (hysteresis)")
    if th.pressure_max_bar > cal.actuator.pressure_max_bar:
        raise CalibrationError(f"{src}: control.threshold.pressure_max_bar = {th.pressure_max_bar:g} exceeds "
                               f"actuator.pressure_max_bar = {cal.actuator.pressure_max_bar:g}")
    pr = cal.control.predictive
    if not pr.ri_screen < pr.ri_act:
        raise CalibrationError(f"{src}: control.predictive.ri_screen = {pr.ri_screen:g} must be below "
                               f"control.predictive.ri_act = {pr.ri_act:g}")
    if not pr.lift_ri_off < pr.lift_ri_on:
        raise CalibrationError(f"{src}: control.predictive.lift_ri_off = {pr.lift_ri_off:g} must be below "
                               f"control.predictive.lift_ri_on = {pr.lift_ri_on:g} (hysteresis)")
    if not pr.prediction_step < pr.horizon:
        raise CalibrationError(f"{src}: control.predictive.prediction_step = {pr.prediction_step:g} must be below "
                               f"control.predictive.horizon = {pr.horizon:g}")
    if cal.validation.steer_angle_max > 1.0:  # BrakeCmd/Steering DBC range
        raise CalibrationError(f"{src}: validation.steer_angle_max beyond the DBC range of SteerAngle")


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    if path in seen:
        raise CalibrationError(f"{path}: circular 'base' chain: {' -> '.join(map(str, seen + (path,)))}")
    data = read_toml(path, CalibrationError, "calibration file")
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise CalibrationError(f"{path}: base = {base!r} must be a file name")
    cand = [path.parent / base, CALIBRATION_DIR / base]
    bpath = next((c for c in cand if c.is_file()), None)
    if bpath is None:
        raise CalibrationError(f"{path}: base file {base!r} not found (looked in {path.parent} and {CALIBRATION_DIR})")
    return _merge(_read(bpath.resolve(), seen + (path,)), data)


def load_calibration(path: str | Path | None = None) -> Calibration:
    """Load and check a calibration file (default: Table I, ``paper_table1.toml``).

    A bare name such as ``"paper_table1"`` is looked up in the package directory.
    Raises :class:`CalibrationError` (a ``ValueError``) naming file, key and range.
    """
    if path is None:
        p = DEFAULT_CALIBRATION
    else:
        p = Path(path)
        if not p.exists() and not p.suffix and (CALIBRATION_DIR / f"{p}.toml").is_file():
            p = CALIBRATION_DIR / f"{p}.toml"
    p = p.resolve()
    data = _read(p)
    src = str(p)
    unknown = sorted(set(data) - {n for n, _ in _SECTIONS} - {"secoc"})   # [secoc] key_file: dbc.secoc
    if unknown:
        raise CalibrationError(f"{src}: unknown table(s): {', '.join(unknown)}; "
                               f"allowed: {', '.join(n for n, _ in _SECTIONS)}")
    sections = {}
    for name, cls in _SECTIONS:
        if name not in data:
            raise CalibrationError(f"{src}: missing table [{name}]")
        sections[name] = _build(cls, data[name], name, src)
    cal = Calibration(**sections, source=src)
    _check_all(cal, src)
    return cal


def describe() -> list[tuple[str, str, str, str]]:
    """(key, allowed range, unit, meaning) of every calibration value, for docs/help."""
    return [row for name, cls in _SECTIONS for row in _describe_fields(cls, f"{name}.")]
