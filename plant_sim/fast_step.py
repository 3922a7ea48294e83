"""The plant's hot path: the readable step, compiled. No equation is written here.

:func:`.integrator.rk4_step` on :func:`.dynamics.derivatives`, then
:func:`.dynamics.contact_events`, is the plant's physics step; this module compiles
exactly those functions (and the ones they call in :mod:`.tire`, :mod:`.vertical_loads`,
:mod:`.brakes`) with numba's ``njit``: the same source, compiled instead of interpreted.
``tests/plant_sim/test_fast_step.py`` runs both on the same cases.

Why numba: one physics step is ~1000 floating-point operations in four derivative
evaluations; interpreted, CPython spends ~30 ns of bytecode on each (~40 us per 1 ms
step: the plant alone at 24x real time). Compiled, a step is ~2 us, and the closed loop
is dominated by the CAN path and the RCU instead.

How: every function on the path is registered with ``numba.extending.register_jitable``
(it stays a plain Python function when called from Python, and is compiled when a
jitted function calls it); one ``njit`` entry point takes (state, inputs, params, h).
The compiled code is cached on disk (``cache=True``); numba keys that cache on this
file only, so the key also includes a hash of the physics sources (:data:`_SOURCES`):
editing any of them recompiles. The call goes straight to the compiled entry point:
numba's dispatcher would type the nested parameter tuple on every call (~100 us), the
entry point only unboxes it (~2 us).
"""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Callable

import numba
import numpy as np
from numba.extending import register_jitable

from . import brakes, dynamics, integrator, tire, vertical_loads
from .dynamics import Inputs, ModelParams

# (new state, new contact mode, rolled over, event code, RI): see dynamics.contact_events
StepResult = tuple[np.ndarray, int, bool, int, float]

# every function the step runs, callees first
_PHYSICS = (tire.magic_formula, tire.slips, tire.lateral_B, tire.combined_forces,
            brakes.brake_torque,
            vertical_loads.ground_loads, vertical_loads.critical_angle, vertical_loads._side,
            vertical_loads.roll_acceleration, vertical_loads.lifted_loads, vertical_loads.rollover_index,
            dynamics._spin_acc, dynamics._rolling_torque, dynamics.roll_moment, dynamics._loads,
            dynamics._slip_lag, dynamics.evaluate,
            dynamics.derivatives, dynamics.contact_events, integrator._offset, integrator.rk4_step)
_SOURCES = (tire, brakes, vertical_loads, dynamics, integrator)

def _physics_hash() -> str:
    h = hashlib.sha256()
    for mod in _SOURCES:
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()[:16]


for _fn in _PHYSICS:
    register_jitable(_fn)
_derivatives, _rk4_step, _contact_events, _evaluate = (dynamics.derivatives, integrator.rk4_step,
                                                      dynamics.contact_events, dynamics.evaluate)
# numba keys its disk cache on this file and the function's name: the name carries the
# hash of the physics sources, so that editing any of them recompiles
_TAG = _physics_hash()


def _physics_step(x, u, p, h):
    return _contact_events(_rk4_step(_derivatives, x, u, p, h), u.contact, p)


def _physics_evaluate(x, u, p):
    return _evaluate(x, u, p)


_compiled = {}
for _fn in (_physics_step, _physics_evaluate):
    _fn.__qualname__ = _fn.__name__ = f"{_fn.__name__}_{_TAG}"
    _compiled[_fn.__name__.rsplit("_", 1)[0]] = numba.njit(cache=True)(_fn)


def _entry_point(name: str, *args) -> Callable:
    """The compiled entry point of ``name`` for the types of ``args`` (compiling once)."""
    jitted = _compiled[name]
    jitted(*args)     # compiles (or loads from the disk cache) for these argument types
    return jitted.overloads[jitted.signatures[-1]].entry_point


def make_step(p: ModelParams, h: float) -> Callable[[np.ndarray, Inputs], StepResult]:
    """``step(x, u) -> (x_new, contact, rolled_over, event, ri)``, the compiled::

        contact_events(rk4_step(derivatives, x, u, p, h), u.contact, p)
    """
    entry = None

    def step(x: np.ndarray, u: Inputs) -> StepResult:
        nonlocal entry
        if entry is None:
            entry = _entry_point("_physics_step", x, u, p, h)
        return entry(x, u, p, h)

    return step


def make_evaluate(p: ModelParams) -> Callable[[np.ndarray, Inputs], tuple[tuple[float, ...], dynamics.Aux]]:
    """``evaluate(x, u)``: the compiled :func:`.dynamics.evaluate` (derivatives and Aux)."""
    entry = None

    def evaluate(x: np.ndarray, u: Inputs):
        nonlocal entry
        if entry is None:
            entry = _entry_point("_physics_evaluate", x, u, p)
        return entry(x, u, p)

    return evaluate
