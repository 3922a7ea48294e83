"""dbc.lockstep_bus: a real can.BusABC that hands every other node the same frame."""
import can
import pytest

from dbc.lockstep_bus import LockstepBus, LockstepChannel


def _msg(i, t=0.5):
    return can.Message(arbitration_id=i, data=bytes([i]), is_extended_id=False, timestamp=t)


def test_every_other_bus_gets_the_same_frame_in_send_order():
    wire = LockstepChannel("t")
    a, b, c = LockstepBus(wire), LockstepBus(wire), LockstepBus(wire)
    assert isinstance(a, can.BusABC)
    m1, m2 = _msg(1), _msg(2)
    a.send(m1)
    b.send(m2)
    assert a.recv(timeout=0) is m2 and a.recv(0) is None          # not its own frame
    assert b.recv() is m1 and b.recv() is None
    assert c.recv() is m1 and c.recv() is m2 and c.recv(timeout=1.0) is None   # no blocking
    assert m1.timestamp == 0.5                                    # timestamps kept


def test_filters_and_own_messages_and_shutdown():
    wire = LockstepChannel()
    a = LockstepBus(wire, receive_own_messages=True)
    b = LockstepBus(wire, can_filters=[{"can_id": 0x10, "can_mask": 0x7FF}])
    a.send(_msg(0x10))
    a.send(_msg(0x11))
    assert [m.arbitration_id for m in iter(lambda: b.recv(0), None)] == [0x10]
    assert [m.arbitration_id for m in iter(lambda: a.recv(0), None)] == [0x10, 0x11]
    b.shutdown()
    a.send(_msg(0x10))                  # b is off the wire
    with pytest.raises(can.CanOperationError):
        b.recv(0)
    assert wire.buses == [a]
