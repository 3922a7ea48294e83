"""The bench's logger: every frame on a bus, received in a thread."""
from __future__ import annotations

import threading
import time

import can


class Recorder:
    """Every frame on ``bus`` in arrival order (timestamps as the bus gives them)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)

    def _run(self) -> None:
        recv, out = self.bus.recv, self.frames
        while not self._stop.is_set():
            m = recv(timeout=0.05)
            if m is not None:
                out.append(m)

    def start(self) -> "Recorder":
        self._thread.start()
        return self

    def wait_for(self, frame_id: int, timeout: float) -> bool:
        """True once a frame with ``frame_id`` has been recorded (polls, gives up after ``timeout`` s)."""
        end = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < end:
            frames = self.frames
            if any(m.arbitration_id == frame_id and not m.is_error_frame for m in frames[seen:]):
                return True
            seen = len(frames)
            time.sleep(0.01)
        return False

    def stop(self, settle: float = 0.2) -> list[can.Message]:
        """Stop after ``settle`` s (frames still in flight) and return the frames."""
        time.sleep(settle)
        self._stop.set()
        self._thread.join(timeout=5)
        return self.frames
