"""Streaming ``candump -L`` writer, also a python-can ``Listener`` (so it imports python-can,
which reading a candump log does not need: :mod:`tools.logs.candump` stays free of it)."""
from __future__ import annotations

import os
from pathlib import Path

import can

from tools.logs.candump import _open_text_out, format_candump_line


class CandumpWriter(can.Listener):
    """Streaming ``candump -L`` writer; also a python-can ``Listener`` for a ``Notifier``.

    >>> with CandumpWriter("run.log") as w:        # doctest: +SKIP
    ...     w(msg)                                  # or w.write(msg)
    """

    def __init__(self, path: str | os.PathLike, channel: str = "vcan0", append: bool = False,
                 flush_every: int = 1000) -> None:
        self.path = Path(path)
        self.channel = channel
        self._f = _open_text_out(path, append)
        self._buf: list[str] = []
        self._flush_every = flush_every
        self.count = 0

    def write(self, msg: can.Message) -> None:
        self._buf.append(format_candump_line(msg, self.channel))
        self.count += 1
        if len(self._buf) >= self._flush_every:
            self.flush()

    on_message_received = write

    def flush(self) -> None:
        if self._buf and self._f is not None:
            self._f.write("".join(self._buf))
            self._buf.clear()
            self._f.flush()

    def stop(self) -> None:
        if self._f is not None:
            self.flush()
            self._f.close()
            self._f = None

    close = stop

    def __enter__(self) -> "CandumpWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

