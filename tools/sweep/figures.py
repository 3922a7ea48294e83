"""A sweep's figures: the boundary (onset amplitude vs speed) and heat maps.

One panel per (manoeuvre, vehicle, mu); where a spec has several seeds each point is
their mean (onsets) or mean (heat-map cells).
"""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _panel_key(r: dict) -> tuple:
    return (r["maneuver"], r["vehicle"], r["mu"])


def _panel_title(key: tuple) -> str:
    m, veh, mu = key
    return f"{m}, {Path(veh).stem}" + (f", mu {mu:g}" if mu is not None else "")


def _mean(vals: list) -> float:
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else math.nan


def plot_boundary(boundary: list[dict], laws: list[str], path: Path, caption: str = "") -> Path:
    """Lift onset (solid) and rollover onset (dashed) amplitude against speed, one colour per law."""
    panels = sorted({_panel_key(b) for b in boundary}, key=str)
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.2), squeeze=False, sharey=True)
    for ax, key in zip(axes[0], panels):
        for i, law in enumerate(laws):
            pts: dict[float, dict[str, list]] = defaultdict(lambda: {"lift": [], "roll": []})
            for b in boundary:
                if _panel_key(b) == key and b["law"] == law:
                    pts[b["speed_mps"]]["lift"].append(b["lift_onset_deg"])
                    pts[b["speed_mps"]]["roll"].append(b["rollover_onset_deg"])
            v = sorted(pts)
            ax.plot(v, [_mean(pts[s]["lift"]) for s in v], "o-", color=f"C{i}", label=f"{law}: lift onset")
            ax.plot(v, [_mean(pts[s]["roll"]) for s in v], "s--", color=f"C{i}", mfc="none",
                    label=f"{law}: rollover onset")
        ax.set_title(_panel_title(key))
        ax.set_xlabel("speed [m/s]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("steering amplitude at the road wheel [deg]")
    axes[0][-1].legend(fontsize=7, loc="upper right")
    if caption:
        fig.text(0.01, 0.005, caption, fontsize=7, color="0.35")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


HEAT_METRICS = {
    "speed_loss": ("speed loss [m/s]", lambda r: r["speed_mps"] - r["min_speed_mps"]),
    "brake_work": ("brake work [bar s]", lambda r: r["brake_work_bar_s"]),
}


def plot_heatmaps(rows: list[dict], laws: list[str], amplitudes: set[float], out: Path) -> list[Path]:
    """heatmap_<metric>.png: speed x amplitude per law (columns) and panel (rows)."""
    ok = [r for r in rows if r.get("status") == "ok" and r["amplitude_deg"] in amplitudes
          and r.get("min_speed_mps") is not None]
    if not ok:
        return []
    panels = sorted({_panel_key(r) for r in ok}, key=str)
    speeds = sorted({r["speed_mps"] for r in ok})
    amps = sorted({r["amplitude_deg"] for r in ok})
    paths = []
    for name, (label, value) in HEAT_METRICS.items():
        fig, axes = plt.subplots(len(panels), len(laws), figsize=(3.4 * len(laws) + 1, 3.0 * len(panels)),
                                 squeeze=False, layout="constrained")
        cells: dict[tuple, list] = defaultdict(list)
        for r in ok:
            cells[(_panel_key(r), r["law"], r["speed_mps"], r["amplitude_deg"])].append(value(r))
        vmax = max((max(v) for v in cells.values()), default=1.0) or 1.0
        for pi, key in enumerate(panels):
            for li, law in enumerate(laws):
                grid = np.array([[_mean(cells.get((key, law, s, a), [])) for s in speeds] for a in amps])
                ax = axes[pi][li]
                im = ax.imshow(grid, origin="lower", aspect="auto", vmin=0.0, vmax=vmax, cmap="viridis")
                ax.set_xticks(range(len(speeds)), [f"{s:g}" for s in speeds], fontsize=7)
                step = max(1, len(amps) // 8)
                ax.set_yticks(range(0, len(amps), step), [f"{a:.3g}" for a in amps[::step]], fontsize=7)
                ax.set_title(f"{law} - {_panel_title(key)}", fontsize=8)
                if pi == len(panels) - 1:
                    ax.set_xlabel("speed [m/s]")
                if li == 0:
                    ax.set_ylabel("amplitude [deg]")
        fig.colorbar(im, ax=axes, label=label, shrink=0.8)
        p = out / f"heatmap_{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths
