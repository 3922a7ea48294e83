"""Figures of ``trike analyze --out DIR``: the rollover view (RI, brake demands and
measured pressures, wheel lift) and the period histogram of every message."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tools.logs.bus_stats import MessageStats
from tools.logs.rollover_view import RI_THRESHOLDS, BrakeInterventions, OfflineRi, RolloverIndex, WheelLift


def write_figures(an, out_dir: Path) -> list[str]:
    """``ri_brakes.png`` (when the log has the trike views) and ``periods.png`` of
    :class:`tools.logs.analyze.LogAnalyzer` ``an`` in ``out_dir``; returns the paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    t0 = an.totals.t_min or 0
    ri, brakes, lift = an.get(RolloverIndex), an.get(BrakeInterventions), an.get(WheelLift)
    if ri is not None or brakes is not None:
        paths.append(_ri_brakes(an, ri, brakes, lift, t0, out_dir, plt))
    stats = an.get(MessageStats)
    if stats is not None:
        p = _periods(stats, out_dir, plt)
        if p:
            paths.append(p)
    return paths


def _ri_brakes(an, ri, brakes, lift, t0, out_dir, plt) -> str:
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    series = ((ri.series, "RI control (RcuStatus)", {"color": "C3", "lw": 1.0}),
              (ri.true_series, "RI true (PlantTruthA)", {"color": "C0", "lw": 1.0, "alpha": 0.7})) if ri else ()
    for ser, label, kw in series:
        v = ser.values()
        if v.size:
            ax1.plot((v[:, 0] - t0) / 1e9, v[:, 1], label=label, **kw)
    offline = next((a for a in an.views if isinstance(a, OfflineRi)), None)
    off = offline.re.series() if offline is not None else None
    if off is not None and len(off[0]):
        ax1.plot((np.asarray(off[0]) - t0) / 1e9, off[1], color="C2", lw=0.8, ls="--", label="RI offline (firmware replay)")
    for thr in RI_THRESHOLDS:
        for sgn in (1, -1):
            ax1.axhline(sgn * thr, color="k", lw=0.5, ls=":")
    for tr in lift.trackers.values() if lift is not None else ():
        for d in tr.intervals(an.totals.t_max):
            ax1.axvspan((d["start"] - t0) / 1e9, (d["end"] - t0) / 1e9, color="red", alpha=0.12, lw=0)
    ax1.set_ylabel("rollover index [-]")
    ax1.legend(loc="upper right", fontsize=8)
    ax1.grid(alpha=0.3)
    v = brakes.demand.values() if brakes else np.zeros(0)
    if v.size:
        ax2.plot((v[:, 0] - t0) / 1e9, v[:, 1], color="C0", lw=1.0, label="demand left")
        ax2.plot((v[:, 0] - t0) / 1e9, v[:, 2], color="C1", lw=1.0, label="demand right")
    v = brakes.measured.values() if brakes else np.zeros(0)
    if v.size:
        ax2.plot((v[:, 0] - t0) / 1e9, v[:, 1], color="C0", lw=0.8, ls="--", label="measured left")
        ax2.plot((v[:, 0] - t0) / 1e9, v[:, 2], color="C1", lw=0.8, ls="--", label="measured right")
    ax2.set_ylabel("brake pressure [bar]")
    ax2.set_xlabel("time from first frame [s]")
    ax2.legend(loc="upper right", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.97, bottom=0.08, hspace=0.08)
    p = out_dir / "ri_brakes.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return str(p)


def _periods(stats, out_dir, plt) -> str | None:
    seen = [(name, tm) for name, tm in stats.timing.items() if tm.periods.size]
    if seen:
        cols = 3
        rows = (len(seen) + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(12, 2.6 * rows), squeeze=False)
        for ax, (name, st) in zip(axes.ravel(), seen):
            pv = st.periods.values() * 1e3
            cnt, edges = np.histogram(pv, bins=80)
            ax.stairs(np.maximum(cnt, 0.8), edges, fill=True, color="C0", baseline=0.8)
            ax.set_yscale("log")
            ax.set_title(f"{name} (0x{stats.specs[name].frame_id:03X})", fontsize=9)
            ax.set_xlabel("period [ms]", fontsize=8)
            if st.cycle:
                ax.axvline(st.cycle * 1e3, color="k", lw=0.6, ls=":")
        for ax in axes.ravel()[len(seen):]:
            ax.axis("off")
        fig.subplots_adjust(left=0.05, right=0.98, top=0.95, bottom=0.06, hspace=0.75, wspace=0.25)
        p = out_dir / "periods.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        return str(p)
    return None
