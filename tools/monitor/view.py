"""The screen of ``trike monitor`` as a rich renderable, and as plain text for ``--snapshot``.

Layout (top to bottom): a header (source, time, frames, paused), the RCU (mode, fault
bits), the rollover gauges (estimated RI from ``RcuEstimate.RiModel``, true RI from
``PlantTruthA.RiTrue`` when the plant sends it, each a bar from -1.5 to +1.5 with the
value and a sparkline of the last points), the rear brakes (demand and measured pressure
per side, bar; below them the authentication of ``BrakeCmd``: verified with ``--key``,
or said to be not verified, and the brake unit's own tally), and the message table (rate,
age of the last good frame, E2E state, rejected frames by reason).
"""
from __future__ import annotations

import io

from rich.console import Console, Group
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from tools.monitor.state import MonitorState

RI_SPAN = 1.5               # gauge half-width
BRAKE_FULL_BAR = 200.0      # a full brake bar: the DBC's demand range
GAUGE_WIDTH = 31            # characters, odd so that 0 has a column
SPARK = "▁▂▃▄▅▆▇█"
E2E_STYLE = {"valid": "green", "init": "yellow", "nodata": "dim", "invalid": "bold red", "timeout": "bold red"}


def gauge(value: float | None, span: float = RI_SPAN, width: int = GAUGE_WIDTH) -> str:
    """``[-----|##---]``: a bar from 0 to ``value`` on [-span, span] (clipped)."""
    mid = width // 2
    cells = ["-"] * width
    cells[mid] = "|"
    if value is not None:
        k = int(round(max(-1.0, min(1.0, value / span)) * mid))
        for i in range(min(mid, mid + k), max(mid, mid + k) + 1):
            if i != mid:
                cells[i] = "#"
    return "[" + "".join(cells) + "]"


def level(value: float | None, full: float, width: int = 20) -> str:
    """``[#####-----]``: ``value`` as a share of ``full`` (clipped to 0..1)."""
    k = 0 if value is None else int(round(max(0.0, min(1.0, value / full)) * width))
    return "[" + "#" * k + "-" * (width - k) + "]"


def sparkline(values, span: float = RI_SPAN) -> str:
    """The history of |value| as block characters (0 .. span)."""
    n = len(SPARK) - 1
    return "".join(SPARK[int(round(min(1.0, abs(v) / span) * n))] for _, v in values)


def _num(v: float | None, fmt: str = "{:+.3f}") -> str:
    return "-" if v is None else fmt.format(v)


def render(state: MonitorState, now: float, source: str, paused: bool = False):
    """The whole screen."""
    mode = state.mode() or "-"
    t = now - state.first if state.first is not None else 0.0
    head = Text(f"trike monitor  {source}  t = {t:.3f} s  frames {state.frames}  rejected {state.rejected_total()}"
                + ("  PAUSED" if paused else "") + "\nkeys: q quit, p pause, r reset counters")
    faults = state.faults()
    rcu = Text.assemble(("RCU mode ", "bold"), (mode, "bold green" if mode == "ACTIVE" else "bold yellow"),
                        "   faults: ", (", ".join(faults) if faults else "none", "red" if faults else "green"))
    ri_est, ri_true = state.value("RcuEstimate", "RiModel"), state.value("PlantTruthA", "RiTrue")
    ri_used = state.value("RcuStatus", "RiControl")
    gauges = Table.grid(padding=(0, 1))
    for label, v, hist in (("RI estimated", ri_est, state.ri_history), ("RI true", ri_true, state.ri_true_history)):
        if label == "RI true" and v is None:
            continue            # no PlantTruthA on this bus: a real vehicle
        gauges.add_row(*map(Text, (f"{label:<13}", _num(v), gauge(v), sparkline(hist))))
    gauges.add_row(*map(Text, (f"{'RI control':<13}", _num(ri_used), gauge(ri_used), "")))
    brakes = Table.grid(padding=(0, 1))
    for side in ("Left", "Right"):
        d = state.value("BrakeCmd", f"PressureDemand{side}")
        m = state.value("BrakeStatus", f"Pressure{side}")
        brakes.add_row(*map(Text, (f"rear {side.lower():<5}", f"demand {_num(d, '{:6.1f}')} bar", level(d, BRAKE_FULL_BAR),
                                   f"measured {_num(m, '{:6.1f}')} bar", level(m, BRAKE_FULL_BAR))))
    return Group(head, Panel(Group(rcu, gauges), title="rollover", title_align="left"),
                 Panel(Group(brakes, _auth(state)), title="rear brakes", title_align="left"), _messages(state, now))


def _auth(state: MonitorState) -> Text:
    """BrakeCmd's SecOC state: verified here with ``--key`` (counts, last verdict, the syncs
    followed), else said plainly that it is not; and the brake unit's own tally (BrakeStatus)."""
    a = state.auth_summary()
    out = Text("SecOC BrakeCmd  ", style="bold")
    if a is not None:
        bad = a["mac"] + a["freshness"]
        out.append(f"verified {a['verified']}  ", style="green" if a["verified"] else "")
        out.append(f"MAC failures {a['mac']}  freshness failures {a['freshness']}", style="bold red" if bad else "")
        if a["last"] is not None:
            t, verdict = a["last"]
            t0 = state.first if state.first is not None else t
            out.append(f"  last: {verdict} at {t - t0:.3f} s",
                       style="green" if verdict == "verified" else "bold red")
        out.append(f"\n  SecOcSync accepted {a['syncs']['accepted']}, MAC failures {a['syncs']['mac']}; "
                   f"commands before any sync {a['no_sync']}")
    elif state.has_key:
        out.append("not verified: this DBC has no SecOC BrakeCmd/SecOcSync", style="yellow")
    else:
        out.append("MACs NOT verified (no --key)", style="yellow")
    rej, fault = state.value("BrakeStatus", "AuthRejected"), state.value("BrakeStatus", "AuthFault")
    if rej is not None:
        out.append(f"\n  brake unit reports: AuthRejected {int(rej)}, AuthFault {int(fault or 0)}")
    return out


def _messages(state: MonitorState, now: float) -> Table:
    t = Table(title=None, expand=False, pad_edge=False)
    for col, just in (("message", "left"), ("count", "right"), ("rate Hz", "right"), ("cycle Hz", "right"),
                      ("age ms", "right"), ("E2E", "left"), ("rejected", "left")):
        t.add_column(col, justify=just)
    for m in state.messages.values():
        if not m.count:
            continue
        e2e = m.e2e_state(now)
        age = "-" if m.last_good is None else f"{(now - m.last_good) * 1e3:.0f}"
        rej = ", ".join(f"{k} {v}" for k, v in sorted(m.rejected.items())) or "0"
        t.add_row(Text(m.name), str(m.count), f"{m.rate(now):.0f}", f"{1 / m.cycle_time:.0f}" if m.cycle_time else "-",
                  age, Text(e2e, style=E2E_STYLE.get(e2e, "")), Text(rej))
    if state.bus_rejects:
        t.add_row("(no message)", str(sum(state.bus_rejects.values())), "", "", "", "",
                  Text(", ".join(f"{k} {v}" for k, v in sorted(state.bus_rejects.items()))))
    return t


def plain_text(renderable, width: int = 110) -> str:
    """The screen as plain text (no colours, no control codes), for ``--snapshot``."""
    buf = io.StringIO()
    Console(file=buf, width=width, color_system=None, force_terminal=False, legacy_windows=False).print(renderable)
    return buf.getvalue()
