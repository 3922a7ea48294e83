"""The results store: one Parquet part file per case, named by its key.

``OUT/parts/<case_key>.parquet`` is written the moment the case's result reaches
the client: to a temporary name first, then renamed (``os.replace`` is atomic), so
a kill at any instant leaves either the whole row or none, and a key can never
appear twice. ``--resume`` takes the keys from the file names. The directory is a
Parquet dataset any reader can open (``pyarrow.dataset.dataset(OUT/'parts')``;
parts may lack columns an error row does not have: :func:`read_rows` unifies them).
At the end of a sweep its rows are also written as one file, ``OUT/results.parquet``.

A case is *finished* when its stored row has ``status = "ok"``. An error row (the
case raised) is kept, so the failure can be read, but it is not a finished case: a
resumed sweep runs that case again and its new row replaces the error row in the same
part file (still one row per key).
"""
from __future__ import annotations

import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

# Columns that are text even when a row holds None there (everything else None is a float).
TEXT_COLUMNS = ("case_key", "version", "maneuver", "law", "vehicle", "calibration", "status", "error",
                "traceback", "outcome", "host")


def _type_of(name: str, value) -> pa.DataType:
    if name in TEXT_COLUMNS or isinstance(value, str):
        return pa.string()
    if isinstance(value, bool):
        return pa.bool_()
    if isinstance(value, int) and name != "amplitude_deg":
        return pa.int64()
    return pa.float64()


def row_table(row: dict) -> pa.Table:
    schema = pa.schema([(k, _type_of(k, v)) for k, v in row.items()])
    return pa.Table.from_pylist([row], schema=schema)


def _is_finished(part: Path) -> bool:
    """The part holds an ``ok`` row (only its status column is read). A part that cannot
    be read is not finished either: its case is run again and the part replaced."""
    try:
        status = pq.read_table(part, columns=["status"]).column("status").to_pylist()
    except (OSError, KeyError, pa.ArrowException):
        return False
    return status == ["ok"]


class ResultStore:
    """Parts directory under ``out``. ``keys``: every case with a stored row (error rows
    included); ``finished``: those whose row is ``ok`` (``key in store`` asks this)."""

    def __init__(self, out: Path) -> None:
        self.out = Path(out)
        self.parts = self.out / "parts"
        self.keys: set[str] = set()
        self.finished: set[str] = set()
        if self.parts.is_dir():
            for p in self.parts.glob("*.parquet"):
                self.keys.add(p.stem)
                if _is_finished(p):
                    self.finished.add(p.stem)

    def create(self) -> None:
        self.parts.mkdir(parents=True, exist_ok=True)

    def __contains__(self, key: str) -> bool:
        return key in self.finished

    @property
    def error_keys(self) -> set[str]:
        """Stored cases whose row is an error (run again by a resumed sweep)."""
        return self.keys - self.finished

    def append(self, row: dict) -> bool:
        """Write one row now; False (nothing written) if its case is already finished.
        A row for a case stored as an error replaces that row (atomically)."""
        key = row["case_key"]
        if key in self.finished:
            return False
        tmp = self.parts / f".{key}.{os.getpid()}.tmp"
        pq.write_table(row_table(row), tmp)
        os.replace(tmp, self.parts / f"{key}.parquet")
        self.keys.add(key)
        if row.get("status") == "ok":
            self.finished.add(key)
        return True

    def read_rows(self, keys: set[str] | None = None) -> list[dict]:
        """Stored rows (only ``keys`` if given), columns unified across parts."""
        wanted = sorted(self.keys if keys is None else self.keys & keys)
        return [pq.read_table(self.parts / f"{k}.parquet").to_pylist()[0] for k in wanted]

    def write_results(self, rows: list[dict], name: str = "results.parquet") -> Path:
        """All ``rows`` as one Parquet file (atomically replaced)."""
        path = self.out / name
        tables = [row_table(r) for r in rows]
        table = pa.concat_tables(tables, promote_options="permissive") if tables else pa.table({})
        tmp = path.with_name(f".{name}.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        return path


def clean_temporaries(store: ResultStore) -> None:
    """Temporary files a killed client left behind (never a finished row)."""
    if store.parts.is_dir():
        for p in store.parts.glob(".*.tmp"):
            p.unlink(missing_ok=True)
