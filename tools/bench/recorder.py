"""The bench's logger: every frame on a bus, received in a thread."""
from __future__ import annotations

import threading
import time
from typing import Callable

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
