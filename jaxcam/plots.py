"""Figures. Matplotlib with the Agg backend (files, no screen)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_dcm_plan(plan, dense, t_dense, out: Path, sole_half_size=(0.11, 0.067)) -> list[Path]:
    """Top view (footholds, CoP, eCMP, DCM, CoM) and x(t), y(t); PNG and SVG."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), gridspec_kw={"width_ratios": [1.6, 1, 1]})
    ax = axes[0]
    hx, hy = sole_half_size
    for (x, y, _), yaw in zip(np.asarray(plan.feet), np.asarray(plan.feet_yaw)):
        c, s = np.cos(yaw), np.sin(yaw)
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]]) @ np.array([[c, s], [-s, c]])
        ax.fill(x + corners[:, 0], y + corners[:, 1], color="0.85", ec="0.5")
    ax.plot(plan.P[:, 0], plan.P[:, 1], "k.-", ms=3, lw=0.8, label="desired CoP P")
    ax.plot(plan.E[:, 0], plan.E[:, 1], "g.", ms=3, label="eCMP E")
    ax.plot(dense.xi[:, 0], dense.xi[:, 1], "C1", label="DCM xi")
    ax.plot(dense.x[:, 0], dense.x[:, 1], "C0", lw=2, label="CoM x")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("top view")
    ax.legend(loc="best", fontsize=8)
    for k, (ax, lab) in enumerate(zip(axes[1:], ("x", "y"))):
        ax.plot(plan.t, plan.P[:, k], "k.", ms=3, label="CoP waypoints")
        ax.plot(t_dense, dense.v[:, k], "g", lw=0.8, label="VRP / eCMP")
        ax.plot(t_dense, dense.xi[:, k], "C1", label="DCM")
        ax.plot(t_dense, dense.x[:, k], "C0", lw=2, label="CoM")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{lab} [m]")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.suptitle("3D-DCM plan (iteration 0: baseline, no eCMP offsets)")
    fig.tight_layout()
    paths = [out / "dcm_plan.png", out / "dcm_plan.svg"]
    for p in paths:
        fig.savefig(p, dpi=120)
    plt.close(fig)
    return paths
