"""Checked parameter dataclasses loaded from TOML: the one machinery of the house.

A parameter is a dataclass field declared with :func:`param` (a number with its allowed
range, unit and meaning), :func:`flag` (a boolean) or :func:`choice` (one of some
strings). :func:`build` makes the dataclass from a TOML table and checks every key:
an unknown key, a missing one (a field without a default), a value of the wrong type or
out of its range raises the caller's error class (a ``ValueError``) with one line that
names the file, the key, the value and what is allowed::

    <file>: vehicle.m = -5.0 is outside the allowed range (50, 5000] kg (mass m_CoG)

Ranges are closed unless ``lo_open``; ``nan`` is never accepted; ``inf`` only where
the field says ``allow_inf`` (e.g. a stiffness whose infinite value means rigid).
A field whose default factory is itself a parameter dataclass is a nested table
(``[control.paper]``). :func:`check_instance` re-checks an instance made in code
(``dataclasses.replace``) against the same ranges.

Both ``plant_sim.params`` (the plant's true vehicle) and ``firmware_py.calibration``
(the RCU's view of it) declare their tables with this module.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

_MISSING = dataclasses.MISSING


class ParamError(ValueError):
    """A parameter file or table is wrong (the default error class of this module)."""


def param(lo: float, hi: float, unit: str, doc: str, *, default: Any = _MISSING, lo_open: bool = False,
          kind: type = float, allow_inf: bool = False) -> Any:
    """A numeric field in ``[lo, hi]`` (``lo_open``: ``(lo, hi]``); ``kind`` float or int."""
    md = {"lo": lo, "hi": hi, "unit": unit, "doc": doc, "lo_open": lo_open, "kind": kind,
          "allow_inf": allow_inf}
    return dataclasses.field(default=default, metadata=md)


def flag(doc: str, *, default: Any = _MISSING) -> Any:
    """A boolean field (TOML ``true`` / ``false``)."""
    return dataclasses.field(default=default, metadata={"kind": bool, "doc": doc, "unit": ""})


def choice(options: tuple[str, ...], doc: str, *, default: Any = _MISSING) -> Any:
    """A string field, one of ``options``."""
    return dataclasses.field(default=default, metadata={"kind": str, "choices": tuple(options), "doc": doc,
                                                        "unit": ""})


def range_text(md: Mapping[str, Any]) -> str:
    """What a field allows, e.g. ``(50, 5000] kg``, ``true/false``, ``'hold' | 'off'``."""
    kind = md.get("kind", float)
    if kind is bool:
        return "true/false"
    if kind is str:
        return " | ".join(repr(c) for c in md["choices"])
    lb = "(" if md.get("lo_open") else "["
    unit = f" {md['unit']}" if md.get("unit") and md["unit"] != "-" else ""
    return f"{lb}{md['lo']:g}, {md['hi']:g}]{unit}"


def _nested(f: dataclasses.Field) -> type | None:
    fac = f.default_factory
    return fac if isinstance(fac, type) and dataclasses.is_dataclass(fac) else None


def check_value(f: dataclasses.Field, val: Any, key: str, src: str, error: type = ParamError) -> Any:
    """``val`` checked against field ``f``'s declaration; returns it as float/int/bool/str."""
    md = f.metadata
    kind = md.get("kind", float)
    doc = md.get("doc", "")
    if kind is bool:
        if not isinstance(val, bool):
            raise error(f"{src}: {key} = {val!r}: must be true or false ({doc})")
        return val
    if kind is str:
        if not isinstance(val, str) or val not in md["choices"]:
            raise error(f"{src}: {key} = {val!r}: must be one of {range_text(md)} ({doc})")
        return val
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise error(f"{src}: {key} = {val!r}: must be a number in {range_text(md)} ({doc})")
    if kind is int and not float(val).is_integer():
        raise error(f"{src}: {key} = {val!r}: must be an integer in {range_text(md)} ({doc})")
    v = float(val)
    lo, hi = md["lo"], md["hi"]
    finite_ok = math.isfinite(v) or (md.get("allow_inf") and v == math.inf)
    if not (finite_ok and (v > lo if md.get("lo_open") else v >= lo) and v <= hi):
        raise error(f"{src}: {key} = {val!r} is outside the allowed range {range_text(md)} ({doc})")
    return int(v) if kind is int else v


def build(cls: type, table: Any, where: str, src: str, error: type = ParamError, missing_hint: str = "") -> Any:
    """Instantiate parameter dataclass ``cls`` from TOML ``table`` (the ``[where]`` table
    of file ``src``), checking every key; nested dataclass fields are sub-tables."""
    if not isinstance(table, dict):
        raise error(f"{src}: [{where}] must be a table, got {type(table).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise error(f"{src}: unknown key(s) in [{where}]: {', '.join(unknown)}; allowed: {', '.join(fields)}")
    missing = [n for n, f in fields.items() if n not in table and f.default is _MISSING and not _nested(f)]
    if missing:
        raise error(f"{src}: missing key(s) in [{where}]: {', '.join(missing)}{missing_hint}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        sub = _nested(f)
        if sub is not None:
            if name not in table:
                raise error(f"{src}: missing table [{where}.{name}]")
            kwargs[name] = build(sub, table[name], f"{where}.{name}", src, error, missing_hint)
        elif name in table:
            kwargs[name] = check_value(f, table[name], f"{where}.{name}", src, error)
    return cls(**kwargs)


def check_instance(obj: Any, where: str, src: str, error: type = ParamError) -> None:
    """Every field of ``obj`` (and of its nested parameter dataclasses) within its range."""
    for f in dataclasses.fields(obj):
        val = getattr(obj, f.name)
        if dataclasses.is_dataclass(val):
            check_instance(val, f"{where}.{f.name}", src, error)
        elif f.metadata:
            check_value(f, val, f"{where}.{f.name}", src, error)


def read_toml(path: Path, error: type = ParamError, what: str = "parameter file") -> dict:
    """The parsed TOML of ``path``; a missing or malformed file is one ``error`` line."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{what} {path} not found") from None
    except IsADirectoryError:
        raise error(f"{what} {path} is a directory, not a file") from None
    except OSError as exc:      # unreadable, a socket, a path under a file...
        raise error(f"{what} {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a TOML text file (binary data)") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def describe(cls: type, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(key, allowed, unit, meaning) of every field of ``cls``, nested tables included."""
    rows = []
    for f in dataclasses.fields(cls):
        sub = _nested(f)
        if sub is not None:
            rows += describe(sub, f"{prefix}{f.name}.")
        elif f.metadata:
            md = f.metadata
            rows.append((prefix + f.name, range_text(md), md.get("unit", ""), md.get("doc", "")))
    return rows
