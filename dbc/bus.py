"""Opening a python-can ``Bus`` for a node.

One function, :func:`open_bus`, so every node and tool opens its bus the same way,
by one rule (:func:`resolve_bus_config`):

- explicit ``--interface`` / ``--channel`` options win;
- python-can's own configuration (``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_CONFIG``
  environment variables, ``can.conf``, ``~/.canrc``) supplies what the options leave
  open -- but only when it is for the same interface (a configured socketcan channel
  is not a virtual bus's name);
- only when nothing is configured, the embedded default ``virtual`` / ``trike``.

A configured interface that python-can does not know, or a bus that cannot be
opened, is an error (:class:`BusConfigError`, :class:`BusUnavailable`), never a
silent fall-back.

``udp_multicast`` (python-can's CAN between processes over UDP multicast, needs
``msgpack``) is opened as :class:`UdpMulticastNode`: the same python-can interface,
but a node does not receive its own frames back (multicast loopback delivers every
datagram to every member socket on the host, the sender's included), and its
``consumed_ids`` become a kernel filter as on SocketCAN (:mod:`dbc.udp_filter`).
"""
from __future__ import annotations

import argparse
import errno
import itertools
import os
import socket
import time
from dataclasses import dataclass
from typing import Any, Iterable

import can

DEFAULT_INTERFACE = "virtual"
DEFAULT_CHANNEL = "trike"
UDP_MULTICAST_GROUP = "239.74.163.2"   # python-can's IPv4 default group (administratively scoped)
UDP_RECEIVE_BUFFER = 4 * 1024 * 1024   # bytes: a node busy for a while loses no datagram
DEFAULT_CHANNELS = {"virtual": DEFAULT_CHANNEL, "socketcan": "vcan0", "udp_multicast": UDP_MULTICAST_GROUP}


class BusConfigError(ValueError):
    """The bus is misconfigured: an interface python-can does not know, a broken config file."""


class BusUnavailable(RuntimeError):
    """A well-formed bus configuration whose bus cannot be opened here."""


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """``--interface`` / ``--channel`` / ``--bitrate`` as every subcommand spells them."""
    g = parser.add_argument_group("bus")
    g.add_argument("--interface", "-i", default=None,
                   help="python-can interface (virtual, socketcan, udp_multicast, ...); "
                        "default: python-can config, else virtual")
    g.add_argument("--channel", "-c", default=None,
                   help="channel (vcan0; a multicast group on udp_multicast); default: python-can config, "
                        "else 'trike'")
    g.add_argument("--bitrate", type=int, default=None, help="bit rate in bit/s where the interface needs one")


@dataclass(frozen=True)
class BusChoice:
    """The keyword arguments for the bus and where they came from."""

    config: dict[str, Any]
    source: str      # e.g. "options", "python-can configuration", "options + python-can configuration (port)"
    from_config: tuple[str, ...] = ()   # the keys python-can's configuration supplied

    @property
    def interface(self) -> str:
        return str(self.config["interface"])

    @property
    def channel(self) -> str:
        return str(self.config["channel"])

    def describe(self) -> str:
        extra = {k: v for k, v in self.config.items() if k not in ("interface", "channel")}
        more = "".join(f", {k}={v}" for k, v in sorted(extra.items()))
        return f"{self.interface} channel {self.channel}{more} ({self.source})"


def _configured() -> dict[str, Any]:
    """python-can's configuration ({} of it when it names no interface and no setting)."""
    try:
        raw: dict[str, Any] = {}
        for src in (can.rc, can.util.load_environment_config(), can.util.load_file_config()):
            for k, v in src.items():
                raw.setdefault("interface" if k == "bustype" else k, v)
        named = bool(raw.get("interface"))
        # python-can validates the interface name and casts the values
        cfg = dict(can.util.load_config() if named else can.util.load_config(config={"interface": DEFAULT_INTERFACE}))
    except Exception as exc:  # unknown interface, unreadable or binary config file, bad CAN_CONFIG JSON
        raise BusConfigError(f"python-can configuration (CAN_INTERFACE / CAN_CHANNEL / CAN_CONFIG / can.conf / "
                             f"~/.canrc) is unusable: {exc}") from None
    if not named:
        cfg.pop("interface", None)
    return {k: v for k, v in cfg.items() if v is not None}


def resolve_bus_config(interface: str | None, channel: str | None) -> BusChoice:
    """Explicit options, else python-can's configuration for that interface, else virtual/trike."""
    explicit = interface is not None
    try:
        cfg = _configured()
    except BusConfigError:
        if not explicit:
            raise
        cfg = {}  # an explicit interface does not depend on the (broken) configuration
    if explicit and cfg.get("interface") not in (None, interface):
        cfg = {}  # configured for another interface: its channel and settings are not this bus's
    if channel is not None:
        cfg.pop("channel", None)
    supplied = tuple(sorted(k for k in cfg if not (explicit and k == "interface")))
    if explicit:
        cfg["interface"] = interface
        source = "options"
    elif "interface" in cfg:
        source = "python-can configuration"
    else:
        cfg["interface"] = DEFAULT_INTERFACE
        source = "default interface"
    if channel is not None:
        cfg["channel"] = channel
    cfg.setdefault("channel", DEFAULT_CHANNELS.get(cfg["interface"], DEFAULT_CHANNEL))
    if supplied:
        source += " + python-can configuration (" + ", ".join(supplied) + ")" if source != "python-can configuration" \
            else " (" + ", ".join(supplied) + ")"
    return BusChoice(cfg, source, supplied)


def open_bus(interface: str | None = None, channel: str | None = None,
             consumed_ids: Iterable[int] | None = None, bitrate: int | None = None,
             **kwargs: Any) -> can.BusABC:
    """Open a bus for a node that consumes ``consumed_ids`` (None = everything).

    On ``socketcan`` the IDs become kernel receive filters and error frames are
    received (a node must see bus errors); on ``udp_multicast`` a kernel filter too
    (:class:`UdpMulticastNode`); other interfaces get no filter (see below). ``kwargs`` go to ``can.Bus`` (e.g.
    ``preserve_timestamps=True`` for the virtual bus in simulated time). The bus's
    ``trike_bus`` attribute is the :class:`BusChoice` it was opened from.
    """
    choice = resolve_bus_config(interface, channel)
    cfg = dict(choice.config)
    cfg.update(kwargs)
    if bitrate is not None:
        cfg["bitrate"] = bitrate
    filters = None
    if consumed_ids is not None:
        filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in consumed_ids]
    try:
        if cfg["interface"] == "socketcan":
            cfg.setdefault("receive_own_messages", False)
            cfg.setdefault("ignore_rx_error_frames", False)  # python-can then sets CAN_RAW_ERR_FILTER
            bus = can.Bus(**cfg)
            _enlarge_receive_buffer(bus.socket)
            if filters is not None:
                bus.set_filters(filters)  # kernel filters: CAN_RAW_FILTER
        elif cfg["interface"] == "udp_multicast":
            cfg.pop("interface")
            cfg.pop("receive_own_messages", None)   # never received back: see UdpMulticastNode
            cfg.pop("preserve_timestamps", None)    # a virtual-bus option
            bus = UdpMulticastNode(**cfg, can_filters=filters)
        elif cfg["interface"] == "virtual":
            # python-can's virtual bus with a cheaper copy per receiver (dbc.virtual_bus); no
            # software filters, as below
            from dbc.virtual_bus import VirtualNode
            cfg.pop("interface")
            bus = VirtualNode(**cfg)
        else:
            # No software filters elsewhere: python-can's BusABC.recv(timeout=0) returns None at
            # the first frame a software filter rejects, even with wanted frames still queued,
            # which silently starves a node that drains without blocking. The node's
            # FrameDecoder classifies unwanted frames (NOT_CONSUMED / UNKNOWN_ID) instead.
            bus = can.Bus(**cfg)
    except can.CanInterfaceNotImplementedError as exc:
        raise BusConfigError(f"cannot open the bus {choice.describe()}: {exc}" + _cause(exc)) from None
    except (can.CanError, OSError, ImportError, TypeError, ValueError) as exc:
        raise BusUnavailable(f"cannot open the bus {choice.describe()}: {type(exc).__name__}: {exc}"
                             + _cause(exc) + _hint(choice, exc)) from None
    bus.trike_bus = choice
    return bus


# A node that records every frame (the HIL recorder) is not part of the lock-step handshake:
# when it is starved (an emulated VM, a loaded machine) the kernel drops what overflows its
# socket's receive queue, silently. The default (rmem_default, ~208 KiB) holds only a few
# hundred CAN frames (each costs a whole skb); 8 MiB holds tens of thousands.
SOCKETCAN_RECEIVE_BUFFER = 8 << 20


def _enlarge_receive_buffer(sock: socket.socket, size: int = SOCKETCAN_RECEIVE_BUFFER) -> None:
    """SO_RCVBUFFORCE where permitted (root: beyond rmem_max), else SO_RCVBUF up to rmem_max."""
    force = getattr(socket, "SO_RCVBUFFORCE", 33)
    try:
        sock.setsockopt(socket.SOL_SOCKET, force, size)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)


def _hint(choice: BusChoice, exc: BaseException) -> str:
    """What to do when the kernel has no SocketCAN at all (containers, CI, WSL)."""
    if choice.interface == "socketcan" and getattr(exc, "errno", None) == errno.EAFNOSUPPORT:
        return ("; this kernel has no SocketCAN: run the command inside `trike vcan-vm -- ...`, "
                "or use --interface udp_multicast")
    return ""


def _cause(exc: BaseException) -> str:
    c = exc.__cause__ or exc.__context__
    return f" ({type(c).__name__}: {c})" if c is not None else ""


# ------------------------------------------------------------------ udp_multicast

_node_ids = itertools.count()


def free_udp_port() -> int:
    """A UDP port no socket on this host is bound to right now (for a private bus)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


class UdpMulticastNode(can.BusABC):
    """python-can's ``udp_multicast`` interface as one node on it.

    Frames go out exactly as python-can's :class:`UdpMulticastBus` sends them (msgpack,
    interoperable with any other python-can node on the group and port), with the
    frame's ``channel`` field set to this node's token; frames carrying the token are
    this node's own, looped back by the host, and are skipped (python-can does not
    implement ``receive_own_messages=False`` there). The socket's receive buffer is
    enlarged to ``UDP_RECEIVE_BUFFER`` (UDP drops datagrams when it is full). Received
    timestamps are the kernel's receive time (``SO_TIMESTAMPNS``), as python-can's.

    ``can_filters`` (11-bit IDs and masks) become a kernel filter, as ``CAN_RAW_FILTER``
    on SocketCAN (:mod:`dbc.udp_filter`): a datagram with another ID never wakes the
    node. What the kernel cannot read is checked here, after it (never a frame lost,
    never one let through that the filters reject). ``kernel_filter`` says which.

    What it does not model: arbitration, bus load and error frames -- every frame is
    delivered at once, whatever the bit rate (see the README).
    """

    def __init__(self, channel: str = UDP_MULTICAST_GROUP, port: int = 43113, hop_limit: int = 1,
                 fd: bool = False, can_filters: can.typechecking.CanFilters | None = None, **kwargs: Any) -> None:
        from can.interfaces.udp_multicast import UdpMulticastBus
        from can.interfaces.udp_multicast.utils import is_msgpack_installed

        is_msgpack_installed()
        kwargs.pop("bitrate", None)   # no bit timing on UDP
        self.kernel_filter = "none (every frame received)"
        self._sock = None
        super().__init__(channel, **kwargs)
        self._inner = UdpMulticastBus(channel=channel, port=int(port), hop_limit=int(hop_limit), fd=fd)
        self._sock = self._inner._multicast._socket
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER)
        except OSError:
            pass
        self.receive_buffer = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.token = f"trike-node-{os.getpid()}-{next(_node_ids)}"
        self.channel = str(channel)
        self.port = int(port)
        self.channel_info = f"udp_multicast {channel} port {port}"
        self.own_skipped = 0
        self.filtered_here = 0     # frames the filters rejected after the kernel let them through
        if can_filters is not None:
            self.set_filters(can_filters)

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        """The filters as a kernel filter where the frames' layout allows (else here only)."""
        from dbc import udp_filter

        if self._sock is None:
            return
        if not filters:
            self.kernel_filter = "none (every frame received)"
            return
        pairs = [(int(f["can_id"]), int(f["can_mask"])) for f in filters if not f.get("extended")]
        if len(pairs) != len(filters):
            self.kernel_filter = "none: extended-ID filters are checked here"
        elif not udp_filter.layout_holds():
            self.kernel_filter = "none: this python-can packs frames in another layout; checked here"
        else:
            try:
                n = udp_filter.attach(self._sock, pairs)
                self.kernel_filter = f"applied ({len(pairs)} IDs, {n} BPF instructions)"
            except OSError as exc:
                self.kernel_filter = f"refused: {exc}; checked here"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        own = msg.channel
        msg.channel = self.token
        try:
            self._inner.send(msg, timeout)
        finally:
            msg.channel = own

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # filtered here, in the loop (python-can's BusABC.recv(timeout=0) would give up at
        # the first rejected frame with wanted ones still queued)
        end = None if timeout is None else time.monotonic() + timeout
        recv = self._inner._recv_internal
        while True:
            left = None if end is None else max(0.0, end - time.monotonic())
            msg, _ = recv(left)
            if msg is None:
                return None, True
            if msg.channel == self.token:
                self.own_skipped += 1   # our own frame: look for the next one in the time left
            elif self._filters is None or self._matches_filters(msg):
                msg.channel = self.channel
                return msg, True
            else:
                self.filtered_here += 1

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()
