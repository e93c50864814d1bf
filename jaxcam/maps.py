"""Speed-feasibility maps of a sweep folder (table.csv + summary.json), PNG and SVG.

* ``speed_map``: step length (x) against step duration (y), one panel per
  method, each gait a tile coloured by its reason code (feasible: green,
  lighter the closer it is to a limit), iso-speed lines, the feasibility
  frontier; a last panel overlays every method's frontier. In a refined
  sweep the gaits that were not planned (``evaluation`` inferred) are
  drawn as smaller squares of their inferred reason's colour.
* ``max_speed``: a bar per method, the maximum feasible walking speed.

Redrawn from the files alone by ``jaxcam plot DIR``.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from jaxcam.plots import _save  # noqa: E402
from jaxcam.sweep import REASONS, read_table  # noqa: E402

REASON_COLOURS = {
    "feasible": "#1a9850",
    "flight_out_of_reach": "#878787",
    "ik_unreachable": "#4d4d4d",
    "numerical_error": "#000000",
    "sole_below_floor": "#8c510a",
    "joint_velocity_limit": "#d73027",
    "joint_acceleration_limit": "#fc8d59",
    "joint_torque_limit": "#a50026",
    "contact_force": "#74add1",
    "cop_outside_sole": "#4575b4",
    "qp_infeasible": "#984ea3",
    "not_converged": "#fee090",
}
INFERRED_SIZE = 0.55  # an inferred tile's side, of the grid spacing
METHOD_STYLE = {"baseline": ("k", "--"), "ecmp": ("C0", "-."), "swing": ("C4", ":"), "cam": ("C2", "-")}


def _margin(r: dict, cop_scale: float) -> float:
    """0 (at a limit) .. 1 (far from every limit): the smallest normalised margin
    (the CoP margin over the largest one in the table, about the sole's half-width)."""
    vals = [1.0 - r["qdot_ratio_max"], 1.0 - r["qddot_ratio_max"], 1.0 - r.get("torque_ratio_max", np.nan),
            1.0 - r.get("friction_ratio_max", np.nan), r["cop_margin_min"] / cop_scale]
    vals = [v for v in vals if np.isfinite(v)]
    return float(np.clip(min(vals), 0.0, 1.0)) if vals else 0.0


def _frontier(rows: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Per step duration, the longest feasible step (the map's frontier)."""
    T = sorted({round(r["step_duration"], 9) for r in rows})
    xs, ys = [], []
    for t in T:
        ok = [r["step_length"] for r in rows if round(r["step_duration"], 9) == t and r["feasible"]]
        if ok:
            xs.append(max(ok))
            ys.append(t)
    return np.asarray(xs), np.asarray(ys)


def _spacing(v: np.ndarray) -> float:
    u = np.unique(np.round(v, 9))
    return float(np.min(np.diff(u))) if u.size > 1 else 0.05


def plot_sweep(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    rows = read_table(folder / "table.csv")
    summary = json.loads((folder / "summary.json").read_text())
    methods = list(summary["config"]["methods"])
    best = summary["max_feasible_speed"]
    # a run's map: its step period t_ss + t_flight exceeds t_ss + t_ds (t_flight is a column only where varied)
    running = any(r["step_duration"] > r["t_ss"] + r["t_ds"] + 1e-9 for r in rows)
    period = {(r["gait_index"], r["method"]): r["step_duration"] for r in rows}
    L_all = np.array([r["step_length"] for r in rows])
    T_all = np.array([r["step_duration"] for r in rows])
    dx, dy = _spacing(L_all), _spacing(T_all)
    cop_scale = max([r["cop_margin_min"] for r in rows if r["feasible"]] + [1e-3])
    xlim = (L_all.min() - dx, L_all.max() + dx)
    ylim = (T_all.min() - dy, T_all.max() + dy)

    fig, axes = plt.subplots(1, len(methods) + 1, figsize=(5.2 * (len(methods) + 1), 4.8), sharey=True)
    speeds = np.linspace(0.05, 1.5, 30)
    for ax in axes:
        Ls = np.linspace(*xlim, 50)
        for v in speeds:
            ax.plot(Ls, Ls / v, color="0.75", lw=0.6, zorder=1)
            x_lab = v * ylim[1] * 0.97
            if xlim[0] < x_lab < xlim[1] and round(v * 20) % 2 == 0:
                ax.text(x_lab, ylim[1] * 0.97, f"{v:.1f}", fontsize=7, color="0.45", ha="center", va="top")
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_xlabel("step length L [m]")
    for ax, m in zip(axes, methods):
        mine = [r for r in rows if r["method"] == m]
        tiles, colours = [], []
        for r in mine:
            c = np.array(to_rgb(REASON_COLOURS[r["reason"]]))
            size = INFERRED_SIZE if r.get("evaluation") == "inferred" else 1.0
            if r["feasible"] and size == 1.0:  # shading: lighter near a limit
                c = c + (1.0 - c) * 0.65 * (1.0 - _margin(r, cop_scale))
            tiles.append(plt.Rectangle((r["step_length"] - size * dx / 2, r["step_duration"] - size * dy / 2),
                                       size * dx, size * dy))
            colours.append(c)
        ax.add_collection(PatchCollection(tiles, facecolors=colours, linewidths=0, zorder=2))
        fx, fy = _frontier(mine)
        if fx.size:
            ax.plot(fx, fy, color="k", lw=1.5, zorder=3)
        title = f"{m}: max {best[m]:.3f} m/s" if best.get(m) else f"{m}: no feasible gait"
        ax.set_title(title)
    axes[0].set_ylabel("step period t_ss + t_ds + t_flight [s]" if running else "step duration t_ss + t_ds [s]")
    ax = axes[-1]
    for m in methods:
        fx, fy = _frontier([r for r in rows if r["method"] == m])
        col, ls = METHOD_STYLE.get(m, ("C1", "-"))
        if fx.size:
            ax.plot(fx, fy, color=col, ls=ls, lw=2, label=f"{m} frontier", zorder=3)
        g = (summary.get("max_feasible_gait") or {}).get(m)
        if g:
            ax.plot(g["step_length"], period[g["gait_index"], m], "o", color=col, zorder=4)
    ax.set_title("frontiers (grey: iso-speed lines, m/s)")
    present = [k for k in REASONS if any(r["reason"] == k for r in rows)]
    handles = [Patch(color=REASON_COLOURS[k], label=k.replace("_", " ")) for k in present]
    if any(r.get("evaluation") == "inferred" for r in rows):
        handles.append(Patch(facecolor="none", edgecolor="0.3", label=f"small square: inferred "
                                                                      f"({summary.get('evaluated')} of "
                                                                      f"{summary.get('grid_size')} gaits planned)"))
    ax.legend(handles=handles + ax.get_legend_handles_labels()[0], fontsize=7, loc="lower right")
    fig.suptitle(f"{Path(summary['gait_file']).name}: {summary['n_gaits']} gaits "
                 f"({summary['config']['robot']}; feasible tiles lighter near a limit)")
    paths = _save(fig, folder, "speed_map")

    fig, ax = plt.subplots(figsize=(4.5, 4))
    vals = [best.get(m) or 0.0 for m in methods]
    bars = ax.bar(methods, vals, color=[METHOD_STYLE.get(m, ("C1",))[0] for m in methods])
    for b, v in zip(bars, vals):
        ax.text(b.get_x() + b.get_width() / 2, v, f"{v:.3f}", ha="center", va="bottom")
    gain = summary.get("cam_speed_gain")
    ax.set_title("max feasible speed" + (f" (CAM-aware {100 * gain:+.0f} %)" if gain is not None else ""))
    ax.set_ylabel("m/s")
    if not running:  # the paper's walking record
        ax.text(0.02, 0.98, "paper (TORO): 0.37 -> 0.51 m/s, +38 %", transform=ax.transAxes, fontsize=7, va="top")
    paths += _save(fig, folder, "max_speed")
    return paths
