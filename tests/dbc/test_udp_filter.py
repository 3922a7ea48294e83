"""The kernel receive filter of udp_multicast nodes (dbc.udp_filter): what a node does
not consume never reaches it, what the kernel cannot read still does."""
from __future__ import annotations

import socket
import time

import can
import pytest

pytest.importorskip("msgpack", reason="udp_multicast needs msgpack (a dependency in pyproject.toml)")

from dbc import udp_filter  # noqa: E402
from dbc.bus import UDP_MULTICAST_GROUP, free_udp_port, open_bus  # noqa: E402
from dbc.codec import load_contract  # noqa: E402

C = load_contract()


def _pair(consumed):
    port = free_udp_port()
    tx = open_bus("udp_multicast", None, port=port, hop_limit=0)
    rx = open_bus("udp_multicast", None, port=port, hop_limit=0, consumed_ids=consumed)
    return port, tx, rx


def _drain(bus, settle=0.1):
    time.sleep(settle)
    out = []
    while (m := bus.recv(timeout=0)) is not None:
        out.append(m)
    return out


def test_layout_of_the_installed_python_can_is_the_filters():
    assert udp_filter.layout_holds()


def test_the_truth_channel_is_not_delivered_to_the_rcu_and_the_kernel_drops_it():
    from firmware_py.input_validation import CONSUMED
    from dbc.secoc import SYNC

    port, tx, rx = _pair(C.ids(list(CONSUMED) + [SYNC]))
    try:
        assert rx.kernel_filter.startswith("applied (6 IDs")
        names = ("SecOcSync", "Steering", "Imu", "PlantTruthA", "PlantTruthB", "PlantTruthC", "BrakeCmd",
                 "RcuStatus", "WheelSpeeds", "BrakeStatus", "Sync")
        for n in names:
            tx.send(can.Message(arbitration_id=C[n].frame_id, data=bytes(8), is_extended_id=False))
        got = [C.by_id[m.arbitration_id].name for m in _drain(rx)]
        assert got == ["SecOcSync", "Steering", "Imu", "WheelSpeeds", "BrakeStatus", "Sync"]
        assert rx.filtered_here == 0     # the others never left the kernel
    finally:
        tx.shutdown()
        rx.shutdown()


def test_ids_of_every_width_the_program_reads():
    """fixint (< 128), uint8 and uint16 IDs, masks; an ID is let through exactly when a filter matches."""
    ids = [0x00, 0x0F, 0x7F, 0x80, 0xA0, 0xFF, 0x100, 0x7F0, 0x7FF]
    port = free_udp_port()
    tx = open_bus("udp_multicast", None, port=port, hop_limit=0)
    from dbc.bus import UdpMulticastNode

    rx = UdpMulticastNode(port=port, hop_limit=0,
                          can_filters=[{"can_id": 0x0F, "can_mask": 0x7FF}, {"can_id": 0xA0, "can_mask": 0x7FF},
                                       {"can_id": 0x7F0, "can_mask": 0x7F0}])   # 0x7F0..0x7FF
    try:
        for i in ids:
            tx.send(can.Message(arbitration_id=i, data=b"\x01", is_extended_id=False))
        got = [m.arbitration_id for m in _drain(rx)]
        assert got == [0x0F, 0xA0, 0x7F0, 0x7FF] and rx.filtered_here == 0
    finally:
        tx.shutdown()
        rx.shutdown()


def test_what_the_kernel_cannot_read_reaches_the_node_and_is_judged_there():
    port, tx, rx = _pair(C.ids(["Imu"]))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        # an extended ID beyond 11 bits: the program lets it through, the node's filters reject it
        tx.send(can.Message(arbitration_id=0x18DAF110, data=b"\x02", is_extended_id=True))
        tx.send(can.Message(arbitration_id=C["Imu"].frame_id, data=bytes(8), is_extended_id=False))
        got = _drain(rx)
        assert [m.arbitration_id for m in got] == [C["Imu"].frame_id] and rx.filtered_here == 1
        # not a python-can datagram at all: not dropped silently by the kernel; the bus says it is bad
        raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        raw.sendto(b"not msgpack", (UDP_MULTICAST_GROUP, port))
        time.sleep(0.1)
        with pytest.raises(can.CanOperationError, match="unpack"):
            rx.recv(timeout=0)
    finally:
        raw.close()
        tx.shutdown()
        rx.shutdown()


def test_a_node_without_filters_receives_everything():
    port, tx, rx = _pair(None)
    try:
        assert rx.kernel_filter.startswith("none")
        for n in ("PlantTruthA", "Imu", "BrakeCmd"):
            tx.send(can.Message(arbitration_id=C[n].frame_id, data=bytes(8), is_extended_id=False))
        assert len(_drain(rx)) == 3
    finally:
        tx.shutdown()
        rx.shutdown()
