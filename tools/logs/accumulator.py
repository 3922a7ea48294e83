"""The shape of the log analysis: a chunk of frames sorted once (:class:`FrameBatch`), fed
in file order to small accumulators, each with ``feed(batch)`` and ``report(time)``.

To add a view of a log (for example authentication, ``--key``): subclass
:class:`Accumulator`, give it a ``build(contract, options)`` classmethod that returns
None when the contract lacks its messages (or its option is not given: ``options`` holds
the CLI arguments by name, so add the flag in ``tools.logs.analyze.add_arguments``), and
add it to the analyser's list (:data:`tools.logs.analyze.ACCUMULATORS`) or pass it to
``analyze_log(extra=...)``. ``feed(batch)`` sees every chunk in file order (use
``batch.accepted`` / ``batch.signals(...)`` for the frames that passed DLC and CRC);
``report(time)`` returns top-level keys of the JSON report (``time.rel(t_ns)`` for
seconds from the first frame).

What a batch decides once per frame (no state across chunks): which DBC message a frame
is (ID, ID format and frame format, :meth:`dbc.batch.BatchDecoder.message_index`), which
of its frames have the DBC length, and which protected frames have a good E2E CRC. The
*accepted* rows of a message pass both; only accepted rows are decoded for the views.
State across chunks (counters, periods, intervals) lives in the accumulators.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dbc.batch import BatchDecoder, profile2_crc_batch
from tools.logs.frames import FLAG_ERR, FrameArrays, LogChunk

MAX_EVENTS = 50               # events kept with their details per kind (all are counted)


def rounded(x, nd: int = 6):
    """A finite float rounded for the JSON report, else None."""
    if x is None:
        return None
    x = float(x)
    return round(x, nd) if math.isfinite(x) else None


@dataclass(frozen=True)
class Timebase:
    """Times in the report are seconds from the first frame (``t_min``, ns)."""

    t_min: int | None
    t_max: int | None

    def rel(self, t) -> float | None:
        if t is None or self.t_min is None:
            return None
        return round((int(t) - self.t_min) / 1e9, 6)

    @property
    def duration(self) -> float:
        return (self.t_max - self.t_min) / 1e9 if self.t_min is not None else 0.0


@dataclass
class FrameBatch:
    """One chunk of a log, sorted by message (see the module docstring)."""

    chunk: LogChunk
    decoder: BatchDecoder
    key: np.ndarray = field(init=False)                 # message index per frame, -1 none
    err: np.ndarray = field(init=False)                 # error frames
    rows: dict[str, np.ndarray] = field(init=False)     # every frame of each message seen
    dlc_ok: dict[str, np.ndarray] = field(init=False)   # per message, over ``rows``
    crc_bad: dict[str, np.ndarray] = field(init=False)  # rows with the DBC length and a bad CRC
    accepted: dict[str, np.ndarray] = field(init=False)
    _decoded: dict = field(init=False, default_factory=dict)
    _data: dict = field(init=False, default_factory=dict)    # payloads of the accepted rows, gathered once

    def __post_init__(self) -> None:
        fa = self.frames
        self.err = (fa.flags & FLAG_ERR) != 0
        self.key = self.decoder.message_index(fa) if len(fa) else np.zeros(0, np.int16)
        self.rows, self.dlc_ok, self.crc_bad, self.accepted = {}, {}, {}, {}
        if not len(fa):
            return
        order = np.argsort(self.key, kind="stable")
        bounds = np.searchsorted(self.key[order], np.arange(-1, len(self.decoder.order) + 1))
        for k, md in enumerate(self.decoder.order):
            rows = order[bounds[k + 1]:bounds[k + 2]]
            if rows.size == 0:
                continue
            good = fa.dlc[rows] == md.length
            self.rows[md.name], self.dlc_ok[md.name] = rows, good
            acc = rows[good]
            if md.data_ids is not None and acc.size:
                data = fa.data[acc]
                bad = profile2_crc_batch(data, md.data_ids, md.length) != data[:, 0]
                self.crc_bad[md.name] = acc[bad]
                if bad.any():
                    acc, data = acc[~bad], data[~bad]
                self._data[md.name] = data
            self.accepted[md.name] = acc

    @property
    def frames(self) -> FrameArrays:
        return self.chunk.frames

    def accepted_data(self, message: str) -> np.ndarray:
        """Payloads of the accepted frames of ``message`` (uint8 [m, width]), gathered once
        per batch (the CRC check already holds those of a protected message)."""
        d = self._data.get(message)
        if d is None:
            d = self._data[message] = self.frames.data[self.accepted[message]]
        return d

    def signals(self, message: str, names: tuple[str, ...]):
        """``(rows, {signal: values})`` of the accepted frames of ``message``, or
        ``(None, None)`` when the message or a signal is not in the DBC or no frame is here."""
        md = self.decoder.messages.get(message)
        rows = self.accepted.get(message)
        if md is None or rows is None or rows.size == 0:
            return None, None
        have = {s.name for s in md.signals} | set(md.per_frame)
        if not all(n in have for n in names):
            return None, None
        ck = (message, names)
        if ck not in self._decoded:
            self._decoded[ck] = md.decode_data(self.accepted_data(message), set(names))
        return rows, self._decoded[ck]


class Accumulator:
    """One view of a log, built up chunk by chunk."""

    @classmethod
    def build(cls, contract, options: dict) -> "Accumulator | None":
        """The accumulator for ``contract`` (None if its messages are not there)."""
        return cls()

    def feed(self, batch: FrameBatch) -> None:
        raise NotImplementedError

    def report(self, time: Timebase) -> dict:
        """Top-level keys of the report."""
        raise NotImplementedError
