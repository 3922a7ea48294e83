"""A cheap in-process CAN bus for lock-step simulation (one thread).

python-can's ``virtual`` bus deep-copies every frame for every receiver and passes it
through a thread-safe queue: right for nodes on different threads, but in a closed loop
stepped in one thread that copying was the largest single cost of the CAN path
(``benchmarks/closed_loop.py``). :class:`LockstepBus` is a real ``can.BusABC``: nodes
call the same ``send`` / ``recv`` / filters as on any bus, and every frame still goes
encode -> bus -> decode. What it does not do:

- copy: every receiver gets the *same* ``can.Message`` object the sender built, so a
  receiver must not modify a frame it did not send (none of ours does; the frames are
  new objects each send);
- block: there is no other thread to wait for, so ``recv(timeout)`` returns ``None`` at
  once when nothing is queued, whatever the timeout (use ``virtual`` for threads);
- rewrite timestamps: frames keep the sender's (simulated) timestamp, as ``virtual``
  does with ``preserve_timestamps=True``.

Buses on the same :class:`LockstepChannel` see each other's frames (not their own
unless ``receive_own_messages``), in send order.
"""
from __future__ import annotations

from collections import deque
from typing import Any

import can


class LockstepChannel:
    """The wire: the buses attached to it."""

    def __init__(self, name: str = "lockstep") -> None:
        self.name = name
        self.buses: list["LockstepBus"] = []


class LockstepBus(can.BusABC):
    """One node's port on a :class:`LockstepChannel` (see the module docstring)."""

    def __init__(self, channel: LockstepChannel, can_filters: can.typechecking.CanFilters | None = None,
                 receive_own_messages: bool = False, **kwargs: Any) -> None:
        self.wire = channel
        self.channel_info = f"lockstep channel {channel.name!r}"
        self.receive_own_messages = receive_own_messages
        self._queue: deque[can.Message] = deque()
        channel.buses.append(self)
        super().__init__(channel=channel.name, can_filters=can_filters, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue ``msg`` (the object itself) for every other bus on the channel."""
        self._check_open()
        for bus in self.wire.buses:
            if bus is not self or self.receive_own_messages:
                bus._queue.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The oldest queued frame that passes this bus's filters, else ``None`` at once."""
        self._check_open()
        queue = self._queue
        while queue:
            msg = queue.popleft()
            if self._filters is None or self._matches_filters(msg):
                return msg
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def _check_open(self) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("the lock-step bus is shut down")

    def shutdown(self) -> None:
        if self in self.wire.buses:
            self.wire.buses.remove(self)
        self._queue.clear()
        super().shutdown()
