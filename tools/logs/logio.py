"""Reading and writing CAN logs as numpy arrays: ``candump -L`` text fast
(:mod:`tools.logs.candump`), every other python-can format through ``can.LogReader``
into the same :class:`tools.logs.frames.FrameArrays`.

:func:`iter_log_chunks(path)` yields :class:`LogChunk` objects (frames of a bounded piece
of the file plus the lines that could not be parsed), so memory stays bounded for logs
larger than RAM; :func:`read_log(path)` concatenates them for small logs.

``candump -L`` text: ``.log``, ``.candump``, ``.txt``, any of them ``.gz``. Other formats
(``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.mf4`` with the ``mf4`` extra, ``.db``; gzip as
python-can supports it) are read with ``can.LogReader``; their float timestamps are
rounded to the microsecond (a float64 epoch time carries about 0.24 us anyway, and
python-can's BLF writer truncates to the nanosecond below).

Writing: :func:`write_candump` and :class:`CandumpWriter` (``candump -L``, readable by
``canplayer``, python-can and this module), :func:`write_log` (any python-can format).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

from tools.logs.candump import (CANDUMP_SUFFIXES, format_candump_line, is_candump_path,  # noqa: F401
                                iter_candump_chunks, parse_candump_line, write_candump)
from tools.logs.frames import (CAN_ERR_FLAG, FLAG_BRS, FLAG_ERR, FLAG_ESI, FLAG_EXT, FLAG_FD, FLAG_RTR,  # noqa: F401
                               FLAG_TX, FrameArrays, FrameBuilder, LogChunk, ParseIssue)

DEFAULT_CHUNK_BYTES = 4 << 20           # text per chunk for the candump parser (cache-sized: fastest)
DEFAULT_CHUNK_FRAMES = 200_000          # frames per chunk through LogReader

def iter_log_chunks(path: str | os.PathLike, *, chunk_bytes: int = DEFAULT_CHUNK_BYTES,
                    chunk_frames: int = DEFAULT_CHUNK_FRAMES, max_issues: int = 100,
                    fmt: str | None = None) -> Iterator[LogChunk]:
    """Yield the log as bounded :class:`LogChunk` pieces in file order.

    ``fmt`` forces the reader: ``"candump"`` or a python-can suffix like ``".asc"``;
    by default the file name decides (``*.log[.gz]`` etc. = candump text).
    ``max_issues`` bounds how many unparsed lines are kept with their text per chunk
    (all are counted).
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such log: {p}")
    if p.is_dir():
        raise IsADirectoryError(f"log {p} is a directory, not a file")
    if fmt == "candump" or (fmt is None and is_candump_path(p)):
        yield from iter_candump_chunks(p, chunk_bytes=chunk_bytes, max_issues=max_issues)
    else:
        yield from _iter_logreader_chunks(p, chunk_frames, fmt)


def read_log(path: str | os.PathLike, **kwargs) -> tuple[FrameArrays, LogChunk]:
    """Whole log in memory: ``(frames, summary)`` where ``summary.n_unparsed`` /
    ``summary.unparsed`` / ``summary.lines`` cover the whole file. For small logs."""
    parts: list[FrameArrays] = []
    total = LogChunk(FrameArrays.empty())
    for ch in iter_log_chunks(path, **kwargs):
        parts.append(ch.frames)
        total.n_unparsed += ch.n_unparsed
        total.unparsed.extend(ch.unparsed)
        total.lines += ch.lines
    frames = FrameArrays.concat(parts)
    total.frames = frames
    return frames, total


def _iter_logreader_chunks(path: Path, chunk_frames: int, fmt: str | None) -> Iterator[LogChunk]:
    import can
    if (fmt or "".join(path.suffixes[-2:] if path.suffix == ".gz" else path.suffixes[-1:])).lower().startswith(".mf4"):
        from dbc.mf4_support import mf4_module
        mf4_module()     # asammdf, loaded now (see dbc.mf4_support)
    if fmt is not None and fmt != "candump":
        suffix = fmt if fmt.startswith(".") else "." + fmt
        reader_cls = can.io.player.MESSAGE_READERS.get(suffix.lower())
        if reader_cls is None:
            raise ValueError(f"python-can cannot read format {suffix!r}")
        reader = reader_cls(str(path))
    else:
        try:
            reader = can.LogReader(str(path))
        except (ImportError, NotImplementedError) as exc:  # e.g. .mf4 without asammdf
            raise ValueError(f"{path}: this format needs an optional package: {exc}") from None
    builder = FrameBuilder(chunk_frames)
    rec = 0
    try:
        it = iter(reader)
        while True:
            rec += 1
            try:
                msg = next(it)
            except StopIteration:
                break
            except (ValueError, IndexError, KeyError, UnicodeDecodeError) as exc:
                # python-can readers stop at a bad record; count it and stop this file
                builder.issue(ParseIssue(rec, "", f"{type(exc).__name__}: {exc}"))
                break
            builder.add_message(msg, rec)
            if builder.full():
                yield builder.flush()
    finally:
        try:
            reader.stop()
        except Exception:
            pass
    yield builder.flush()


def __getattr__(name: str):
    """``CandumpWriter`` from :mod:`tools.logs.candump_writer`, imported on first use (it
    brings python-can, which reading a log does not need)."""
    if name == "CandumpWriter":
        from tools.logs.candump_writer import CandumpWriter
        return CandumpWriter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
