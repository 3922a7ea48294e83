"""Opening a python-can ``Bus`` for a node.

One function, :func:`open_bus`, so every node and tool opens its bus the same way:
explicit ``--interface/--channel`` options win; without them python-can's own
configuration applies (``CAN_INTERFACE``/``CAN_CHANNEL`` environment variables,
``~/can.conf``, ``~/.canrc``); without that, the embedded default ``virtual``/``trike``.
"""
from __future__ import annotations

import argparse
from typing import Any, Iterable

import can

DEFAULT_INTERFACE = "virtual"
DEFAULT_CHANNEL = "trike"



def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """``--interface`` / ``--channel`` / ``--bitrate`` as every subcommand spells them."""
    g = parser.add_argument_group("bus")
    g.add_argument("--interface", "-i", default=None,
                   help="python-can interface (virtual, socketcan, ...); default: python-can config, else virtual")
    g.add_argument("--channel", "-c", default=None,
                   help="channel (e.g. vcan0); default: python-can config, else 'trike'")
    g.add_argument("--bitrate", type=int, default=None, help="bit rate in bit/s where the interface needs one")


def resolve_bus_config(interface: str | None, channel: str | None) -> dict[str, Any]:
    """Explicit options, else python-can's configuration, else virtual/trike."""
    if interface is not None:
        return {"interface": interface, "channel": channel if channel is not None else DEFAULT_CHANNEL}
    try:
        cfg = dict(can.util.load_config(config={"channel": channel} if channel else None))
    except (can.CanInterfaceNotImplementedError, can.CanError, ValueError, KeyError):
        cfg = {}
    if not cfg.get("interface"):
        cfg["interface"] = DEFAULT_INTERFACE
    if cfg.get("channel") is None:
        cfg["channel"] = channel if channel is not None else DEFAULT_CHANNEL
    return cfg


def open_bus(interface: str | None = None, channel: str | None = None,
             consumed_ids: Iterable[int] | None = None, bitrate: int | None = None,
             **kwargs: Any) -> can.BusABC:
    """Open a bus for a node that consumes ``consumed_ids`` (None = everything).

    On ``socketcan`` the IDs become kernel receive filters and error frames are
    received (a node must see bus errors); other interfaces get no filter (see below). ``kwargs`` go to ``can.Bus`` (e.g.
    ``preserve_timestamps=True`` for the virtual bus in simulated time).
    """
    cfg = resolve_bus_config(interface, channel)
    cfg.update(kwargs)
    if bitrate is not None:
        cfg["bitrate"] = bitrate
    filters = None
    if consumed_ids is not None:
        filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in consumed_ids]
    if cfg["interface"] == "socketcan":
        cfg.setdefault("receive_own_messages", False)
        cfg.setdefault("ignore_rx_error_frames", False)  # python-can then sets CAN_RAW_ERR_FILTER
        bus = can.Bus(**cfg)
        if filters is not None:
            bus.set_filters(filters)  # kernel filters: CAN_RAW_FILTER
        return bus
    # No software filters elsewhere: python-can's BusABC.recv(timeout=0) returns None at
    # the first frame a software filter rejects, even with wanted frames still queued,
    # which silently starves a node that drains without blocking. The node's
    # FrameDecoder classifies unwanted frames (NOT_CONSUMED / UNKNOWN_ID) instead.
    return can.Bus(**cfg)
