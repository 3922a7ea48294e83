"""dbc.virtual_bus: python-can's virtual bus with a cheaper copy, same deliveries."""
import can

from dbc.bus import open_bus
from dbc.virtual_bus import VirtualNode, frame_copy


def test_frame_copy_equals_deepcopy_and_shares_nothing_mutable():
    import copy

    m = can.Message(arbitration_id=0x123, data=bytearray(b"\x01\x02\x03"), is_extended_id=False, timestamp=2.5,
                    channel="x", is_rx=False)
    c, d = frame_copy(m), copy.deepcopy(m)
    assert c.equals(d, timestamp_delta=0) and c.is_rx == d.is_rx and c.channel == d.channel
    assert c.data is not m.data and isinstance(c.data, bytearray)
    m.data[0] = 0xFF
    assert c.data[0] == 1


def test_delivers_like_python_can_virtual_to_plain_virtual_buses():
    ch = "test-virtual-node"
    a = open_bus("virtual", ch, preserve_timestamps=True)
    plain = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    other = open_bus("virtual", ch)
    try:
        assert isinstance(a, VirtualNode)
        sent = can.Message(arbitration_id=0x10, data=bytearray(b"\xAA" * 8), is_extended_id=False, timestamp=7.0)
        a.send(sent)
        assert a.recv(timeout=0) is None                   # not its own
        r1, r2 = plain.recv(timeout=0.1), other.recv(timeout=0.1)
        for r in (r1, r2):
            assert r.arbitration_id == 0x10 and bytes(r.data) == b"\xAA" * 8 and r.timestamp == 7.0 and r.is_rx
            assert r.channel == ch
        assert r1 is not r2 and r1.data is not r2.data and r1.data is not sent.data
        plain.send(can.Message(arbitration_id=0x20, data=b"\x01", is_extended_id=False))
        assert a.recv(timeout=0.1).arbitration_id == 0x20   # and it hears plain python-can nodes
    finally:
        for b in (a, plain, other):
            b.shutdown()
