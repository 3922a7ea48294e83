"""The receive queue of a socketcan node is enlarged so a starved recorder loses no frame."""
import os
import socket

from dbc.bus import SOCKETCAN_RECEIVE_BUFFER, _enlarge_receive_buffer


def test_receive_buffer_is_enlarged_or_capped_at_the_system_limit():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        before = s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        _enlarge_receive_buffer(s)
        after = s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    assert after > before
    if os.geteuid() == 0:      # SO_RCVBUFFORCE: the kernel doubles the value it is given
        assert after >= SOCKETCAN_RECEIVE_BUFFER


def test_a_kernel_without_socketcan_is_one_line_with_what_to_do(monkeypatch):
    """`trike controller -i socketcan` in a container without CAN: python-can's OSError
    (errno 97) becomes BusUnavailable, one line that says how to run it anyway."""
    import errno

    import can
    import pytest

    from dbc.bus import BusUnavailable, open_bus

    def no_can(**cfg):
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
    monkeypatch.setattr(can, "Bus", no_can)
    with pytest.raises(BusUnavailable) as e:
        open_bus("socketcan", "vcan0")
    text = str(e.value)
    assert "\n" not in text and "vcan0" in text and "Errno 97" in text
    assert "trike vcan-vm" in text and "udp_multicast" in text
