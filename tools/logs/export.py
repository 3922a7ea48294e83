"""``trike analyze --export FILE``: every decoded signal of every accepted frame, with its time.

- ``.csv``: one row per signal value, in file order (the signals of a frame in DBC
  order): ``time_s,channel,message,signal,value`` -- ``time_s`` the frame's absolute time
  with 9 decimals (exact: the log's nanoseconds), ``value`` the physical value as
  cantools decodes it (``repr``: shortest exact float).
- ``.parquet`` (pyarrow): the same columns, ``time``
  as ``timestamp[ns]``, names dictionary-encoded, one row group per chunk.
- ``.mf4`` (needs asammdf, ``pip install trike[mf4]``): one channel group per message,
  its signals as channels with their DBC units, the frame times as the time base.

Written streaming, chunk by chunk, to ``FILE.part.SUFFIX`` and renamed at the end: an error or an
interrupt leaves no partial file behind.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from tools.logs.accumulator import Accumulator, FrameBatch, Timebase

FORMATS = (".csv", ".parquet", ".mf4")


def open_exporter(path: str | os.PathLike, contract) -> "Exporter":
    p = Path(path)
    kind = {".csv": CsvExporter, ".parquet": ParquetExporter, ".mf4": Mf4Exporter}.get(p.suffix.lower())
    if kind is None:
        raise ValueError(f"--export {p}: unknown format {p.suffix!r}; use one of {', '.join(FORMATS)}")
    if not p.parent.is_dir():
        raise FileNotFoundError(f"--export {p}: no such directory {p.parent}")
    return kind(p, contract)


class Exporter(Accumulator):
    """Writes ``FILE.part.SUFFIX`` while fed; :meth:`close` renames it, :meth:`abort` removes it."""

    def __init__(self, path: Path, contract) -> None:
        self.path = path
        self.tmp = path.with_name(path.stem + ".part" + path.suffix)   # asammdf insists on the suffix
        self.contract = contract
        self.rows = 0

    def _values(self, batch: FrameBatch):
        """Per message with accepted frames: (name, rows, {signal: values}) in DBC order."""
        for name, md in batch.decoder.messages.items():
            r = batch.accepted.get(name)
            if r is None or r.size == 0 or not (md.signals or md.per_frame):
                continue
            yield name, r, md.decode_data(batch.frames.data[r])

    def report(self, time: Timebase) -> dict:
        return {}

    def summary(self) -> dict:
        return {"path": str(self.path), "rows": self.rows}

    def close(self) -> None:
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        self.tmp.unlink(missing_ok=True)


def _long_table(batch: FrameBatch, values) -> tuple[np.ndarray, list, np.ndarray, np.ndarray]:
    """Rows (frame index, label index, value) of a chunk in file order; labels are
    ``(message, signal)``."""
    rows, labels, lab, vals = [], [], [], []
    for name, r, sig in values:
        for k, (s, v) in enumerate(sig.items()):
            labels.append((name, s))
            rows.append(r * 1024 + k)     # frame order, then the DBC order of its signals
            lab.append(np.full(r.size, len(labels) - 1, np.int32))
            vals.append(v)
    if not rows:
        return np.zeros(0, np.int64), [], np.zeros(0, np.int32), np.zeros(0)
    key = np.concatenate(rows)
    order = np.argsort(key, kind="stable")
    return key[order] // 1024, labels, np.concatenate(lab)[order], np.concatenate(
        [np.asarray(v, np.float64) if v.dtype.kind == "f" else v.astype(object) for v in vals])[order]


class CsvExporter(Exporter):
    def __init__(self, path: Path, contract) -> None:
        super().__init__(path, contract)
        self.f = open(self.tmp, "w", encoding="utf-8", newline="\n")
        self.f.write("time_s,channel,message,signal,value\n")

    def feed(self, batch: FrameBatch) -> None:
        frame, labels, lab, vals = _long_table(batch, self._values(batch))
        if not frame.size:
            return
        fa = batch.frames
        chans = fa.channels or [""]
        ts = fa.ts_ns[frame]
        sec, ns = np.divmod(ts, 1_000_000_000)
        names = [f"{m},{s}" for m, s in labels]
        ch = fa.channel[frame]
        self.f.write("".join(f"{a}.{b:09d},{chans[c]},{names[k]},{v!r}\n"
                             for a, b, c, k, v in zip(sec.tolist(), ns.tolist(), ch.tolist(), lab.tolist(),
                                                      vals.tolist())))
        self.rows += int(frame.size)

    def close(self) -> None:
        self.f.close()
        super().close()

    def abort(self) -> None:
        self.f.close()
        super().abort()


class ParquetExporter(Exporter):
    def __init__(self, path: Path, contract) -> None:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise ValueError("--export .parquet needs pyarrow: pip install pyarrow") from None
        super().__init__(path, contract)
        self.pa = pa
        self.schema = pa.schema([("time", pa.timestamp("ns")), ("channel", pa.dictionary(pa.int32(), pa.string())),
                                 ("message", pa.dictionary(pa.int32(), pa.string())),
                                 ("signal", pa.dictionary(pa.int32(), pa.string())), ("value", pa.float64())])
        self.writer = pq.ParquetWriter(str(self.tmp), self.schema)

    def feed(self, batch: FrameBatch) -> None:
        pa = self.pa
        frame, labels, lab, vals = _long_table(batch, self._values(batch))
        if not frame.size:
            return
        fa = batch.frames
        chans = pa.array(fa.channels or [""], pa.string())
        msgs = pa.array([m for m, _ in labels], pa.string())
        sigs = pa.array([s for _, s in labels], pa.string())
        table = pa.table([pa.array(fa.ts_ns[frame], pa.timestamp("ns")),
                          pa.DictionaryArray.from_arrays(pa.array(fa.channel[frame].astype(np.int32)), chans),
                          pa.DictionaryArray.from_arrays(pa.array(lab), msgs),
                          pa.DictionaryArray.from_arrays(pa.array(lab), sigs),
                          pa.array(np.asarray(vals, np.float64))], schema=self.schema)
        self.writer.write_table(table)
        self.rows += int(frame.size)

    def close(self) -> None:
        self.writer.close()
        super().close()

    def abort(self) -> None:
        self.writer.close()
        super().abort()


class Mf4Exporter(Exporter):
    def __init__(self, path: Path, contract) -> None:
        from dbc.mf4_support import mf4_module
        mf4_module()       # ValueError naming the extra when asammdf is missing
        from asammdf import MDF
        super().__init__(path, contract)
        self.mdf = MDF(version="4.10")
        self.groups: dict[str, int] = {}      # message -> channel group index

    def feed(self, batch: FrameBatch) -> None:
        from asammdf import Signal
        fa = batch.frames
        for name, r, sig in self._values(batch):
            t = fa.ts_ns[r] / 1e9
            if name not in self.groups:
                m = self.contract[name].cantools_message
                units = {s.name: s.unit or "" for s in m.signals}
                sigs = [Signal(np.asarray(v), t, name=f"{name}.{s}", unit=units.get(s, "")) for s, v in sig.items()]
                self.groups[name] = self.mdf.append(sigs, acq_name=name, common_timebase=True)
            else:
                self.mdf.extend(self.groups[name], [(t, None)] + [(np.asarray(v), None) for v in sig.values()])
            self.rows += r.size * len(sig)

    def close(self) -> None:
        self.mdf.save(str(self.tmp), overwrite=True)
        self.mdf.close()
        super().close()

    def abort(self) -> None:
        self.mdf.close()
        super().abort()
