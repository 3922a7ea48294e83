"""The plant: the pure functions of :mod:`.dynamics` wrapped with their discrete parts.

``Plant(vehicle, maneuver, seed)`` owns the state vector, the contact mode, the brake
hydraulics, the driver's throttle and the sensor models. It knows nothing about CAN
(:mod:`.node` puts it on a bus, :mod:`.brake_unit` decides the brake demand)::

    plant = Plant("paper_table1", make_maneuver("dlc"), seed=0)
    while plant.t < 6.0 and not plant.rolled_over:
        plant.apply_brake_demand(0.0, 0.0)     # bar, per rear wheel
        plant.step(0.01)                        # 10 RK4 steps of 1 ms
    print(plant.outcome, plant.stats)

Per physics step: hydraulics step -> steering input (zero-order hold) -> RK4 with the
inputs held -> contact events (lift / touchdown / rollover). The RK4 step and the contact
events run compiled through :mod:`.fast_step` (``Plant(..., fast=True)``, the default):
the same functions as the readable reference path (``fast=False``, interpreted:
:func:`.integrator.rk4_step` on :func:`.dynamics.derivatives`, then
:func:`.dynamics.contact_events`), with the same numbers to the last bit.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .brakes import BrakeHydraulics
from .driver import SpeedHold, hold_drive_torque
from .dynamics import (CONTACT_ALL, ROLL, EVENT_NAMES, EVENT_NONE, PHI, PHI_D, PSI, VX, VY, W_F, W_RL,
                       W_RR, Aux, Inputs, ModelParams, contact_events, derivatives, evaluate, initial_state,
                       kinetic_energy)
from .dynamics import R as _R
from .dynamics import X as _X
from .dynamics import Y as _Y
from .integrator import rk4_step
from .maneuvers import Maneuver, make_maneuver
from .params import VehicleConfig, load_vehicle
from .sensors import SensorModel
from .vertical_loads import body_tilt, rollover_index

_new_tuple = tuple.__new__

OUTCOME_NO_LIFT = "no lift"
OUTCOME_LIFT = "lift and touchdown"
OUTCOME_LIFTED = "lifted at end"        # a wheel still up when the run ended (not rolled over)
OUTCOME_ROLLED = "rolled over"
OUTCOMES = (OUTCOME_NO_LIFT, OUTCOME_LIFT, OUTCOME_LIFTED, OUTCOME_ROLLED)


def _numba_available() -> bool:
    """numba is a dependency (pyproject); a venv made before it was added runs the same
    physics interpreted (~20x slower) and says so once on stderr."""
    global _NUMBA
    if _NUMBA is None:
        import importlib.util
        import sys

        _NUMBA = importlib.util.find_spec("numba") is not None
        if not _NUMBA:
            print("plant_sim: numba is not installed (pip install -e .): the plant runs interpreted, "
                  "~20x slower", file=sys.stderr)
    return _NUMBA


_NUMBA: bool | None = None


@dataclass(frozen=True)
class Truth:
    """The plant's true state at time t (what PlantTruthA/B/C carry, and more)."""

    t: float
    delta: float            # rad, front road-wheel angle
    vx: float
    vy: float
    speed: float
    beta: float             # rad, atan2(vy, vx)
    yaw_rate: float         # rad/s, + = CCW
    psi: float
    x: float
    y: float
    ax: float               # m/s^2, CoG acceleration, body axes
    ay: float
    fz_f: float             # N
    fz_rl: float
    fz_rr: float
    fz_f_norm: float        # F_z / (m g), as in the paper's Fig. 6
    fz_rl_norm: float
    fz_rr_norm: float
    ri: float               # eq. (19) from the true vertical forces
    roll: float             # rad, + = left side up (about the active tipping axis)
    roll_rate: float
    lift_left: bool
    lift_right: bool
    rolled_over: bool
    pressure_left: float    # bar, actual
    pressure_right: float
    wheel_speed_front: float   # m/s, omega R
    wheel_speed_rl: float
    wheel_speed_rr: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class Plant:
    """Nonlinear delta-tricycle plant. See the module docstring."""

    def __init__(self, vehicle: VehicleConfig | str | Path | None = None,
                 maneuver: Maneuver | str = "dlc", seed: int = 0, physics_dt: float = 0.001,
                 speed: float | None = None, fast: bool = True, throttle: str | None = None) -> None:
        """``throttle`` overrides the driver's throttle mode ('hold', 'speed', 'off'); by
        default the manoeuvre's (ramp-steer: 'speed'), else the vehicle file's."""
        if not (0 < physics_dt <= 0.001 + 1e-12):
            raise ValueError(f"physics_dt must be in (0, 1 ms] (>= 1 kHz), got {physics_dt}")
        self.config = vehicle if isinstance(vehicle, VehicleConfig) else load_vehicle(vehicle)
        self.maneuver = make_maneuver(maneuver) if isinstance(maneuver, str) else maneuver
        self.maneuver.reset()
        self.seed = seed
        self.dt = physics_dt
        self.speed0 = float(self.maneuver.speed if speed is None else speed)
        self.params = ModelParams.from_config(self.config)
        self._fast_step = None
        self._evaluate = evaluate
        self.fast = fast
        self.x: np.ndarray = initial_state(self.speed0, self.params)
        self.contact = CONTACT_ALL
        self.rolled_over = False
        self.brakes = BrakeHydraulics(self.config.brake, physics_dt)
        self.throttle = throttle or self.maneuver.throttle or self.config.driver.throttle
        if self.throttle not in ("hold", "speed", "off"):
            raise ValueError(f"throttle must be 'hold', 'speed' or 'off', got {self.throttle!r}")
        self.drive_torque = hold_drive_torque(self.config, self.speed0, self.throttle)
        self._speed_hold = SpeedHold(self.config, self.speed0) if self.throttle == "speed" else None
        self.rng = np.random.default_rng(seed)
        self.sensors = SensorModel(self.config.sensors, self.rng)
        self.k = 0
        self._delta_k = -1
        self._delta = 0.0
        self._u = Inputs(0.0, self.drive_torque, self.drive_torque, 0.0, 0.0, CONTACT_ALL)
        self._last_sample: tuple[float, float] | None = None
        self.events: list[tuple[float, str]] = []
        self._lift_steps = 0
        self.stats: dict[str, Any] = {
            "max_abs_ri": 0.0, "first_lift_time": None, "first_lift_side": None,
            "ay_at_first_lift": None, "roll_at_first_lift": None, "speed_at_first_lift": None,
            "lift_count": 0, "touchdowns": 0, "lift_time_total": 0.0, "max_roll": 0.0,
            "max_lift_height": 0.0, "rollover_time": None,
        }

    # ------------------------------------------------------------------ stepping
    @property
    def fast(self) -> bool:
        """True: each physics step runs the compiled step of :mod:`.fast_step` (the same
        functions, compiled by numba); False: the readable reference, interpreted,
        ``rk4_step(derivatives, ...)`` + ``contact_events``. Settable at any time."""
        return self._fast_step is not None

    @fast.setter
    def fast(self, on: bool) -> None:
        if on and _numba_available():
            from .fast_step import make_evaluate, make_step   # numba: imported only when used

            self._fast_step = make_step(self.params, self.dt)
            self._evaluate = make_evaluate(self.params)
        else:
            self._fast_step = None
            self._evaluate = lambda x, u: evaluate(x, u, self.params)

    @property
    def t(self) -> float:
        return self.k * self.dt

    def apply_brake_demand(self, left_bar: float, right_bar: float) -> None:
        """Pressure demand (bar) for the rear-left / rear-right circuits (hydraulics follow)."""
        self.brakes.demand(left_bar, right_bar)

    def delta_now(self) -> float:
        """Road-wheel angle applied over the next physics step (rad)."""
        if self._delta_k != self.k:
            self._delta = float(self.maneuver.delta(self.t, self))
            self._delta_k = self.k
        return self._delta

    def step(self, dt: float | None = None) -> None:
        """Advance by ``dt`` (default one physics step) in fixed RK4 steps."""
        n = 1 if dt is None else int(round(dt / self.dt))
        if dt is not None and (n < 1 or abs(n * self.dt - dt) > 1e-9):
            raise ValueError(f"step {dt} s is not a multiple of the physics step {self.dt} s")
        for _ in range(n):
            self._substep()

    def _substep(self) -> None:
        pl, pr = self.brakes.step()
        if self.rolled_over:            # on its side: nothing left to simulate
            self.k += 1
            return
        k = self.k
        if self._delta_k != k:          # = self.delta_now(), inlined (runs 1000x per s)
            self._delta = float(self.maneuver.delta(k * self.dt, self))
            self._delta_k = k
        if self._speed_hold is not None:
            self.drive_torque = self._speed_hold.torque(math.hypot(self.x[VX], self.x[VY]), self.dt)
        td = self.drive_torque
        # tuple.__new__: a NamedTuple's own constructor costs 0.5 us
        u = _new_tuple(Inputs, (self._delta, td, td, pl, pr, self.contact))
        self._u = u
        fast_step = self._fast_step
        if fast_step is not None:
            x, contact, rolled, event, ri = fast_step(self.x, u)
        else:
            x, contact, rolled, event, ri = contact_events(rk4_step(derivatives, self.x, u, self.params, self.dt),
                                                           self.contact, self.params)
        self.x = x
        self.k = k + 1
        st = self.stats
        m = st["max_abs_ri"]
        if ri > m or -ri > m:
            st["max_abs_ri"] = abs(ri)
        if contact != CONTACT_ALL:
            self._lift_steps += 1
            th = abs(x[PHI])
            if th > st["max_roll"]:
                st["max_roll"] = th
                st["max_lift_height"] = self.params.geo.wheel_arm * math.sin(th)
            st["lift_time_total"] = self._lift_steps * self.dt
        if event != EVENT_NONE:
            self._on_event(EVENT_NAMES[event], contact)
        self.contact = contact
        if rolled:
            self.rolled_over = True
            st["rollover_time"] = self.t
            self.events.append((self.t, "rolled_over"))

    def _on_event(self, event: str, contact: int) -> None:
        st = self.stats
        self.events.append((self.t, event))
        if event.startswith("lift"):
            st["lift_count"] += 1
            if st["first_lift_time"] is None:
                aux = self.aux()
                st["first_lift_time"] = self.t
                st["first_lift_side"] = "left" if contact > 0 else "right"
                st["ay_at_first_lift"] = aux.ay
                st["roll_at_first_lift"] = self.x[ROLL]
                st["speed_at_first_lift"] = self.speed
        elif event == "touchdown":
            st["touchdowns"] += 1

    def run(self, duration: float) -> "Plant":
        """Step (without brake demand changes) until ``duration`` or rollover."""
        n = int(round(duration / self.dt))
        while self.k < n and not self.rolled_over:
            self._substep()
        return self

    # ------------------------------------------------------------------- truth
    def aux(self) -> Aux:
        """Loads, forces and accelerations at the current state (one extra evaluation)."""
        u = self._u._replace(contact=self.contact, delta=self.delta_now(),
                             p_rl=self.brakes.left, p_rr=self.brakes.right)
        return self._evaluate(self.x, u)[1]

    @property
    def vx(self) -> float:
        return self.x[VX]

    @property
    def vy(self) -> float:
        return self.x[VY]

    @property
    def speed(self) -> float:
        return math.hypot(self.x[VX], self.x[VY])

    @property
    def beta(self) -> float:
        """Sideslip at the CoG, atan2(v_y, v_x) (the paper's beta)."""
        return math.atan2(self.x[VY], self.x[VX])

    @property
    def yaw_rate(self) -> float:
        return self.x[_R]

    @property
    def psi(self) -> float:
        return self.x[PSI]

    @property
    def x_pos(self) -> float:
        return self.x[_X]

    @property
    def y_pos(self) -> float:
        return self.x[_Y]

    @property
    def roll(self) -> float:
        return self.x[PHI]

    @property
    def lift_left(self) -> bool:
        return self.contact > 0

    @property
    def lift_right(self) -> bool:
        return self.contact < 0

    @property
    def brake_pressures(self) -> tuple[float, float]:
        return self.brakes.left, self.brakes.right

    @property
    def kinetic_energy(self) -> float:
        return kinetic_energy(self.x, self.params)

    @property
    def outcome(self) -> str:
        if self.rolled_over:
            return OUTCOME_ROLLED
        if self.stats["lift_count"] == 0:
            return OUTCOME_NO_LIFT
        return OUTCOME_LIFTED if self.contact != CONTACT_ALL else OUTCOME_LIFT

    def truth(self) -> Truth:
        x = self.x
        a = self.aux()
        v = self.config.vehicle
        mg = v.m * v.g
        R_w = self.params.R
        return Truth(
            t=self.t, delta=self.delta_now(), vx=x[VX], vy=x[VY], speed=self.speed, beta=self.beta,
            yaw_rate=x[_R], psi=x[PSI], x=x[_X], y=x[_Y], ax=a.ax, ay=a.ay,
            fz_f=a.fz_f, fz_rl=a.fz_rl, fz_rr=a.fz_rr,
            fz_f_norm=a.fz_f / mg, fz_rl_norm=a.fz_rl / mg, fz_rr_norm=a.fz_rr / mg,
            ri=rollover_index(a.fz_rl, a.fz_rr), roll=x[PHI], roll_rate=x[PHI_D],
            lift_left=self.contact > 0, lift_right=self.contact < 0, rolled_over=self.rolled_over,
            pressure_left=self.brakes.left, pressure_right=self.brakes.right,
            wheel_speed_front=x[W_F] * R_w, wheel_speed_rl=x[W_RL] * R_w, wheel_speed_rr=x[W_RR] * R_w)

    # ----------------------------------------------------------------- sensors
    def sample_sensors(self, truth: Truth | None = None) -> dict[str, float]:
        """One sample of every sensor (keyed by DBC signal name, SI units)."""
        tr = truth or self.truth()
        t = self.t
        if self._last_sample is None or t <= self._last_sample[0]:
            rate = 0.0
        else:
            rate = (tr.delta - self._last_sample[1]) / (t - self._last_sample[0])
        self._last_sample = (t, tr.delta)
        roll_x, pitch = body_tilt(tr.roll, self.params.geo)
        return self.sensors.sample(tr.delta, rate, tr.yaw_rate, tr.ax, tr.ay, roll_x, pitch,
                                   self.config.vehicle.g,
                                   (tr.wheel_speed_front, tr.wheel_speed_rl, tr.wheel_speed_rr))


def simulate(plant: Plant, duration: float, record_every: float = 0.01,
             brake: tuple[float, float] | None = None) -> dict[str, np.ndarray]:
    """Run ``plant`` open loop for ``duration`` (or to rollover), recording its truth
    every ``record_every`` s; returns arrays keyed by :class:`Truth` field names."""
    n_sub = int(round(record_every / plant.dt))
    rows: list[Truth] = [plant.truth()]
    end = int(round(duration / plant.dt))
    while plant.k < end and not plant.rolled_over:
        if brake is not None:
            plant.apply_brake_demand(*brake)
        for _ in range(min(n_sub, end - plant.k)):
            plant._substep()
            if plant.rolled_over:
                break
        rows.append(plant.truth())
    keys = Truth.__dataclass_fields__.keys()
    return {k: np.array([getattr(r, k) for r in rows]) for k in keys}
