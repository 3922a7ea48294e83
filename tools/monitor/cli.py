"""``trike monitor [--interface I --channel C] [LOG [--speed X]]``: a live view of a trike bus.

Sources: a bus (python-can: socketcan/vcan, udp_multicast, virtual, ... as
:func:`dbc.bus.open_bus` opens it), or a log (any format ``trike analyze`` reads) played
back in its own time at ``--speed`` (0: as fast as possible). Keys on a terminal: ``q``
quits, ``p`` pauses (a log stops playing; a bus keeps being counted, the screen freezes),
``r`` resets the counters. ``--snapshot`` plays the whole log (or listens ``--duration``
seconds), prints the final screen as plain text and exits: for scripts and tests. ``--key PATH``
verifies every ``BrakeCmd`` (SecOC) as the brake unit does; without it the screen says that
the MACs are not verified.

Memory is bounded however long it runs: the log is read in chunks and the state keeps
only fixed-size windows and histories (:mod:`tools.monitor.state`).
"""
from __future__ import annotations

import argparse
import contextlib
import select
import sys
import time
from pathlib import Path
from typing import Iterator

import can

from tools.monitor.state import MonitorState
from tools.monitor.view import plain_text, render

REFRESH_S = 0.2          # screen refresh period
DEFAULT_LISTEN_S = 2.0   # --snapshot on a bus without --duration


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from dbc.bus import add_bus_arguments
    parser.epilog = """examples:
  trike monitor -i socketcan -c vcan0             # a live bus
  trike monitor -i udp_multicast -c 239.74.163.2  # the bench's multicast bus
  trike monitor run.log --speed 2                 # a log, twice as fast as recorded
  trike monitor run.log --snapshot                # the final screen as text, then exit
  trike monitor -i socketcan -c vcan0 --key secoc.key   # also verify every BrakeCmd (SecOC MAC, freshness)
  trike monitor -i socketcan -c vcan0 --snapshot --duration 5

To watch a `trike hil --interface udp_multicast` run, give both the same port (without
one, hil takes a private port that nothing else hears):
  export CAN_CONFIG='{"port": 43113}'
  trike hil -i udp_multicast --clock real --duration 30 --key secoc.key &
  trike monitor -i udp_multicast -c 239.74.163.2 --key secoc.key"""
    parser.add_argument("log", nargs="?", type=Path, default=None, help="a log to play instead of a bus")
    from tools.cli_args import in_range
    parser.add_argument("--speed", type=in_range(0, 1e6), default=None,
                        help="log playback speed (default 1, with --snapshot 0; 0: as fast as possible)")
    parser.add_argument("--snapshot", action="store_true", help="print the final screen as plain text and exit")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help=f"stop after S s of listening (bus; default with --snapshot {DEFAULT_LISTEN_S:g})")
    parser.add_argument("--dbc", type=Path, default=None, help="DBC (default dbc/trike.dbc)")
    parser.add_argument("--width", type=int, default=110, help="width of the --snapshot text")
    parser.add_argument("--key", default=None, metavar="PATH",
                        help="SecOC key file: verify every BrakeCmd (MAC and freshness) as the brake unit does; "
                             "without it the MACs are not verified (the screen says so)")
    add_bus_arguments(parser)


def log_frames(path: Path) -> Iterator[can.Message]:
    """The frames of a log, chunk by chunk (bounded memory)."""
    from tools.logs.logio import iter_log_chunks
    for ch in iter_log_chunks(path):
        yield from ch.frames.to_messages()


class Keys:
    """Single key presses from a terminal (cbreak mode, restored on exit); none otherwise."""

    def __init__(self) -> None:
        self.fd = sys.stdin.fileno() if sys.stdin is not None and sys.stdin.isatty() else None
        self._saved = None

    def __enter__(self) -> "Keys":
        if self.fd is not None:
            import termios
            import tty
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc) -> None:
        if self._saved is not None:
            import termios
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)

    def read(self) -> str:
        if self.fd is None or not select.select([self.fd], [], [], 0)[0]:
            return ""
        return sys.stdin.read(1)


class Monitor:
    """Drives a :class:`MonitorState` from a source and keeps the screen."""

    def __init__(self, state: MonitorState, source: str) -> None:
        self.state = state
        self.source = source
        self.paused = False
        self.quit = False

    def key(self, k: str) -> None:
        if k == "q":
            self.quit = True
        elif k == "p":
            self.paused = not self.paused
        elif k == "r":
            self.state.reset()

    def now(self) -> float:
        """The bus's time: the latest frame, or the wall clock when frames carry wall time."""
        latest = self.state.latest
        wall = time.time()
        if latest is None:
            return 0.0
        return max(latest, wall) if abs(wall - latest) < 3600 else latest

    def screen(self, now: float | None = None):
        return render(self.state, self.now() if now is None else now, self.source, self.paused)


def play_log(mon: Monitor, frames: Iterator[can.Message], speed: float, tick) -> float:
    """Feed the log's frames at ``speed`` (0: no waiting); ``tick(now)`` between frames
    at most every :data:`REFRESH_S` of wall time. Returns the playback time at the end."""
    wall0 = ts0 = None
    last_tick = time.monotonic()
    now = 0.0
    for msg in frames:
        if ts0 is None:
            wall0, ts0 = time.monotonic(), msg.timestamp
        if speed > 0:
            while True:
                due = wall0 + (msg.timestamp - ts0) / speed
                w = time.monotonic()
                if w >= due and not mon.paused:
                    break
                if mon.paused:
                    wall0 += min(REFRESH_S, 0.05)      # the playback clock stops while paused
                tick(ts0 + (w - wall0) * speed)
                if mon.quit:
                    return now
                time.sleep(min(0.05, max(0.0, due - w)))
        mon.state.feed(msg)
        now = msg.timestamp
        if time.monotonic() - last_tick >= REFRESH_S:
            last_tick = time.monotonic()
            tick(now)
            if mon.quit:
                break
    return now


def listen(mon: Monitor, bus: can.BusABC, duration: float | None, tick) -> None:
    """Feed frames from ``bus`` until ``duration`` s have passed (None: until ``q``)."""
    t_end = None if duration is None else time.monotonic() + duration
    last_tick = 0.0
    while not mon.quit and (t_end is None or time.monotonic() < t_end):
        msg = bus.recv(timeout=0.05)
        while msg is not None:
            mon.state.feed(msg)
            msg = bus.recv(timeout=0)
        if time.monotonic() - last_tick >= REFRESH_S:
            last_tick = time.monotonic()
            tick(None)


def run(args: argparse.Namespace) -> int:
    from dbc.codec import default_contract, load_foreign_contract
    if args.speed is not None and args.speed < 0:
        raise ValueError(f"--speed {args.speed:g}: must be >= 0")
    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration {args.duration:g}: must be > 0 s")
    if args.log is not None and not args.log.exists():
        raise FileNotFoundError(f"no such log: {args.log}")
    contract = default_contract() if args.dbc is None else load_foreign_contract(args.dbc)
    key = None
    if args.key:
        from dbc.secoc import Key
        key = Key.load(args.key)      # a bad key file: one line, exit 2
    state = MonitorState(contract, key)
    source = str(args.log) if args.log is not None else f"{args.interface or 'bus'}:{args.channel or ''}"
    mon = Monitor(state, source)
    if args.snapshot:
        return _snapshot(mon, args)
    from rich.live import Live
    with Keys() as keys, Live(mon.screen(), auto_refresh=False, screen=sys.stdout.isatty()) as live:
        def tick(now):
            for k in iter(keys.read, ""):
                mon.key(k)
            if not mon.paused:
                live.update(mon.screen(now), refresh=True)
        if args.log is not None:
            end = play_log(mon, log_frames(args.log), 1.0 if args.speed is None else args.speed, tick)
            while not mon.quit:              # the log is over: keep the last screen until q
                tick(end)
                time.sleep(REFRESH_S)
        else:
            with _bus(args) as bus:
                listen(mon, bus, args.duration, tick)
    return 0


@contextlib.contextmanager
def _bus(args):
    from dbc.bus import open_bus
    bus = open_bus(args.interface, args.channel, bitrate=args.bitrate)
    try:
        yield bus
    finally:
        bus.shutdown()


def _snapshot(mon: Monitor, args) -> int:
    if args.log is not None:
        end = play_log(mon, log_frames(args.log), args.speed or 0.0, lambda now: None)
        print(plain_text(mon.screen(end), args.width), end="")
    else:
        with _bus(args) as bus:
            listen(mon, bus, args.duration or DEFAULT_LISTEN_S, lambda now: None)
        print(plain_text(mon.screen(), args.width), end="")
    return 0
