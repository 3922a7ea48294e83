"""Vehicle, tyre, brake, sensor and driver parameters, loaded from TOML.

A vehicle file (``plant_sim/vehicles/*.toml``) has five tables::

    [vehicle]  m, J, l_f, l_r, b_l, b_r, h, C_alpha_f, C_alpha_r, g   (the paper's symbols, Table I)
               + what the paper's 2-DOF model does not need: roll/pitch inertia, wheels, drag
    [tire]     Magic Formula shape, peak friction, load sensitivity, rolling resistance
    [brake]    actuator gain (380 N/bar, Section V), hydraulics, brake-unit timeout
    [sensors]  noise / bias figures (datasheet-like RMS values)
    [driver]   throttle and the ISO 3888-1 preview driver

The paper's symbols in ``[vehicle]`` are required; every other key has a default
(listed in the dataclasses below). Anything wrong - a missing required key, an
unknown table or key, a value that is not a number, out of its physical range, or a
combination that cannot stand (CoG outside the support triangle) - raises
:class:`VehicleFileError` (a ``ValueError``) naming the file, the key and the range.

All values are SI (kg, m, s, rad, N), except brake pressure in bar.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from dbc.params import ParamError, build, check_instance, choice, flag, param, read_toml

VEHICLES_DIR = Path(__file__).with_name("vehicles")
DEFAULT_VEHICLE = VEHICLES_DIR / "paper_table1.toml"



class VehicleFileError(ParamError):
    """A vehicle file is wrong: one line naming the file, the key and what is allowed."""


@dataclass(frozen=True)
class VehicleParams:
    """Rigid delta tricycle (Table I symbols). Positions are measured from the CoG:
    front contact at (l_f, y_f), rear-left at (-l_r, b_l), rear-right at (-l_r, -b_r),
    with the front wheel at mid-track, y_f = (b_l - b_r)/2 (eq. 22 uses b/2 as its arm)."""

    m: float = param(50, 5000, 'kg', 'mass m_CoG')
    J: float = param(5, 20000, 'kg m^2', 'yaw moment of inertia')
    l_f: float = param(0.1, 5, 'm', 'CoG to front axle')
    l_r: float = param(0.05, 5, 'm', 'CoG to rear axle')
    b_l: float = param(0.05, 2, 'm', 'CoG to rear-left wheel (lateral)')
    b_r: float = param(0.05, 2, 'm', 'CoG to rear-right wheel (lateral)')
    h: float = param(0.05, 3, 'm', 'CoG height')
    C_alpha_f: float = param(1000.0, 1000000.0, 'N/rad', 'front cornering stiffness at static load')
    C_alpha_r: float = param(1000.0, 1000000.0, 'N/rad', 'rear cornering stiffness (both wheels) at static load')
    g: float = param(9.78, 9.84, 'm/s^2', 'gravity (project: 9.81)')
    # --- beyond the paper (its 2-DOF model needs none of these) ---
    I_xx: float = param(1, 5000, 'kg m^2', 'roll inertia about the CoG (body x)', default=150.0)
    I_yy: float = param(1, 20000, 'kg m^2', 'pitch inertia about the CoG (body y)', default=900.0)
    wheel_radius: float = param(0.1, 0.6, 'm', 'rolling radius, all wheels', default=0.2)
    I_wheel_front: float = param(0.05, 10, 'kg m^2', 'front wheel spin inertia', default=0.5)
    I_wheel_rear: float = param(0.05, 10, 'kg m^2', 'rear wheel spin inertia incl. driveline share', default=0.8)
    drag_area: float = param(0, 10, 'm^2', 'C_d * A', default=1.1)
    air_density: float = param(0, 2, 'kg/m^3', 'air density', default=1.2)
    width: float = param(0.5, 3, 'm', 'overall width (ISO 3888-1 lane widths)', default=1.3)
    roll_stiffness: float = param(1e3, math.inf, "N m/rad", "roll stiffness of the body on its rear tyres "
                                  "(roll axis at the ground); inf = rigid", default=82.7e3, lo_open=True,
                                  allow_inf=True)
    roll_damping: float = param(0.0, 1e6, "N m s/rad", "roll damping of that mode (ignored when rigid)",
                                default=1100.0)
    pitch_freq: float = param(0.5, 20.0, "Hz", "natural frequency of the longitudinal load transfer behind the "
                              "CoG acceleration (pitch compliance of tyres and frame)", default=2.0)
    pitch_damping: float = param(0.05, 2.0, "", "damping ratio of that pitch mode", default=0.3)

    # ---- derived quantities (eq. numbers of the paper) ----
    @property
    def l(self) -> float:
        """Wheelbase l = l_f + l_r."""
        return self.l_f + self.l_r

    @property
    def b(self) -> float:
        """Rear track b = b_l + b_r."""
        return self.b_l + self.b_r

    @property
    def y_f(self) -> float:
        """Lateral position of the front contact from the CoG (front wheel at mid-track)."""
        return 0.5 * (self.b_l - self.b_r)

    @property
    def static_loads(self) -> tuple[float, float, float]:
        """(F_zf, F_zrl, F_zrr) at rest, eqs. (21), (24), (25) with a_y = 0."""
        mg = self.m * self.g
        fzf = self.l_r * mg / self.l
        rear = mg - fzf
        return fzf, rear * self.b_r / self.b - self.y_f * fzf / self.b, rear * self.b_l / self.b + self.y_f * fzf / self.b

    @property
    def ri_static(self) -> float:
        """Static rollover index, first term of eq. (26): l (b_r - b_l) / (b l_f)."""
        return self.l * (self.b_r - self.b_l) / (self.b * self.l_f)

    @property
    def a_y_lift_centred(self) -> float:
        """Quasi-static lift threshold for a centred CoG: g b l_f / (2 h l) (|RI| = 1 in eq. 26)."""
        return self.g * self.b * self.l_f / (2.0 * self.h * self.l)

    def a_y_lift(self, side: str) -> float:
        """Quasi-static a_y at which a rear wheel lifts, from eq. (26): RI = -1 (left wheel
        lifts, a_y > 0, left turn) or RI = +1 (right wheel lifts, a_y < 0)."""
        k = self.a_y_lift_centred
        if side == "left":
            return (self.ri_static + 1.0) * k
        if side == "right":
            return (self.ri_static - 1.0) * k
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")

    @property
    def understeer_gradient(self) -> float:
        """K = (m/l)(l_r/C_af - l_f/C_ar) in rad/(m/s^2) (linear bicycle model)."""
        return self.m / self.l * (self.l_r / self.C_alpha_f - self.l_f / self.C_alpha_r)

    def yaw_rate_gain(self, v: float) -> float:
        """Steady-state yaw-rate gain of the linear bicycle model, v / (l + K v^2)."""
        return v / (self.l + self.understeer_gradient * v * v)


@dataclass(frozen=True)
class TireParams:
    """Magic Formula F = D sin(C atan(B x - E (B x - atan(B x)))), D = mu F_z.

    Lateral B is not a parameter: it follows from the cornering stiffness at the
    wheel's load, B_y = C_alpha(F_z) / (C_y D), so B_y C_y D equals Table I at static
    load (front C_alpha_f, each rear C_alpha_r / 2)."""

    mu: float = param(0.1, 1.5, '', 'peak friction coefficient (dry tarmac 0.9-1.0)', default=0.9)
    C_y: float = param(1.01, 1.99, '', 'lateral shape factor', default=1.3)
    E_y: float = param(-3.0, 0.99, '', 'lateral curvature factor', default=0.0)
    B_x: float = param(1.0, 40.0, '', 'longitudinal stiffness factor (per unit slip)', default=10.0)
    C_x: float = param(1.01, 1.99, '', 'longitudinal shape factor', default=1.9)
    E_x: float = param(-3.0, 0.99, '', 'longitudinal curvature factor', default=0.97)
    load_sensitivity: float = param(0.0, 0.5, '', 'q in C_alpha(F_z) = C_alpha0 x (1 + q (1 - x)), x = F_z / F_z0', default=0.15)
    rolling_resistance: float = param(0.0, 0.1, '', 'rolling resistance coefficient f_r', default=0.015)
    v_low: float = param(0.5, 10.0, 'm/s', 'slip denominators never fall below this speed (no division by zero at rest)', default=3.0)
    relaxation_length: float = param(0.0, 2.0, "m", "lateral relaxation length sigma: the slip angle that makes "
                                     "the force lags the kinematic one by sigma / v (0 = no lag)", default=0.4)


@dataclass(frozen=True)
class BrakeParams:
    """Rear brakes: the paper's linear actuator F_x = 380 P (Section V), as a torque
    380 P R on each rear wheel, behind a hydraulic model."""

    gain: float = param(1.0, 5000.0, 'N/bar', 'brake force per bar at the contact patch', default=380.0)
    dead_time: float = param(0.0, 0.2, 's', 'hydraulic dead time', default=0.02)
    tau: float = param(0.001, 1.0, 's', 'first-order lag time constant', default=0.05)
    rate_limit: float = param(1.0, 100000.0, 'bar/s', 'pressure slew-rate limit', default=1500.0)
    p_max: float = param(1.0, 250.0, 'bar', 'pressure limit (BrakeCmd range is 0..200)', default=200.0)
    cmd_timeout: float = param(0.01, 1.0, 's', 'release when no valid BrakeCmd for this long', default=0.1)
    fault_threshold: float = param(0.5, 100.0, 'bar', 'tracking error that counts as an actuator fault', default=10.0)
    fault_time: float = param(0.05, 5.0, 's', 'how long the tracking error must persist', default=0.5)
    auth_fail_limit: int = param(1, 100, 'frames', 'SecOC: authentication-failure tally (+1 failure, -1 '
                                 'authentic) that releases', default=5, kind=int)
    freshness_window: int = param(1, 255, 'frames', 'SecOC: accepted message-counter advance over the last accepted',
                                  default=16, kind=int)


@dataclass(frozen=True)
class SensorParams:
    """White noise (RMS per sample), a per-run bias drawn from N(0, bias_sd), then
    quantisation at the DBC resolution. Sampled at the 10 ms frame cycle."""

    steer_noise: float = param(0.0, 0.1, 'rad', 'steering angle noise RMS', default=0.0005)
    steer_bias_sd: float = param(0.0, 0.1, 'rad', 'steering angle bias sd', default=0.0005)
    steer_rate_noise: float = param(0.0, 1.0, 'rad/s', 'steering rate noise RMS', default=0.01)
    gyro_noise: float = param(0.0, 0.5, 'rad/s', 'yaw-rate gyro noise RMS', default=0.005)
    gyro_bias_sd: float = param(0.0, 0.5, 'rad/s', 'yaw-rate gyro bias sd', default=0.002)
    accel_noise: float = param(0.0, 5.0, 'm/s^2', 'accelerometer noise RMS', default=0.05)
    accel_bias_sd: float = param(0.0, 5.0, 'm/s^2', 'accelerometer bias sd', default=0.02)
    wheel_speed_noise: float = param(0.0, 2.0, 'm/s', 'wheel speed noise RMS', default=0.02)
    quantize: bool = flag('round to the DBC resolution', default=True)


@dataclass(frozen=True)
class DriverParams:
    """A driver who holds the throttle and never reacts to the controller's braking."""

    throttle: str = choice(("hold", "speed", "off"), "'hold': constant rear drive torque that balances rolling "
                           "resistance and drag at the initial speed; 'speed': a PI speed controller on the drive "
                           "torque holds the initial speed (it also fights any braking); 'off': no drive (coasting)",
                           default="hold")
    speed_kp: float = param(0.0, 20.0, "1/s", "'speed' throttle: proportional gain (m/s^2 per m/s)", default=8.0)
    speed_ki: float = param(0.0, 100.0, "1/s^2", "'speed' throttle: integral gain", default=16.0)
    preview_time: float = param(0.1, 5.0, 's', 'ISO 3888-1 driver: preview (look-ahead) time', default=0.9)
    preview_min: float = param(0.5, 50.0, 'm', 'ISO 3888-1 driver: minimum look-ahead distance', default=6.0)
    steer_rate_max: float = param(0.05, 20.0, 'rad/s', 'ISO 3888-1 driver: road-wheel angle rate limit', default=1.0)


TABLES: dict[str, type] = {
    "vehicle": VehicleParams,
    "tire": TireParams,
    "brake": BrakeParams,
    "sensors": SensorParams,
    "driver": DriverParams,
}


@dataclass(frozen=True)
class VehicleConfig:
    """Everything a plant needs, as loaded from one vehicle file."""

    vehicle: VehicleParams
    tire: TireParams = TireParams()
    brake: BrakeParams = BrakeParams()
    sensors: SensorParams = SensorParams()
    driver: DriverParams = DriverParams()
    source: str = "<defaults>"

    @property
    def name(self) -> str:
        return Path(self.source).stem

    def with_changes(self, **tables: dict[str, Any]) -> "VehicleConfig":
        """A copy with some values replaced and re-validated, e.g.
        ``cfg.with_changes(driver={"throttle": "off"}, tire={"mu": 0.5})``."""
        parts = {}
        for tname, changes in tables.items():
            if tname not in TABLES:
                raise VehicleFileError(f"{self.source}: unknown table [{tname}]; allowed: {', '.join(TABLES)}")
            parts[tname] = replace(getattr(self, tname), **changes)
            check_instance(parts[tname], tname, self.source, VehicleFileError)
        new = replace(self, **parts)
        validate(new)
        return new


def validate(cfg: VehicleConfig) -> None:
    """Checks that involve several values (each value's own range is checked on load)."""
    v, src = cfg.vehicle, cfg.source
    # The CoG must lie inside the support triangle, else the vehicle tips over at rest:
    # |RI_static| < 1 (eq. 26 with a_y = 0), i.e. every static wheel load > 0.
    ri = v.ri_static
    if not abs(ri) < 1.0:
        raise VehicleFileError(f"{src}: vehicle.b_l, vehicle.b_r: CoG outside the support triangle: static RI = "
                               f"l(b_r - b_l)/(b l_f) = {ri:.3f} (allowed: |l (b_r - b_l) / (b l_f)| < 1)")
    if not all(fz > 0 for fz in v.static_loads):
        raise VehicleFileError(f"{src}: vehicle.l_f, l_r, b_l, b_r: a static wheel load is not positive "
                               "(the CoG must lie inside the support triangle)")


def load_vehicle(path: str | Path | None = None, mu: float | None = None) -> VehicleConfig:
    """Load and validate a vehicle file.

    ``path`` may be a file path, or the bare name of a file in ``plant_sim/vehicles``
    (``"paper_table1"``, ``"loaded_offset_cog"``); ``None`` loads Table I. ``mu``, when
    given, is the road's friction coefficient in place of the file's ``[tire] mu`` (the
    road, not the vehicle: a sweep's or a run's override, validated like the file's).
    """
    p = DEFAULT_VEHICLE if path is None else Path(path)
    if path is not None and not p.exists() and not p.suffix:
        cand = VEHICLES_DIR / f"{p.name}.toml"
        if cand.exists():
            p = cand
    if not p.exists():
        known = ", ".join(sorted(q.stem for q in VEHICLES_DIR.glob("*.toml")))
        raise FileNotFoundError(f"vehicle file {p} not found (bundled vehicles: {known})")
    data = read_toml(p, VehicleFileError, "vehicle file")
    cfg = config_from_dict(data, source=str(p))
    if mu is None:
        return cfg
    # a bad value is the override's, not the file's: name it so in the error
    road = replace(cfg, source="road friction override").with_changes(tire={"mu": mu})
    return replace(road, source=cfg.source)


SECOC_TABLE = "secoc"   # [secoc] key_file: read by dbc.secoc.key_file_from_toml, not a physical parameter


def config_from_dict(data: dict[str, Any], source: str = "<dict>") -> VehicleConfig:
    """Build and validate a :class:`VehicleConfig` from parsed TOML tables."""
    for t in data:
        if t not in TABLES and t != SECOC_TABLE:
            raise VehicleFileError(f"{source}: unknown table [{t}]; allowed: {', '.join(f'[{n}]' for n in TABLES)}")
    if "vehicle" not in data:
        raise VehicleFileError(f"{source}: missing table [vehicle] (m, J, l_f, l_r, b_l, b_r, h, C_alpha_f, "
                               "C_alpha_r, g)")
    parts = {name: build(cls, data.get(name, {}), name, source, VehicleFileError) for name, cls in TABLES.items()}
    cfg = VehicleConfig(source=source, **parts)
    validate(cfg)
    return cfg
