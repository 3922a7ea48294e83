"""python-can's ``virtual`` bus, with a cheaper copy of each frame it delivers.

python-can's :class:`~can.interfaces.virtual.VirtualBus` gives every receiver its own
copy of a sent frame through ``copy.deepcopy``, whose generic machinery (memo dict,
dispatch, the ``bytearray`` reduced and rebuilt) is ~9 us a frame on this machine: in
the RCU's cycle, three sends, the largest part of what python-can costs it.
:class:`VirtualNode` is the same bus on the same channels (it interoperates with plain
``VirtualBus`` instances: frames go into the same queues) whose send makes the copy
that ``Message.__deepcopy__`` makes -- every field, the data in a new ``bytearray`` --
directly (``copy.copy`` + ``bytearray``: ~2 us). The channel field, which deepcopy also
copied, is overwritten with the bus's channel id anyway. Receivers still never share a
mutable object with the sender or with each other.
"""
from __future__ import annotations

import copy
import queue
import time

import can
from can.interfaces.virtual import VirtualBus


def frame_copy(msg: can.Message) -> can.Message:
    """What ``copy.deepcopy(msg)`` returns, but the data copied as a ``bytearray``
    directly and the channel shared (an immutable name, replaced on delivery)."""
    c = copy.copy(msg)
    c.data = bytearray(msg.data)
    return c


class VirtualNode(VirtualBus):
    """:class:`VirtualBus` whose :meth:`send` copies with :func:`frame_copy`."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            c = frame_copy(msg)
            c.timestamp = timestamp
            c.channel = self.channel_id
            c.is_rx = bus_queue is not self.queue
            try:
                bus_queue.put(c, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")
