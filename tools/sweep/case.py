"""One case of a sweep (one closed-loop run) and its identity.

A case's key is a SHA-256 over its full configuration - every input of the run,
with the vehicle and the calibration by their loaded CONTENT (so an edited file,
or a file reached through a calibration's ``base``, is a different case) - and the
project version (package version + a digest of the code that computes a row), so a
result is reused by ``--resume`` only when the very same code would compute it.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from tools.bench.closed_loop import SimConfig

REPO_ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Case:
    """Inputs of one run. Strings for vehicle/calibration as the spec gave them."""

    maneuver: str
    speed_mps: float
    amplitude_deg: float
    law: str
    vehicle: str = "paper_table1"
    calibration: str = "paper_table1"
    mu: float | None = None          # None: the vehicle file's own [tire] mu
    seed: int = 0
    duration_s: float | None = None  # None: the manoeuvre's default
    rate_hz: float = 100.0

    def sim_config(self) -> SimConfig:
        return SimConfig(maneuver=self.maneuver, speed=self.speed_mps, amplitude_deg=self.amplitude_deg,
                         duration=self.duration_s, vehicle=Path(self.vehicle), calibration=Path(self.calibration),
                         law=self.law, rate_hz=self.rate_hz, seed=self.seed, mu=self.mu)

    def with_law(self, law: str) -> "Case":
        return dataclasses.replace(self, law=law)

    def open_loop_twin(self) -> tuple:
        """What an ``off`` run must share with this case to be its open-loop comparison."""
        return (self.maneuver, self.speed_mps, self.amplitude_deg, self.vehicle, self.mu, self.seed,
                self.duration_s, self.rate_hz)

    def inputs(self) -> dict:
        return dataclasses.asdict(self)


# What computes a row: a change in any of these files can change a result.
RESULT_SOURCES = ("dbc", "firmware_py", "plant_sim", "tools/bench", "tools/sweep/task.py", "tools/sweep/case.py")


@functools.lru_cache(maxsize=1)
def project_version() -> str:
    """``<package version>+src.<digest>``: the digest is SHA-256 over the files that compute a
    row (``RESULT_SOURCES``: code, DBC, bundled vehicles and calibrations), so it changes
    exactly when a result could - not for a README or a test - and needs no git."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        v = version("trike")
    except PackageNotFoundError:
        v = "0+unknown"
    return f"{v}+src.{source_digest(REPO_ROOT)}"


def source_digest(repo: Path, sources: tuple[str, ...] = RESULT_SOURCES) -> str:
    """12 hex digits of SHA-256 over the names and bytes of the .py/.dbc/.toml files of ``sources``."""
    h = hashlib.sha256()
    for src in sources:
        root = repo / src
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*")
                                                     if p.suffix in (".py", ".dbc", ".toml") and p.is_file())
        for p in files:
            h.update(str(p.relative_to(repo)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def _content(obj) -> object:
    d = dataclasses.asdict(obj)
    d.pop("source", None)
    return d


@functools.lru_cache(maxsize=256)
def vehicle_fingerprint(vehicle: str, mu: float | None) -> str:
    from plant_sim.params import load_vehicle
    return _digest(_content(load_vehicle(vehicle, mu)))


@functools.lru_cache(maxsize=256)
def calibration_fingerprint(calibration: str) -> str:
    from firmware_py.calibration import load_calibration
    return _digest(_content(load_calibration(calibration)))


@functools.lru_cache(maxsize=256)
def maneuver_fingerprint(maneuver: str) -> str:
    if maneuver.startswith("csv:"):
        return maneuver + ":" + hashlib.sha256(Path(maneuver[4:]).read_bytes()).hexdigest()
    return maneuver


def _digest(obj: object) -> str:
    text = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def case_key(case: Case, version: str | None = None) -> str:
    """The case's identity: 24 hex digits of SHA-256 over its full configuration and the version."""
    ident = {
        "maneuver": maneuver_fingerprint(case.maneuver),
        "speed_mps": case.speed_mps, "amplitude_deg": case.amplitude_deg, "law": case.law,
        "vehicle": vehicle_fingerprint(case.vehicle, case.mu),
        "calibration": calibration_fingerprint(case.calibration),
        "seed": case.seed, "duration_s": case.duration_s, "rate_hz": case.rate_hz,
        "version": version if version is not None else project_version(),
    }
    return _digest(ident)[:24]


def outcome_level(row: dict) -> int | None:
    """0 all wheels down, 1 a wheel lifted (no rollover), 2 rolled over; None for an error row."""
    if row.get("status") != "ok":
        return None
    if row.get("rolled_over"):
        return 2
    return 1 if (row.get("wheel_lift_s") or 0.0) > 0.0 else 0
