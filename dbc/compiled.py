"""The compiled form of a contract: cantools' parse of a DBC, persisted, so that a log
analysis starts without importing cantools (and python-can, which cantools imports).

:func:`snapshot` takes from cantools' ``Database`` the facts the contract, the batch decoder,
the E2E checks and the log views read -- per message its name, ID, ID and frame format,
length, cycle time, senders and attributes; per signal its name, start bit, length, byte
order, sign, IEEE float, scale, offset, minimum, maximum, unit, choices, receivers and
multiplexing; the database's attributes -- as plain JSON. Nothing here reads the DBC: the
values are cantools' (never written by hand), and :class:`CompiledDatabase` /
:class:`CompiledMessage` / :class:`CompiledSignal` give them back under cantools' own attribute
names. Anything else (``Message.decode``, a signal's conversion, ...) is cantools' own: the
first such access parses the DBC with cantools and answers from there.

:func:`load` keys the file by the DBC's content hash and this module's version (its source
and cantools' version), under ``$XDG_CACHE_HOME/trike/contracts`` (:func:`cache_dir`),
written atomically; an unreadable or corrupt entry is ignored and rebuilt, an unwritable
cache directory only costs the parse.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

try:        # CPython's own SHA-256 (3.11: _sha256, 3.12+: _sha2): the same digest as hashlib's without
    from _sha256 import sha256 as _sha256    # loading OpenSSL (~3-8 ms of every analysis's start-up)
except ImportError:
    try:
        from _sha2 import sha256 as _sha256
    except ImportError:
        from hashlib import sha256 as _sha256

SCHEMA = 1
_SIGNAL_FIELDS = ("name", "start", "length", "byte_order", "is_signed", "is_float", "scale", "offset",
                  "minimum", "maximum", "unit", "comment", "receivers", "is_multiplexer", "multiplexer_ids",
                  "multiplexer_signal")
_MESSAGE_FIELDS = ("name", "frame_id", "is_extended_frame", "is_fd", "length", "cycle_time", "senders", "comment")

Parse = Callable[[Path], "tuple[Any, bool]"]     # path -> (cantools Database, parsed strictly)


def _plain(v):
    """A JSON value of a cantools attribute (tuples and lists as lists)."""
    return list(v) if isinstance(v, (list, tuple)) else v


def _attributes(owner) -> dict | None:
    """``owner.dbc.attributes`` as {name: value} (None when cantools has no ``dbc`` there)."""
    if owner.dbc is None:
        return None
    return {k: a.value for k, a in owner.dbc.attributes.items() if isinstance(a.value, (int, float, str))}


def snapshot(db, strict: bool = True) -> dict:
    """The compiled form of cantools database ``db`` (JSON-ready)."""
    messages = []
    for m in db.messages:
        sigs = []
        for s in m.signals:
            d = {f: _plain(getattr(s, f)) for f in _SIGNAL_FIELDS}
            d["choices"] = None if s.choices is None else [[int(k), str(v)] for k, v in s.choices.items()]
            sigs.append(d)
        d = {f: _plain(getattr(m, f)) for f in _MESSAGE_FIELDS}
        d["attributes"] = _attributes(m)
        d["signals"] = sigs
        messages.append(d)
    return {"schema": SCHEMA, "strict": strict, "attributes": _attributes(db), "messages": messages}


class _Attribute:
    __slots__ = ("name", "value")

    def __init__(self, name: str, value) -> None:
        self.name, self.value = name, value


class _DbcSpecifics:
    """cantools' ``.dbc`` of a database or message: its ``attributes`` {name: attribute}."""

    def __init__(self, attributes: dict) -> None:
        self.attributes = {k: _Attribute(k, v) for k, v in attributes.items()}


def _dbc(attributes: dict | None) -> _DbcSpecifics | None:
    return None if attributes is None else _DbcSpecifics(attributes)


class CompiledSignal:
    """A cantools ``Signal`` from the compiled form; other attributes from cantools."""

    def __init__(self, d: dict, message: "CompiledMessage") -> None:
        self._message = message
        for f in _SIGNAL_FIELDS:
            setattr(self, f, d[f])
        self.receivers = list(d["receivers"])
        self.choices = None if d["choices"] is None else {k: v for k, v in d["choices"]}

    def __getattr__(self, name: str):        # only for what the compiled form does not hold
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._message.cantools().get_signal_by_name(self.name), name)


class CompiledMessage:
    """A cantools ``Message`` from the compiled form; other attributes from cantools."""

    def __init__(self, d: dict, db: "CompiledDatabase") -> None:
        self._db = db
        for f in _MESSAGE_FIELDS:
            setattr(self, f, d[f])
        self.senders = list(d["senders"])
        self.dbc = _dbc(d["attributes"])
        self.signals = [CompiledSignal(s, self) for s in d["signals"]]

    def cantools(self):
        """cantools' own ``Message`` (parses the DBC the first time)."""
        return self._db.cantools().get_message_by_name(self.name)

    def get_signal_by_name(self, name: str) -> CompiledSignal:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(name)

    def __getattr__(self, name: str):        # decode, encode, ...: cantools' own
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.cantools(), name)


class CompiledDatabase:
    """A cantools ``Database`` from the compiled form (``messages``, ``dbc.attributes``,
    lookups by name and ID); :meth:`cantools` is the database itself, parsed on first use."""

    def __init__(self, snap: dict, path: Path, parse: Parse, real=None) -> None:
        self.path = path
        self.strict = bool(snap["strict"])
        self.dbc = _dbc(snap["attributes"])
        self.messages = [CompiledMessage(d, self) for d in snap["messages"]]
        self._parse = parse
        self._real = real

    def cantools(self):
        if self._real is None:
            self._real = self._parse(self.path)[0]
        return self._real

    def get_message_by_name(self, name: str) -> CompiledMessage:
        for m in self.messages:
            if m.name == name:
                return m
        raise KeyError(name)

    def get_message_by_frame_id(self, frame_id: int) -> CompiledMessage:
        for m in self.messages:
            if m.frame_id == frame_id:
                return m
        raise KeyError(frame_id)

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.cantools(), name)


def cache_dir() -> Path:
    """``$TRIKE_CACHE_DIR`` (the test suite's), else ``$XDG_CACHE_HOME/trike/contracts``,
    else ``~/.cache/trike/contracts``."""
    if os.environ.get("TRIKE_CACHE_DIR"):
        return Path(os.environ["TRIKE_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "trike" / "contracts"


def _cantools_version() -> str:
    """cantools' installed version, from the name of its ``.dist-info`` next to the package,
    without importing cantools (or ``importlib.metadata``, ~30 ms)."""
    from importlib.util import find_spec
    spec = find_spec("cantools")
    if spec is None or spec.origin is None:
        return "absent"
    site = Path(spec.origin).parent.parent
    return ",".join(sorted(p.name for p in site.glob("cantools-*.dist-info"))) or str(site)


def cache_key(dbc_bytes: bytes) -> str:
    """SHA-256 over the DBC's content and the code that compiles it (this module, cantools)."""
    h = _sha256(dbc_bytes)
    h.update(Path(__file__).read_bytes())
    h.update(_cantools_version().encode())
    return h.hexdigest()


def _read(path: Path) -> dict | None:
    try:
        snap = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return snap if isinstance(snap, dict) and snap.get("schema") == SCHEMA else None


def _write(path: Path, snap: dict) -> None:
    """Atomically (temporary file + rename); a cache that cannot be written is skipped."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        import tempfile
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".part")
        with os.fdopen(fd, "w") as f:
            json.dump(snap, f, separators=(",", ":"))
        os.replace(tmp, path)
    except OSError:
        try:
            os.unlink(tmp)
        except (OSError, UnboundLocalError):
            pass


def load(path: Path, parse: Parse) -> CompiledDatabase:
    """The compiled database of the DBC at ``path``: from the cache, else from ``parse``
    (cantools) and then cached. Errors of ``parse`` (a broken DBC) propagate, never cached."""
    entry = cache_dir() / f"{cache_key(path.read_bytes())}.json"
    snap = _read(entry)
    if snap is not None:
        try:
            return CompiledDatabase(snap, path, parse)
        except (KeyError, TypeError, ValueError):   # corrupt: rebuild below
            pass
    db, strict = parse(path)
    snap = json.loads(json.dumps(snapshot(db, strict)))    # exactly what a later run reads back
    _write(entry, snap)
    return CompiledDatabase(snap, path, parse, real=db)
