"""Figures of closed-loop runs: the paper's Figs. 5-7 (steering; RI and rear vertical
forces / (m g), open vs closed loop; left/right brake pressures)."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from tools.bench.run_summary import RunSeries  # noqa: E402

DEG = 180.0 / math.pi


def _lift_spans(ax, s: RunSeries) -> None:
    start = None
    for t, lifted in zip(s.t, s.lifted):
        if lifted and start is None:
            start = t
        elif not lifted and start is not None:
            ax.axvspan(start, t, color="red", alpha=0.12, lw=0)
            start = None
    if start is not None and s.t:
        ax.axvspan(start, s.t[-1], color="red", alpha=0.12, lw=0)


def _ri_panel(ax, s: RunSeries, ref: RunSeries | None, label: str) -> None:
    if ref is not None:
        ax.plot(ref.t, ref.ri_true, color="0.6", ls="--", lw=1, label="RI true, open loop (off)")
    ax.plot(s.t, s.ri_true, color="C0", lw=1.4, label=f"RI true ({label})")
    ax.plot(s.t_rcu, s.ri_control, color="C3", lw=0.9, label="RI estimated (RCU)")
    ax.plot(s.t, s.fz_rl, color="C2", lw=0.9, label="F_zrl / (m g)")
    ax.plot(s.t, s.fz_rr, color="C1", lw=0.9, label="F_zrr / (m g)")
    for y in (-1, 1):
        ax.axhline(y, color="k", lw=0.5, ls=":")
    _lift_spans(ax, s)
    ax.set_ylabel("RI [-], F_z/(m g) [-]")
    ax.set_ylim(-1.3, 1.3)


def _pressure_panel(ax, s: RunSeries) -> None:
    ax.plot(s.t_brake, s.p_left, color="C2", label="P rear left (actual)")
    ax.plot(s.t_brake, s.p_right, color="C1", label="P rear right (actual)")
    ax.plot(s.t_cmd, s.p_left_demand, color="C2", ls=":", lw=0.8, label="demand left")
    ax.plot(s.t_cmd, s.p_right_demand, color="C1", ls=":", lw=0.8, label="demand right")
    ax.set_ylabel("brake pressure [bar]")


def plot_run(s: RunSeries, path: Path, title: str = "", ref: RunSeries | None = None) -> None:
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    axes[0].plot(s.t_steer, [d * DEG for d in s.steer], color="k")
    axes[0].set_ylabel("road-wheel angle δ [deg]")
    axes[0].set_title(title or "closed-loop run")
    _ri_panel(axes[1], s, ref, "this run")
    _pressure_panel(axes[2], s)
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:    # a panel without labelled lines gets no legend
            ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_demo(runs: dict[str, RunSeries], out_dir: Path, subtitle: str = "") -> list[Path]:
    """Figs. 5-7 of the paper for every run, side by side (one column per law)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = list(runs)
    ref = runs.get("off")
    paths = []

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for n in names:
        ax.plot(runs[n].t_steer, [d * DEG for d in runs[n].steer], label=f"{n} (measured δ)", lw=1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("front road-wheel angle δ [deg]")
    ax.set_title("Fig. 5 - front steering manoeuvre (double lane change)" + subtitle)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / "fig5_steering.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 4), sharey=True, squeeze=False)
    for ax, n in zip(axes[0], names):
        _ri_panel(ax, runs[n], ref if n != "off" else None, n)
        ax.set_title(f"Fig. 6 - RI and rear loads, law '{n}'" + (" (open loop)" if n == "off" else " vs open loop"))
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", ncol=2)
    fig.tight_layout()
    paths.append(out_dir / "fig6_ri_vertical_forces.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 3.4), sharey=True, squeeze=False)
    for ax, n in zip(axes[0], names):
        _pressure_panel(ax, runs[n])
        ax.set_title(f"Fig. 7 - rear brake pressures, law '{n}'")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    paths.append(out_dir / "fig7_brake_pressures.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def plot_stable_region(vehicle, path: str, k: float | None = None,
                       v_min: float = 3.0, v_max: float = 25.0, n: int = 221) -> str:
    """Plot the stable region of k over speed (Routh-Hurwitz) and the paper's bound."""
    from firmware_py.stability import stable_region

    v = np.linspace(v_min, v_max, n)
    r = stable_region(vehicle, v)
    kmax = np.minimum(r.k_max_det, r.k_max_trace)
    lo = min(-150.0, (k or 0) * 1.5, float(r.paper_bound.min()) * 1.2)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.fill_between(v, lo, kmax, color="tab:green", alpha=0.18, label="stable: k < k_max (Routh-Hurwitz)")
    ax.plot(v, r.k_max_det, color="tab:green", lw=2, label="det(A_r) > 0 bound")
    ax.plot(v, r.k_max_trace, color="tab:blue", lw=1.5, ls="--", label="tr(A_r) < 0 bound")
    ax.plot(v, r.paper_bound, color="tab:red", lw=1.5, ls=":", label="paper eq. (32) (sign slip)")
    if k is not None:
        ax.axhline(k, color="k", lw=1, label=f"k = {k:g}")
    ax.set_xlabel("speed v (m/s)")
    ax.set_ylabel("gain k (1/s)")
    ax.set_ylim(lo, max(float(kmax.max()) * 1.05, 10.0))
    ax.set_title("Stable gains of M_z = k J psi_dot (A from eq. 17)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
