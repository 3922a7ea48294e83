"""A sweep specification: which closed-loop runs to make, from a TOML file or CLI flags.

A spec file is flat TOML (every key optional; defaults in brackets)::

    maneuvers    = ["dlc", "fishhook"]      # manoeuvre names (plant_sim.maneuvers)          [dlc]
    speeds       = [8, 13.9, 20]            # initial speed, m/s, 0..60                       [13.9]
    amplitudes   = "2:5:0.5"                # grid amplitudes, deg at the road wheel, -45..45 [none]
                                            #   a list, "start:stop:step" (stop included) or
                                            #   {start = 2, stop = 5, step = 0.5}
    laws         = ["off", "paper"]         # control laws (firmware_py.control_laws)         [all]
    vehicles     = ["paper_table1"]         # vehicle TOML files or bundled names             [paper_table1]
    calibrations = ["paper_table1"]         # RCU calibration files or bundled names          [paper_table1]
    seeds        = [0, 1]                   # sensor-noise seeds, integers >= 0               [0]
    mu           = [0.9, 0.5]               # road friction, overrides the vehicle's [tire] mu [vehicle's]
    duration     = 6.0                      # simulated seconds, 0..3600                      [manoeuvre's]
    boundary     = true                     # search lift / rollover onset amplitudes         [false]
    bracket      = [0.5, 30.0]              # boundary search bracket, deg, 0 < lo < hi <= 45 [0.5, 30]
    tolerance    = 0.02                     # boundary resolution, deg, 0.001..1              [0.02]
    coarse_points = 24                      # coarse scan amplitudes, geometric in the bracket, 3..200 [24]
    reference_runs = true                   # run law "off" beside each closed-loop case that has no   [true]
                                            #   off twin, for max_lateral_deviation_m (as trike sim
                                            #   does); false: such rows have it null (a cheaper search)

The CLI takes the same keys as flags with comma lists (``--speeds 8,13.9,20``,
``--amplitudes 2:5:0.5``); a flag replaces the file's value. Relative paths in a
spec file are relative to the file. A wrong key or value raises :class:`SpecError`
naming the key; nothing is run or written before the whole spec has passed.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any


class SpecError(ValueError):
    """A sweep spec is wrong: the message names the key (and the file, if any)."""


@dataclass(frozen=True)
class SweepSpec:
    maneuvers: tuple[str, ...] = ("dlc",)
    speeds: tuple[float, ...] = (13.9,)
    amplitudes: tuple[float, ...] = ()
    laws: tuple[str, ...] = ()                 # () = every registered law
    vehicles: tuple[str, ...] = ("paper_table1",)
    calibrations: tuple[str, ...] = ("paper_table1",)
    seeds: tuple[int, ...] = (0,)
    mu: tuple[float | None, ...] = (None,)     # None: the vehicle file's own [tire] mu
    duration: float | None = None
    boundary: bool = False
    bracket: tuple[float, float] = (0.5, 30.0)
    tolerance: float = 0.02
    coarse_points: int = 24
    reference_runs: bool = True
    source: str = field(default="<flags>", compare=False)

    def as_dict(self) -> dict[str, Any]:
        """The spec as plain JSON values (for sweep.json)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in fields(self) if f.name != "source"}


KEYS = tuple(f.name for f in fields(SweepSpec) if f.name != "source")


def registered_laws() -> tuple[str, ...]:
    """Law names from the firmware's registry (the one place they are listed)."""
    from firmware_py.control_laws import LAW_CODES
    return tuple(LAW_CODES)


def registered_maneuvers() -> tuple[str, ...]:
    from plant_sim.maneuvers import REGISTRY
    return tuple(REGISTRY) + ("iso3888-1",)


def parse_range(text: str, key: str) -> tuple[float, ...]:
    """``"start:stop:step"`` (stop included, to 1e-9 of a step) or ``"a,b,c"``."""
    text = text.strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise SpecError(f"{key}: {text!r} is not start:stop:step")
        start, stop, step = (_number(p, key) for p in parts)
        return _arange(start, stop, step, key)
    return tuple(_number(p, key) for p in text.split(",") if p.strip())


def _arange(start: float, stop: float, step: float, key: str) -> tuple[float, ...]:
    if not step > 0 or stop < start:
        raise SpecError(f"{key}: need step > 0 and stop >= start (got {start:g}:{stop:g}:{step:g})")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    if n > 10000:
        raise SpecError(f"{key}: {n} values; at most 10000")
    return tuple(round(start + i * step, 10) for i in range(n))


def _number(v: Any, key: str) -> float:
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            raise SpecError(f"{key}: {v!r} is not a number") from None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SpecError(f"{key}: {v!r} is not a finite number")
    return float(v)


def _numbers(v: Any, key: str) -> tuple[float, ...]:
    if isinstance(v, str):
        return parse_range(v, key)
    if isinstance(v, dict):
        extra = set(v) - {"start", "stop", "step"}
        if extra or len(v) != 3:
            raise SpecError(f"{key}: a range table needs exactly start, stop, step")
        return _arange(_number(v["start"], key), _number(v["stop"], key), _number(v["step"], key), key)
    if not isinstance(v, list):
        v = [v]
    return tuple(_number(x, key) for x in v)


def _strings(v: Any, key: str) -> tuple[str, ...]:
    if isinstance(v, str):
        v = [s.strip() for s in v.split(",") if s.strip()]
    if not isinstance(v, list) or not all(isinstance(s, str) and s for s in v):
        raise SpecError(f"{key}: must be a list of names")
    return tuple(v)


def _in_range(values: tuple[float, ...], key: str, lo: float, hi: float, unit: str) -> None:
    for x in values:
        if not lo <= x <= hi:
            raise SpecError(f"{key}: {x:g} is out of range (allowed: {lo:g} .. {hi:g}{' ' + unit if unit else ''})")


def _coerce(key: str, v: Any) -> Any:
    """One key's raw value (TOML or flag text) -> the spec's type, with its range checked."""
    if key in ("maneuvers", "laws", "vehicles", "calibrations"):
        return _strings(v, key)
    if key == "speeds":
        out = _numbers(v, key)
        _in_range(out, key, 0.0, 60.0, "m/s")
        return out
    if key == "amplitudes":
        out = _numbers(v, key)
        _in_range(out, key, -45.0, 45.0, "deg")
        return out
    if key == "seeds":
        out = _numbers(v, key)
        if any(x != int(x) or x < 0 for x in out):
            raise SpecError(f"seeds: must be integers >= 0 (got {', '.join(f'{x:g}' for x in out)})")
        return tuple(int(x) for x in out)
    if key == "mu":
        out = _numbers(v, key)
        _in_range(out, key, 0.1, 1.5, "")  # plant_sim.params.TireParams.mu's range, checked again on load
        return out
    if key == "duration":
        d = _number(v, key)
        if not 0.0 < d <= 3600.0:
            raise SpecError(f"duration: {d:g} s is out of range (allowed: 0 .. 3600 s)")
        return d
    if key in ("boundary", "reference_runs"):
        if isinstance(v, str) and v.lower() in ("true", "false"):
            v = v.lower() == "true"
        if not isinstance(v, bool):
            raise SpecError(f"{key}: {v!r} is not true or false")
        return v
    if key == "bracket":
        b = _numbers(v, key)
        if len(b) != 2 or not 0.0 < b[0] < b[1] <= 45.0:
            raise SpecError(f"bracket: need [lo, hi] with 0 < lo < hi <= 45 deg (got {list(b)})")
        return b
    if key == "tolerance":
        t = _number(v, key)
        if not 0.001 <= t <= 1.0:
            raise SpecError(f"tolerance: {t:g} deg is out of range (allowed: 0.001 .. 1 deg)")
        return t
    if key == "coarse_points":
        n = _number(v, key)
        if n != int(n) or not 3 <= n <= 200:
            raise SpecError(f"coarse_points: {v!r} is not an integer in 3 .. 200")
        return int(n)
    raise SpecError(f"unknown key {key!r} (allowed: {', '.join(KEYS)})")


def build_spec(values: dict[str, Any], source: str = "<flags>", base: SweepSpec | None = None,
               root: Path | None = None) -> SweepSpec:
    """``base`` with ``values`` (raw TOML values or flag text) applied, checked.
    ``root``: the directory relative vehicle/calibration paths are taken from."""
    where = "" if source == "<flags>" else f"{source}: "
    changes: dict[str, Any] = {}
    for key, v in values.items():
        try:
            changes[key] = _coerce(key, v)
        except SpecError as exc:
            raise SpecError(where + str(exc)) from None
        if root is not None and key in ("vehicles", "calibrations"):
            changes[key] = tuple(_relative_to(root, p) for p in changes[key])
    spec = replace(base or SweepSpec(), source=source, **changes)
    try:
        check(spec)
    except SpecError as exc:
        raise SpecError(where + str(exc)) from None
    return spec


def _relative_to(root: Path, p: str) -> str:
    cand = root / p
    return str(cand) if not Path(p).is_absolute() and cand.exists() else p


def load_spec(path: Path) -> SweepSpec:
    """Read and check a spec file."""
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise SpecError(f"{path}: spec file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from None
    return build_spec(data, source=str(path), root=path.parent)


def check(spec: SweepSpec) -> None:
    """Whole-spec checks: names against the registries, files load, something to run."""
    for key in ("maneuvers", "speeds", "vehicles", "calibrations", "seeds", "mu"):
        if not getattr(spec, key):
            raise SpecError(f"{key}: empty list")
        if len(set(getattr(spec, key))) != len(getattr(spec, key)):
            raise SpecError(f"{key}: repeated values")
    known = registered_maneuvers()
    for m in spec.maneuvers:
        if m not in known and not m.startswith("csv:"):
            raise SpecError(f"maneuvers: unknown manoeuvre {m!r} (allowed: {', '.join(known)}, csv:FILE)")
    laws = registered_laws()
    for law in spec.laws:
        if law not in laws:
            raise SpecError(f"laws: unknown law {law!r} (allowed: {', '.join(laws)})")
    if not spec.boundary and not spec.amplitudes:
        raise SpecError("amplitudes: a grid sweep needs amplitudes (or set boundary = true)")
    _check_files(spec)


def _check_files(spec: SweepSpec) -> None:
    from firmware_py.calibration import load_calibration
    from plant_sim.params import load_vehicle
    for v in spec.vehicles:
        try:
            cfg = load_vehicle(v)
            for mu in spec.mu:
                if mu is not None:
                    cfg.with_changes(tire={"mu": mu})
        except (ValueError, FileNotFoundError) as exc:
            raise SpecError(f"vehicles: {exc}") from None
    for c in spec.calibrations:
        try:
            load_calibration(c)
        except (ValueError, FileNotFoundError) as exc:
            raise SpecError(f"calibrations: {exc}") from None
    from plant_sim.maneuvers import load_csv_profile
    for m in spec.maneuvers:
        if m.startswith("csv:"):
            try:
                load_csv_profile(m[4:])
            except (ValueError, FileNotFoundError) as exc:
                raise SpecError(f"maneuvers: {exc}") from None


def effective_laws(spec: SweepSpec) -> tuple[str, ...]:
    return spec.laws or registered_laws()
