"""filterpy's ``KalmanFilter.predict`` and ``update`` for the RCU's filter (2 states,
2 inputs, 2 measurements) as straight-line code on Python floats, generated from filterpy.

Why: filterpy builds some 40 small numpy arrays per predict + update (18-29 us alone, 35 us
in the RCU cycle on this machine); the same arithmetic on floats costs 3 us alone, 7 in the cycle
(benchmarks/controller_step.py).

How (the codec's precedent: a generated fast path, checked against its reference before
use): :func:`_trace` runs filterpy's own ``predict`` and ``update`` on a ``KalmanFilter``
whose arrays hold symbols (numpy ``object`` arrays of :class:`_Sym`); every arithmetic
operation filterpy performs is recorded in filterpy's order (numpy's object ``dot`` sums
left to right) and becomes one line of Python. Nothing here restates the Kalman
equations: were filterpy's algorithm to change (another covariance update, say), the
generated code would change with it. The inverse of S is the estimator's closed form,
:func:`inverse2` -- the function its filterpy instance is given as ``kf.inv`` -- called
from the generated code, so both paths share it and its singularity guard.

Check (:func:`self_check`, once per process before first use, about 28 ms, and in the tests):
the generated code does not depend on the calibration (the matrices are its arguments); on
steps of the first calibrated model it is built for, it must give

- bit for bit what filterpy's ``predict``/``update`` give on ``object`` arrays of floats
  (the same operations in the same order: the trace is exact), and
- within :data:`TOLERANCE` (relative to each matrix's largest entry) of filterpy on
  float64 arrays. numpy does 2x2 products in BLAS, whose kernels may fuse a multiply
  and an add (FMA) or sum in another order depending on the CPU, so float64 results
  can differ from the float code in the last bit; the float code is the same on every
  machine.

Matrices are flat row-major tuples: x (2), P (4), F (4), B (4), u (2), Q (4), z (2),
H (4), R (4). ``predict(*x, *P, *F, *B, *u, *Q) -> (*x, *P)``;
``update(*x, *P, *z, *H, *R) -> (*x, *P, *y, *SI)`` (y the innovation, SI the inverse
of its covariance); ``update`` raises :class:`SingularInnovation` where filterpy's
inverse would be asked of a singular or non-finite S.
"""
from __future__ import annotations

import math
import warnings
from typing import Callable, NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter

# float code vs filterpy on float64 on the calibrated model's steps, relative to each matrix's
# largest entry (seen here: 4.7e-16, the last bit; random ill-conditioned steps reach 1e-11)
TOLERANCE = 1e-12


class SingularInnovation(ArithmeticError):
    """S has a zero or non-finite determinant: no closed-form inverse."""


def inverse2(a: float, b: float, c: float, d: float) -> tuple[float, float, float, float]:
    """Inverse of [[a, b], [c, d]] (row-major), closed form: [[d, -b], [-c, a]] / det."""
    det = a * d - b * c
    if det == 0.0 or not math.isfinite(det):
        raise SingularInnovation(det)
    return d / det, -b / det, -c / det, a / det


# --- tracing -----------------------------------------------------------------------------

class _Tape:
    """The operations recorded while filterpy runs on symbols, in order."""

    def __init__(self) -> None:
        self.lines: list[tuple[tuple[str, ...], str, tuple[str, ...]]] = []   # (targets, expr, operands)
        self._n = 0

    def result(self, expr: str, operands: tuple[str, ...]) -> "_Sym":
        name = f"t{self._n}"
        self._n += 1
        self.lines.append(((name,), expr, operands))
        return _Sym(self, name)

    def call(self, fn: str, args: tuple["_Sym", ...], n_out: int) -> tuple["_Sym", ...]:
        names = tuple(f"t{self._n + i}" for i in range(n_out))
        self._n += n_out
        operands = tuple(a.name for a in args)
        self.lines.append((names, f"{fn}({', '.join(operands)})", operands))
        return tuple(_Sym(self, n) for n in names)


def _operand(x: object) -> tuple[str, tuple[str, ...]]:
    """(source text, symbol names) of one operand: a symbol or a finite float constant."""
    if isinstance(x, _Sym):
        return x.name, (x.name,)
    if isinstance(x, (float, int, np.floating, np.integer)) and not isinstance(x, bool) and math.isfinite(x):
        return repr(float(x)), ()   # a constant of filterpy's (1.0 of alpha_sq, the identity's 1.0 and 0.0)
    raise TypeError(f"cannot trace an operand of type {type(x).__name__}: {x!r}")


class _Sym:
    """One float of filterpy's computation; arithmetic on it is recorded on the tape."""

    __slots__ = ("tape", "name")

    def __init__(self, tape: _Tape, name: str) -> None:
        self.tape, self.name = tape, name

    def _bin(self, op: str, other: object, reflected: bool) -> "_Sym":
        (a, da), (b, db) = _operand(self), _operand(other)
        if reflected:
            (a, da), (b, db) = (b, db), (a, da)
        return self.tape.result(f"{a} {op} {b}", da + db)

    def __add__(self, o): return self._bin("+", o, False)
    def __radd__(self, o): return self._bin("+", o, True)
    def __sub__(self, o): return self._bin("-", o, False)
    def __rsub__(self, o): return self._bin("-", o, True)
    def __mul__(self, o): return self._bin("*", o, False)
    def __rmul__(self, o): return self._bin("*", o, True)
    def __truediv__(self, o): return self._bin("/", o, False)
    def __rtruediv__(self, o): return self._bin("/", o, True)
    def __neg__(self): return self.tape.result(f"-{self.name}", (self.name,))
    def __deepcopy__(self, memo): return self    # filterpy keeps a deepcopy of z


def _symbols(tape: _Tape, prefix: str, rows: int, cols: int) -> tuple[np.ndarray, list[str]]:
    names = [f"{prefix}{i}{j}" if cols > 1 else f"{prefix}{i}" for i in range(rows) for j in range(cols)]
    arr = np.empty((rows, cols), dtype=object)
    arr.ravel()[:] = [_Sym(tape, n) for n in names]
    return arr, names


def _names(arr: np.ndarray) -> list[str]:
    return [_operand(x)[0] for x in arr.ravel()]


def _source(fname: str, params: list[str], tape: _Tape, outputs: list[str]) -> str:
    """The function, keeping only the lines the outputs depend on."""
    need = set(outputs)
    keep = []
    for targets, expr, operands in reversed(tape.lines):
        if need.intersection(targets):
            keep.append((targets, expr))
            need.update(operands)
    body = [f"    {', '.join(t)} = {e}" for t, e in reversed(keep)]
    return "\n".join([f"def {fname}({', '.join(params)}):", *body, f"    return ({', '.join(outputs)},)"])


def _traced_filter(tape: _Tape) -> KalmanFilter:
    kf = KalmanFilter(dim_x=2, dim_z=2, dim_u=2)

    def inv(S: np.ndarray) -> np.ndarray:      # the estimator's kf.inv, on symbols
        out = np.empty((2, 2), dtype=object)
        out.ravel()[:] = tape.call("_inverse2", tuple(S.ravel()), 4)
        return out
    kf.inv = inv
    return kf


def _trace() -> str:
    """The source of ``predict`` and ``update``, traced from filterpy as the estimator
    calls them: ``kf.predict(u)`` with kf's own F, B, Q; ``kf.update(z, None, H)`` with kf.R."""
    tape = _Tape()
    kf = _traced_filter(tape)
    (kf.x, nx), (kf.P, nP) = _symbols(tape, "x", 2, 1), _symbols(tape, "P", 2, 2)
    (kf.F, nF), (kf.B, nB), (u, nu), (kf.Q, nQ) = (_symbols(tape, "F", 2, 2), _symbols(tape, "B", 2, 2),
                                                   _symbols(tape, "u", 2, 1), _symbols(tape, "Q", 2, 2))
    kf.predict(u)
    predict = _source("predict", nx + nP + nF + nB + nu + nQ, tape, _names(kf.x) + _names(kf.P))
    tape = _Tape()
    kf = _traced_filter(tape)
    (kf.x, nx), (kf.P, nP) = _symbols(tape, "x", 2, 1), _symbols(tape, "P", 2, 2)
    (z, nz), (H, nH), (kf.R, nR) = _symbols(tape, "z", 2, 1), _symbols(tape, "H", 2, 2), _symbols(tape, "R", 2, 2)
    kf.update(z, None, H)
    update = _source("update", nx + nP + nz + nH + nR, tape,
                     _names(kf.x) + _names(kf.P) + _names(kf.y) + _names(kf.SI))
    return predict + "\n\n\n" + update + "\n"


class Steps(NamedTuple):
    predict: Callable[..., tuple]
    update: Callable[..., tuple]
    source: str


def _compile() -> Steps:
    source = _trace()
    ns: dict = {"_inverse2": inverse2}
    exec(compile(source, "<kalman_scalar: traced from filterpy>", "exec"), ns)
    return Steps(ns["predict"], ns["update"], source)


# --- the check ---------------------------------------------------------------------------

def _filterpy_step(dtype, x, P, F, B, u, Q, z, H, R) -> tuple:
    """filterpy itself on arrays of ``dtype`` (float: float64; object: Python floats)."""
    def arr(vals, rows, cols):
        a = np.empty((rows, cols), dtype=dtype)
        a.ravel()[:] = [float(v) for v in vals]
        return a
    kf = KalmanFilter(dim_x=2, dim_z=2, dim_u=2)
    kf.inv = lambda S: arr(inverse2(*(float(s) for s in S.ravel())), 2, 2)
    kf.x, kf.P, kf.F, kf.B, kf.Q, kf.R = arr(x, 2, 1), arr(P, 2, 2), arr(F, 2, 2), arr(B, 2, 2), arr(Q, 2, 2), arr(R, 2, 2)
    kf.predict(arr(u, 2, 1))
    prior = tuple(float(v) for v in (*kf.x.ravel(), *kf.P.ravel()))
    kf.update(arr(z, 2, 1), None, arr(H, 2, 2))
    post = tuple(float(v) for v in (*kf.x.ravel(), *kf.P.ravel(), *kf.y.ravel(), *kf.SI.ravel()))
    return prior, post


_GROUPS = ((0, 2), (2, 6), (6, 8), (8, 12))    # x, P, y, SI in a flat (*x, *P, *y, *SI)


def _deviation(a: tuple, b: tuple) -> float:
    """Largest |a - b| over the groups (x, P, y, SI), relative to each group's largest |b|
    (inf when a non-finite value differs)."""
    worst = 0.0
    for lo, hi in _GROUPS:
        if hi > len(b):
            break
        scale = max(abs(v) for v in b[lo:hi]) or 1.0
        for p, q in zip(a[lo:hi], b[lo:hi]):
            if p != q:
                worst = max(worst, abs(p - q) / scale if math.isfinite(p - q) else math.inf)
    return worst


def self_check(steps: Steps, cases: list[tuple], tolerance: float = TOLERANCE) -> float:
    """``cases``: (x, P, F, B, u, Q, z, H, R) tuples. Raises AssertionError unless the
    generated steps equal filterpy on object arrays bit for bit and filterpy on float64
    within ``tolerance``; returns the largest float64 deviation seen (relative)."""
    worst = 0.0
    for case in cases:
        x, P, F, B, u, Q, z, H, R = case
        prior = steps.predict(*x, *P, *F, *B, *u, *Q)
        post = steps.update(*prior, *z, *H, *R)
        exact = _filterpy_step(object, *case)
        if [repr(v) for v in prior + post] != [repr(v) for v in exact[0] + exact[1]]:
            raise AssertionError("the generated Kalman step is not filterpy's arithmetic (object arrays)")
        ref = _filterpy_step(np.float64, *case)
        worst = max(worst, _deviation(prior, ref[0]), _deviation(post, ref[1]))
        if not worst <= tolerance:
            raise AssertionError(f"the generated Kalman step disagrees with filterpy (float64): {worst:.3g} "
                                 f"> {tolerance:g} relative")
    return worst


_STEPS: Steps | None = None
failure: str | None = None   # why the generated steps are not in use (their check failed), else None


def steps(cases: Callable[[], list[tuple]]) -> Steps | None:
    """The generated steps, traced, compiled and checked on ``cases()`` once per process;
    None when the check failed (the caller then uses filterpy; :data:`failure` says why)."""
    global _STEPS, failure
    if _STEPS is None and failure is None:
        s = _compile()
        try:
            self_check(s, cases())
        except AssertionError as exc:
            failure = str(exc)
            warnings.warn(f"kalman_scalar: {failure}; the filter runs on filterpy", RuntimeWarning, stacklevel=2)
            return None
        _STEPS = s
    return _STEPS
