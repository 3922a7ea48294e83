"""The contract: the per-message facts of the DBC every node and tool needs, read from the
DBC by cantools and nowhere else.

Two ways to one :class:`Contract`: :func:`load_contract` / :func:`load_foreign_contract` hold
cantools' database itself (the codec's path: it packs and unpacks through cantools'
conversions); :func:`compiled_contract` holds its compiled form (:mod:`dbc.compiled`), the same
parse persisted on disk by the DBC's content hash, so a log analysis starts without importing
cantools or python-can once a DBC has been seen.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

from . import DBC_PATH
from .e2e import COUNTER_MODULO

if TYPE_CHECKING:
    from cantools.database.can import Database, Message

E2E_SIGNALS = ("CRC", "Counter")
RCU_NODE = "RCU"
BENCH_NODE = "PLANT"     # the simulation bench: its Sync tick and the plant's truth, never a sensor
PLANT_NODES = (BENCH_NODE, "SAS", "IMU", "WSS", "BRAKE")   # the nodes a plant process hosts


@dataclass(frozen=True)
class MessageSpec:
    """What a node needs to know about one DBC message."""

    name: str
    frame_id: int
    length: int
    cycle_time: float | None              # s, from GenMsgCycleTime (None only in a foreign DBC)
    senders: tuple[str, ...]
    receivers: tuple[str, ...]            # the nodes that receive any of its signals
    data_ids: tuple[int, ...] | None       # E2E Profile 2 Data ID list, None if unprotected
    ranges: tuple[tuple[str, float, float], ...]  # (signal, min, max) checked on decode
    cantools_message: Message = field(repr=False, compare=False)

    @property
    def protected(self) -> bool:
        return self.data_ids is not None


class Contract:
    """The loaded DBC with the per-message facts every node and tool needs: the only
    reader of the DBC (names, IDs, lengths, cycle times, E2E Data IDs, ranges, who sends
    and who receives each message).

    ``require_cycle_times`` (trike's convention) makes a message without a positive
    ``GenMsgCycleTime`` an error; a foreign DBC read for analysis passes False and gets
    ``cycle_time = None`` there. A malformed ``E2EDataIDList`` is an error either way.
    """

    def __init__(self, db: "Database", path: Path | None = None, *, require_cycle_times: bool = True) -> None:
        self.db = db
        self.path = path
        self.require_cycle_times = require_cycle_times
        self.by_name: dict[str, MessageSpec] = {}
        self.by_id: dict[int, MessageSpec] = {}
        for m in db.messages:
            spec = _spec_from_message(m, require_cycle_times)
            self.by_name[m.name] = spec
            self.by_id[m.frame_id] = spec

    def consumed_by(self, *nodes: str) -> tuple[str, ...]:
        """Messages (in DBC order) that any of ``nodes`` receives and none of them sends:
        what a process hosting those nodes takes from the bus."""
        want = set(nodes)
        return tuple(s.name for s in self.by_name.values()
                     if want & set(s.receivers) and not want & set(s.senders))

    def sent_by(self, *nodes: str) -> tuple[str, ...]:
        """Messages (in DBC order) sent by any of ``nodes``."""
        want = set(nodes)
        return tuple(s.name for s in self.by_name.values() if want & set(s.senders))

    def with_cantools(self) -> "Contract":
        """This contract over cantools' own database (itself when it already is one): for
        code that hands the messages to cantools (SecOC's authenticator)."""
        real = getattr(self.db, "cantools", None)     # a compiled database (dbc.compiled)
        if real is None:
            return self
        return Contract(real(), self.path, require_cycle_times=self.require_cycle_times)

    def __getitem__(self, name: str) -> MessageSpec:
        try:
            return self.by_name[name]
        except KeyError:
            raise KeyError(f"message {name!r} is not in {self.path or 'the DBC'}; "
                           f"known: {sorted(self.by_name)}") from None

    def ids(self, names: Iterable[str]) -> list[int]:
        return [self[n].frame_id for n in names]


def _spec_from_message(m: Message, require_cycle_time: bool = True) -> MessageSpec:
    attrs = m.dbc.attributes if m.dbc is not None else {}
    data_ids = None
    if "E2EDataIDList" in attrs and attrs["E2EDataIDList"].value:
        raw = str(attrs["E2EDataIDList"].value)
        try:
            data_ids = tuple(int(x, 0) for x in raw.split(","))
        except ValueError:
            raise ValueError(f"message {m.name}: E2EDataIDList {raw!r} is not a comma list of integers") from None
        if len(data_ids) != COUNTER_MODULO or not all(0 <= d <= 255 for d in data_ids):
            raise ValueError(f"message {m.name}: E2EDataIDList needs 16 values in 0..255, got {raw!r}")
    if m.cycle_time is None or m.cycle_time <= 0:
        if require_cycle_time:
            raise ValueError(f"message {m.name}: GenMsgCycleTime missing or not positive")
        cycle = None
    else:
        cycle = m.cycle_time / 1000.0
    inf = float("inf")
    ranges = tuple((s.name, -inf if s.minimum is None else float(s.minimum),
                    inf if s.maximum is None else float(s.maximum))
                   for s in m.signals if s.name not in E2E_SIGNALS)
    receivers = tuple(dict.fromkeys(r for s in m.signals for r in s.receivers))
    return MessageSpec(m.name, m.frame_id, m.length, cycle, tuple(m.senders), receivers, data_ids, ranges, m)


def _parse(path: Path, foreign: bool = False) -> tuple["Database", bool]:
    """cantools' parse of ``path`` and whether it was strict. A foreign DBC that fails the
    strict load is loaded with ``strict=False`` (overlapping signals still decode); ValueError
    with cantools' reason when neither loads."""
    import cantools
    if not foreign:
        return cantools.database.load_file(str(path)), True
    try:
        return cantools.database.load_file(str(path)), True
    except Exception:   # noqa: BLE001 -- cantools raises many kinds; retry leniently
        try:
            return cantools.database.load_file(str(path), strict=False), False
        except Exception as exc:  # noqa: BLE001
            raise ValueError(f"{path}: cantools cannot load this database: {type(exc).__name__}: {exc}") from None


def load_contract(path: str | Path | None = None) -> Contract:
    """Load ``trike.dbc`` (or another DBC with the same conventions)."""
    p = Path(path) if path is not None else DBC_PATH
    return Contract(_parse(p)[0], p)


@functools.cache
def default_contract() -> Contract:
    """``trike.dbc``, loaded once per process (for module-level message lists)."""
    return load_contract()


def load_foreign_contract(path: str | Path) -> Contract:
    """Any DBC, for analysis: cantools' strict load, else its ``strict=False`` load (a
    DBC with overlapping signals still decodes), cycle times optional. ValueError with
    cantools' reason when neither loads."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no such DBC: {p}")
    return Contract(_parse(p, foreign=True)[0], p, require_cycle_times=False)


def compiled_contract(path: str | Path | None = None) -> Contract:
    """The contract of ``trike.dbc`` (``path`` None, trike's conventions) or of any DBC (as
    :func:`load_foreign_contract`) from its compiled form: cantools parses the DBC only the
    first time its content is seen (:func:`dbc.compiled.load`)."""
    from .compiled import load
    if path is None:
        return Contract(load(DBC_PATH, _parse), DBC_PATH)
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no such DBC: {p}")
    return Contract(load(p, functools.partial(_parse, foreign=True)), p, require_cycle_times=False)
