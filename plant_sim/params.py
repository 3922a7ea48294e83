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
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

VEHICLES_DIR = Path(__file__).with_name("vehicles")
DEFAULT_VEHICLE = VEHICLES_DIR / "paper_table1.toml"

# The project uses one g everywhere (NOTES.md: Table I says 9.8, the text 9.81).
G_STANDARD = 9.81


class VehicleFileError(ValueError):
    """A vehicle file is wrong: names the file, the key and what is allowed."""

    def __init__(self, path: str | Path | None, key: str, problem: str, allowed: str = "") -> None:
        self.path = str(path) if path is not None else "<params>"
        self.key = key
        self.problem = problem
        self.allowed = allowed
        msg = f"{self.path}: {key}: {problem}"
        if allowed:
            msg += f" (allowed: {allowed})"
        super().__init__(msg)


def _p(default: Any = None, lo: float = -math.inf, hi: float = math.inf, unit: str = "",
       doc: str = "", required: bool = False, choices: tuple[str, ...] | None = None) -> Any:
    """A parameter field: default, allowed closed range [lo, hi], unit, meaning."""
    meta = {"lo": lo, "hi": hi, "unit": unit, "doc": doc, "required": required, "choices": choices}
    if required:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class VehicleParams:
    """Rigid delta tricycle (Table I symbols). Positions are measured from the CoG:
    front contact at (l_f, y_f), rear-left at (-l_r, b_l), rear-right at (-l_r, -b_r),
    with the front wheel at mid-track, y_f = (b_l - b_r)/2 (eq. 22 uses b/2 as its arm)."""

    m: float = _p(lo=50, hi=5000, unit="kg", doc="mass m_CoG", required=True)
    J: float = _p(lo=5, hi=20000, unit="kg m^2", doc="yaw moment of inertia", required=True)
    l_f: float = _p(lo=0.1, hi=5, unit="m", doc="CoG to front axle", required=True)
    l_r: float = _p(lo=0.05, hi=5, unit="m", doc="CoG to rear axle", required=True)
    b_l: float = _p(lo=0.05, hi=2, unit="m", doc="CoG to rear-left wheel (lateral)", required=True)
    b_r: float = _p(lo=0.05, hi=2, unit="m", doc="CoG to rear-right wheel (lateral)", required=True)
    h: float = _p(lo=0.05, hi=3, unit="m", doc="CoG height", required=True)
    C_alpha_f: float = _p(lo=1e3, hi=1e6, unit="N/rad", doc="front cornering stiffness at static load",
                          required=True)
    C_alpha_r: float = _p(lo=1e3, hi=1e6, unit="N/rad",
                          doc="rear cornering stiffness (both wheels) at static load", required=True)
    g: float = _p(lo=9.78, hi=9.84, unit="m/s^2", doc="gravity (project: 9.81)", required=True)
    # --- beyond the paper (its 2-DOF model needs none of these) ---
    I_xx: float = _p(150.0, 1, 5000, "kg m^2", "roll inertia about the CoG (body x)")
    I_yy: float = _p(900.0, 1, 20000, "kg m^2", "pitch inertia about the CoG (body y)")
    wheel_radius: float = _p(0.20, 0.1, 0.6, "m", "rolling radius, all wheels")
    I_wheel_front: float = _p(0.5, 0.05, 10, "kg m^2", "front wheel spin inertia")
    I_wheel_rear: float = _p(0.8, 0.05, 10, "kg m^2", "rear wheel spin inertia incl. driveline share")
    drag_area: float = _p(1.1, 0, 10, "m^2", "C_d * A")
    air_density: float = _p(1.2, 0, 2, "kg/m^3", "air density")
    width: float = _p(1.3, 0.5, 3, "m", "overall width (ISO 3888-1 lane widths)")
    lt_freq: float = _p(2.0, 0.5, 20.0, "Hz",
                        "natural frequency of the load transfer behind the CoG acceleration "
                        "(roll/pitch compliance of tyres and frame)")
    lt_damping: float = _p(0.3, 0.05, 2.0, "", "damping ratio of that compliance mode")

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

    mu: float = _p(0.9, 0.1, 1.5, "", "peak friction coefficient (dry tarmac 0.9-1.0)")
    C_y: float = _p(1.3, 1.01, 1.99, "", "lateral shape factor")
    E_y: float = _p(0.0, -3.0, 0.99, "", "lateral curvature factor")
    B_x: float = _p(10.0, 1.0, 40.0, "", "longitudinal stiffness factor (per unit slip)")
    C_x: float = _p(1.9, 1.01, 1.99, "", "longitudinal shape factor")
    E_x: float = _p(0.97, -3.0, 0.99, "", "longitudinal curvature factor")
    load_sensitivity: float = _p(0.15, 0.0, 0.5, "",
                                 "q in C_alpha(F_z) = C_alpha0 x (1 + q (1 - x)), x = F_z / F_z0")
    rolling_resistance: float = _p(0.015, 0.0, 0.1, "", "rolling resistance coefficient f_r")
    v_low: float = _p(3.0, 0.5, 10.0, "m/s",
                      "slip denominators never fall below this speed (no division by zero at rest)")


@dataclass(frozen=True)
class BrakeParams:
    """Rear brakes: the paper's linear actuator F_x = 380 P (Section V), as a torque
    380 P R on each rear wheel, behind a hydraulic model."""

    gain: float = _p(380.0, 1.0, 5000.0, "N/bar", "brake force per bar at the contact patch")
    dead_time: float = _p(0.02, 0.0, 0.2, "s", "hydraulic dead time")
    tau: float = _p(0.05, 0.001, 1.0, "s", "first-order lag time constant")
    rate_limit: float = _p(1500.0, 1.0, 1e5, "bar/s", "pressure slew-rate limit")
    p_max: float = _p(200.0, 1.0, 250.0, "bar", "pressure limit (BrakeCmd range is 0..200)")
    cmd_timeout: float = _p(0.1, 0.01, 1.0, "s", "release when no valid BrakeCmd for this long")
    fault_threshold: float = _p(10.0, 0.5, 100.0, "bar", "tracking error that counts as an actuator fault")
    fault_time: float = _p(0.5, 0.05, 5.0, "s", "how long the tracking error must persist")
    auth_fail_limit: int = _p(5, 1, 100, "frames",
                              "SecOC: authentication-failure tally (+1 failure, -1 authentic) that releases")
    freshness_window: int = _p(16, 1, 255, "frames", "SecOC: accepted message-counter advance over the last accepted")


@dataclass(frozen=True)
class SensorParams:
    """White noise (RMS per sample), a per-run bias drawn from N(0, bias_sd), then
    quantisation at the DBC resolution. Sampled at the 10 ms frame cycle."""

    steer_noise: float = _p(0.0005, 0.0, 0.1, "rad", "steering angle noise RMS")
    steer_bias_sd: float = _p(0.0005, 0.0, 0.1, "rad", "steering angle bias sd")
    steer_rate_noise: float = _p(0.01, 0.0, 1.0, "rad/s", "steering rate noise RMS")
    gyro_noise: float = _p(0.005, 0.0, 0.5, "rad/s", "yaw-rate gyro noise RMS")
    gyro_bias_sd: float = _p(0.002, 0.0, 0.5, "rad/s", "yaw-rate gyro bias sd")
    accel_noise: float = _p(0.05, 0.0, 5.0, "m/s^2", "accelerometer noise RMS")
    accel_bias_sd: float = _p(0.02, 0.0, 5.0, "m/s^2", "accelerometer bias sd")
    wheel_speed_noise: float = _p(0.02, 0.0, 2.0, "m/s", "wheel speed noise RMS")
    quantize: bool = _p(True, doc="round to the DBC resolution")


@dataclass(frozen=True)
class DriverParams:
    """A driver who holds the throttle and never reacts to the controller's braking."""

    throttle: str = _p("hold", doc="'hold': constant rear drive torque that balances rolling "
                       "resistance and drag at the initial speed; 'off': no drive (coasting)",
                       choices=("hold", "off"))
    preview_time: float = _p(0.9, 0.1, 5.0, "s", "ISO 3888-1 driver: preview (look-ahead) time")
    preview_min: float = _p(6.0, 0.5, 50.0, "m", "ISO 3888-1 driver: minimum look-ahead distance")
    steer_rate_max: float = _p(1.0, 0.05, 20.0, "rad/s", "ISO 3888-1 driver: road-wheel angle rate limit")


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
                raise VehicleFileError(self.source, tname, "unknown table", ", ".join(TABLES))
            parts[tname] = replace(getattr(self, tname), **changes)
        new = replace(self, **parts)
        validate(new)
        return new


def _allowed(f) -> str:
    md = f.metadata
    if md.get("choices"):
        return " | ".join(repr(c) for c in md["choices"])
    if f.type in ("bool", bool):
        return "true | false"
    return f"{md['lo']:g} .. {md['hi']:g} {md['unit']}".rstrip()


def _check_value(path, table: str, f, value: Any) -> Any:
    key = f"[{table}] {f.name}"
    md = f.metadata
    if md.get("choices"):
        if not isinstance(value, str) or value not in md["choices"]:
            raise VehicleFileError(path, key, f"{value!r} is not a valid choice", _allowed(f))
        return value
    if f.type in ("bool", bool):
        if not isinstance(value, bool):
            raise VehicleFileError(path, key, f"{value!r} is not a boolean", "true | false")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise VehicleFileError(path, key, f"{value!r} is not a number", _allowed(f))
    v = float(value)
    if not math.isfinite(v) or not (md["lo"] <= v <= md["hi"]):
        raise VehicleFileError(path, key, f"{v:g} is out of range", _allowed(f))
    return v


def _build(path, table: str, cls: type, data: Any):
    if not isinstance(data, dict):
        raise VehicleFileError(path, f"[{table}]", "must be a table", "key = value pairs")
    known = {f.name: f for f in fields(cls)}
    for k in data:
        if k not in known:
            raise VehicleFileError(path, f"[{table}] {k}", "unknown key", ", ".join(known))
    kwargs = {}
    for name, f in known.items():
        if name in data:
            kwargs[name] = _check_value(path, table, f, data[name])
        elif f.metadata.get("required"):
            raise VehicleFileError(path, f"[{table}] {name}", "missing required key",
                                   f"{_allowed(f)} ({f.metadata['doc']})")
    return cls(**kwargs)


def validate(cfg: VehicleConfig) -> None:
    """Checks that involve several values (each value's own range is checked on load)."""
    v, src = cfg.vehicle, cfg.source
    # The CoG must lie inside the support triangle, else the vehicle tips over at rest:
    # |RI_static| < 1 (eq. 26 with a_y = 0), i.e. every static wheel load > 0.
    ri = v.ri_static
    if not abs(ri) < 1.0:
        raise VehicleFileError(src, "[vehicle] b_l, b_r",
                               f"CoG outside the support triangle: static RI = l(b_r - b_l)/(b l_f) = {ri:.3f}",
                               "|l (b_r - b_l) / (b l_f)| < 1")
    if not all(fz > 0 for fz in v.static_loads):
        raise VehicleFileError(src, "[vehicle] l_f, l_r, b_l, b_r", "a static wheel load is not positive",
                               "CoG inside the support triangle")
    if abs(v.g - G_STANDARD) > 1e-12:
        # allowed by range, but say so: the project's convention is one g everywhere
        pass


def load_vehicle(path: str | Path | None = None) -> VehicleConfig:
    """Load and validate a vehicle file.

    ``path`` may be a file path, or the bare name of a file in ``plant_sim/vehicles``
    (``"paper_table1"``, ``"loaded_offset_cog"``); ``None`` loads Table I.
    """
    p = DEFAULT_VEHICLE if path is None else Path(path)
    if path is not None and not p.exists() and not p.suffix:
        cand = VEHICLES_DIR / f"{p.name}.toml"
        if cand.exists():
            p = cand
    if not p.exists():
        known = ", ".join(sorted(q.stem for q in VEHICLES_DIR.glob("*.toml")))
        raise FileNotFoundError(f"vehicle file {p} not found (bundled vehicles: {known})")
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise VehicleFileError(p, "<file>", f"not valid TOML: {exc}") from None
    return config_from_dict(data, source=str(p))


SECOC_TABLE = "secoc"   # [secoc] key_file: read by dbc.secoc.key_file_from_toml, not a physical parameter


def config_from_dict(data: dict[str, Any], source: str = "<dict>") -> VehicleConfig:
    """Build and validate a :class:`VehicleConfig` from parsed TOML tables."""
    for t in data:
        if t not in TABLES and t != SECOC_TABLE:
            raise VehicleFileError(source, f"[{t}]", "unknown table", ", ".join(f"[{n}]" for n in TABLES))
    if "vehicle" not in data:
        raise VehicleFileError(source, "[vehicle]", "missing required table",
                               "m, J, l_f, l_r, b_l, b_r, h, C_alpha_f, C_alpha_r, g")
    parts = {name: _build(source, name, cls, data.get(name, {})) for name, cls in TABLES.items()}
    cfg = VehicleConfig(source=source, **parts)
    validate(cfg)
    return cfg
