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
