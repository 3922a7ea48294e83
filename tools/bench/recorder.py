"""The bench's logger: every frame on a bus, received in a thread."""
from __future__ import annotations

import threading
import time
from array import array
from typing import Callable, Iterator

import can


class Recorder:
    """Every frame on ``bus`` in arrival order (timestamps as the bus gives them).

    With ``sink`` each frame goes to ``sink(frame)`` instead of the list (a long run's
    frames need not all stay in memory); ``count`` and ``seen(frame_id)`` work either way."""

    def __init__(self, bus: can.BusABC, sink: Callable[[can.Message], None] | None = None) -> None:
        self.bus = bus
        self.frames: list[can.Message] = []
        self.sink = sink
        self.count = 0
        self._seen_ids: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)

    def _run(self) -> None:
        recv = self.bus.recv
        put = self.sink if self.sink is not None else self.frames.append
        seen = self._seen_ids
        while not self._stop.is_set():
            m = recv(timeout=0.05)
            if m is not None:
                put(m)
                self.count += 1
                if not m.is_error_frame:
                    seen.add(m.arbitration_id)

    def start(self) -> "Recorder":
        self._thread.start()
        return self

    def wait_for(self, frame_id: int, timeout: float, give_up: Callable[[], bool] | None = None) -> bool:
        """True once a frame with ``frame_id`` has been recorded; False after ``timeout`` s
        or as soon as ``give_up()`` says the sender is gone."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if frame_id in self._seen_ids:
                return True
            if give_up is not None and give_up():
                return False
            time.sleep(0.01)
        return False

    def stop(self, settle: float = 0.2) -> list[can.Message]:
        """Stop after ``settle`` s (frames still in flight) and return the frames."""
        time.sleep(settle)
        self._stop.set()
        self._thread.join(timeout=5)
        return self.frames


class FrameStore:
    """Frames kept compactly (timestamp, ID, flags, data: ~20 bytes a frame, against
    ~0.5 KiB for a ``can.Message``), appended in the recorder's thread at the cost of
    four appends; read back as ``can.Message`` after the run. The recorder then spends
    next to no CPU per frame while the nodes run (on two cores at 1 kHz it would
    compete with them), and its analysis runs once the measurement is over."""

    def __init__(self) -> None:
        self.t = array("d")
        self.ids = array("I")
        self.flags = array("B")     # bit 0 extended ID, bit 1 error frame, bit 2 remote frame; bits 4-7 DLC
        self.data = bytearray()     # 8 bytes a frame (classic CAN; zero-padded)

    def append(self, m: can.Message) -> None:
        self.t.append(m.timestamp)
        self.ids.append(m.arbitration_id)
        self.flags.append(m.is_extended_id | m.is_error_frame << 1 | m.is_remote_frame << 2 | (m.dlc & 0xF) << 4)
        self.data += bytes(m.data[:8]).ljust(8, b"\0")

    def __len__(self) -> int:
        return len(self.t)

    def __iter__(self) -> Iterator[can.Message]:
        d = self.data
        for i, (t, fid, f) in enumerate(zip(self.t, self.ids, self.flags)):
            dlc = f >> 4
            yield can.Message(timestamp=t, arbitration_id=fid, is_extended_id=bool(f & 1), is_error_frame=bool(f & 2),
                              is_remote_frame=bool(f & 4), dlc=dlc, data=d[8 * i:8 * i + min(dlc, 8)],
                              check=False)
