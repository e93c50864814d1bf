"""Figures. Matplotlib with the Agg backend (files, no screen)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxcam.gait import GRAVITY  # noqa: E402


def _save(fig, out: Path, stem: str) -> list[Path]:
    """Lay out, write PNG and SVG, close."""
    fig.tight_layout()
    paths = [out / f"{stem}.png", out / f"{stem}.svg"]
    for p in paths:
        fig.savefig(p, dpi=120)
    plt.close(fig)
    return paths


def plot_dcm_plan(plan, dense, t_dense, out: Path, sole_half_size=(0.11, 0.067)) -> list[Path]:
    """Top view (footholds, CoP, eCMP, DCM, CoM) and x(t), y(t), z(t), flight
    phases shaded; PNG and SVG."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.8), gridspec_kw={"width_ratios": [1.6, 1, 1, 1]})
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
    t_w, flight = np.asarray(plan.t), np.asarray(plan.flight)
    has_cop = ~np.r_[flight, False]  # no CoP from take-off to the touch-down
    for k, (ax, lab) in enumerate(zip(axes[1:], ("x", "y", "z"))):
        for i in np.flatnonzero(flight):
            ax.axvspan(t_w[i], t_w[i + 1], color="0.9", lw=0, zorder=0)
        ax.plot(t_w[has_cop], np.asarray(plan.P)[has_cop, k], "k.", ms=3, label="CoP waypoints")
        ecmp = np.asarray(dense.v[:, k]) - (float(plan.b) ** 2 * GRAVITY if k == 2 else 0.0)  # e = v - Delta z
        ax.plot(t_dense, ecmp, "g", lw=0.8, label="eCMP")
        ax.plot(t_dense, dense.xi[:, k], "C1", label="DCM")
        ax.plot(t_dense, dense.x[:, k], "C0", lw=2, label="CoM")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{lab} [m]")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.suptitle("3D-DCM plan (iteration 0: baseline, no eCMP offsets)"
                 + ("; flight phases shaded" if flight.any() else ""))
    return _save(fig, out, "dcm_plan")


def _swing_xz(W, t_ss, n=200):
    from jaxcam import swing

    knots = swing.knot_times(t_ss, W.shape[0] // 3)
    P = np.asarray(swing.sample_matrices(np.linspace(0.0, t_ss, n), knots)[0])
    X = P @ W
    return X[:, 0], X[:, 2]


def plot_plan(npz_path, out_dir) -> list[Path]:
    """The paper's figures for one plan.npz: eCMP offsets (Fig. 3), CoP error
    (Fig. 4), CAM rate and its waypoints (Fig. 5), swing in the xz plane,
    default against optimised (Fig. 8), leg joint speeds against limits (Fig. 9)."""
    d = np.load(npz_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t, tw = d["t"], d["waypoint_t"]
    ss = (d["support"] == 1) | (d["support"] == 2)
    fig, ax = plt.subplots(4, 2, figsize=(12, 13))
    per_it = "delta_ecmp_per_iteration" in d.files
    a = ax[0, 0]
    if per_it:
        for k, dk in enumerate(d["delta_ecmp_per_iteration"]):
            a.plot(tw, 1e3 * dk[:, 0], "o-", ms=2, lw=1, label=f"#{k}")
        a.set(title="eCMP offsets x per iteration (Fig. 3)")
    else:
        a.plot(tw, 1e3 * d["delta_ecmp"][:, 0], "o-", ms=3, label="x")
        a.plot(tw, 1e3 * d["delta_ecmp"][:, 1], "o-", ms=3, label="y")
        a.set(title="eCMP offsets (Fig. 3)")
    a.set(xlabel="t [s]", ylabel="Delta e [mm]")
    a.legend(fontsize=7)
    a = ax[0, 1]
    if per_it:
        for k, ek in enumerate(d["cop_err_per_iteration"]):
            a.plot(t, 1e3 * ek[:, 0], lw=1, label=f"#{k}")
        a.set(title="multi-body CoP error x per iteration (Fig. 4)")
    else:
        err = 1e3 * (d["cop_multibody"][:, :2] - d["cop_ref"][:, :2])
        for k, lab in enumerate("xy"):
            a.plot(t, np.where(ss, err[:, k], np.nan), label=f"{lab} (single support)")
        a.set(title="multi-body CoP error, eq. (6) (Fig. 4)")
    a.set(xlabel="t [s]", ylabel="p_mb - p [mm]")
    a.legend(fontsize=7)
    a = ax[3, 0]
    if per_it:
        m = 1e3 * d["cop_err_mean_per_iteration"]
        a.semilogy(np.arange(len(m)), m[:, 0], "o-", label="x")
        a.semilogy(np.arange(len(m)), m[:, 1], "o-", label="y")
        a.legend()
    a.set(title="mean |CoP error| over single support per iteration (Fig. 4, right)", xlabel="iteration",
          ylabel="mm")
    a = ax[3, 1]
    a.semilogy(np.arange(1, len(d["delta_ecmp_norm"]) + 1), d["delta_ecmp_norm"], "o-")
    a.set(title="|Delta E_k - Delta E_k-1|_inf (line 21)", xlabel="iteration", ylabel="m")
    a = ax[1, 0]
    a.plot(t, d["cam_rate_multibody"][:, 1], label="multi-body")
    i = np.clip(np.searchsorted(t, tw), 0, len(t) - 1)
    a.plot(tw, d["cam_rate_multibody"][i, 1], "o", ms=3, label="at the waypoints")
    a.set(title="CAM rate about y (Fig. 5)", xlabel="t [s]", ylabel="l_c_dot_y [N m]")
    a.legend()
    a = ax[1, 1]
    for k in range(d["swing_waypoints"].shape[0]):
        x0, z0 = _swing_xz(d["swing_waypoints_default"][k], float(d["t_ss"]))
        x1, z1 = _swing_xz(d["swing_waypoints"][k], float(d["t_ss"]))
        a.plot(x0, 1e2 * z0, "k--", lw=1, label="default (Sec. III)" if k == 0 else None)
        a.plot(x1, 1e2 * z1, lw=1.5, label="optimised" if k == 0 else None)
    a.set(title="swing foot, xz plane (Fig. 8)", xlabel="x [m]", ylabel="z [cm]")
    a.legend()
    a = ax[2, 0]
    qv = d["qvel"][:, d["leg_dofs"]] / d["qvel_max_legs"][None]
    a.plot(t, qv[:, :6], lw=1)
    a.axhline(1.0, color="r", ls="--")
    a.axhline(-1.0, color="r", ls="--")
    a.set(title="left leg joint speed / limit (Fig. 9)", xlabel="t [s]", ylabel="q_dot / q_dot_max")
    a = ax[2, 1]
    a.plot(t, qv[:, 6:], lw=1)
    a.axhline(1.0, color="r", ls="--")
    a.axhline(-1.0, color="r", ls="--")
    a.set(title="right leg joint speed / limit (Fig. 9)", xlabel="t [s]", ylabel="q_dot / q_dot_max")
    return _save(fig, out, "plan")


def plot_mjx_cop(runs: dict, dt: float, out: Path, stem: str, title: str = "") -> list[Path]:
    """Measured (MJX contact forces) against desired CoP, x and y over time, one
    line per method, single support shaded (the paper's Fig. 6).

    ``runs`` maps a method name to its (rollout.Reference, rollout.RolloutLog)."""
    from jaxcam.rollout import cop_error

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True, gridspec_kw={"height_ratios": [2, 2, 1]})
    colours = {"baseline": "C3", "cam": "C0"}
    for i, (method, (ref, log)) in enumerate(runs.items()):
        n = int(np.asarray(ref.valid).sum())
        t = np.arange(n) * dt  # row k of the log is time k dt
        cop, des, sup = np.asarray(log.cop)[:n], np.asarray(ref.cop_ref)[:n], np.asarray(ref.support)[:n]
        for ax, j in zip(axes[:2], range(2)):
            if i == 0:
                ax.plot(t, des[:, j], "k", lw=1.5, label="desired p")
            ax.plot(t, cop[:, j], color=colours.get(method, f"C{i}"), lw=1, label=f"measured, {method}")
        err = np.abs(np.asarray(cop_error(ref, log)))[:n] * 1e3  # relative to the stance sole
        ss = np.isin(sup, (1, 2))
        axes[2].plot(t, np.where(ss, np.hypot(err[:, 0], err[:, 1]), np.nan), color=colours.get(method, f"C{i}"),
                     lw=1, label=f"{method}: mean |e_x| {np.nanmean(np.where(ss, err[:, 0], np.nan)):.1f} mm, "
                                 f"|e_y| {np.nanmean(np.where(ss, err[:, 1], np.nan)):.1f} mm")
    for ax in axes:
        _shade_single_support(ax, sup, dt)
    axes[0].set_ylabel("CoP x [m]")
    axes[1].set_ylabel("CoP y [m]")
    axes[2].set_ylabel("|p_meas - p| [mm]\n(stance-sole frame)")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.legend(loc="upper left", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title(("MJX rollout: measured against desired CoP" + (f" ({title})" if title else "")))
    return _save(fig, out, stem)


def _shade_single_support(ax, support: np.ndarray, dt: float) -> None:
    ss = np.isin(support, (1, 2)).astype(int)
    edges = np.flatnonzero(np.diff(np.r_[0, ss, 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(a * dt, b * dt, color="0.92", zorder=0)
