"""The paper's running result (Sec. VII-C, Fig. 10) on Talos: the base's pitch
and roll over a run, the 3D-DCM baseline against the CAM-aware planner
(Algorithm 1), flights shaded.

Each method plans the run (`jaxcam.pipeline.run_plan`, the 1 kHz dense
check; plan_<method>.npz as `jaxcam plan` writes it), and both plans are
rolled out in MJX in one batch with the tracking controller of
`jaxcam.rollout` (`jaxcam validate`'s). By default the plan's upper body
holds the momentum (`--upper-body momentum`, `jaxcam.upper_body`): the
whole-body CAM follows line 22's reference in stance and is constant in
flight, so what the legs swing in flight the arms, the torso and the base
swing back, and the base's planned pitch is the paper's Fig. 10 quantity.
With `--upper-body fixed` the base is held (yaw only) and only MJX moves it.
Reported per method: the legs' CAM in flight (max |L| per axis over the
flight waypoints of Algorithm 1's motion, the upper body held), the
whole-body CAM in flight, the planned base pitch and roll peak to peak,
the planned joint velocity ratios, and in MJX whether it stays up, its base
attitude off the plan's peak to peak over the run (up to a fall) and over
the time both methods are up, and its torque saturation.

    python experiments/run_fig10.py --out results/fig10 [--gait configs/gaits/paper_run.yaml] [--set key=value]
                                    [--upper-body momentum|fixed]

writes summary.json, base_pitch.png / .svg and the two plan files into --out.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from jaxcam import gait, mjx_validate, pipeline, rollout
from jaxcam.cli import parse_sets
from jaxcam.robot import load_robot
from jaxcam.rotations import euler_of, quat_to_mat

METHODS = ("baseline", "cam")


def flight_spans(t: np.ndarray, support: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) of each run of flight samples."""
    fl = np.concatenate([[False], support == gait.SUPPORT_FLIGHT, [False]])
    edges = np.flatnonzero(np.diff(fl.astype(int)))
    return [(float(t[a]), float(t[min(b, t.size - 1)])) for a, b in zip(edges[::2], edges[1::2])]


def peak_to_peak(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.max() - x.min()) if x.size else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gait", default="configs/gaits/paper_run.yaml")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--max-iter", type=int, default=30)
    ap.add_argument("--dt", type=float, default=0.002, help="MJX physics step (s)")
    ap.add_argument("--out", default="results/fig10")
    ap.add_argument("--upper-body", default="momentum", choices=("fixed", "momentum"))
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot("talos")
    st, p, _ = gait.load_gait(args.gait, parse_sets(args.set))

    plans, summary = {}, {"gait": args.gait, "sets": args.set, "methods": {}}
    for method in METHODS:
        res = pipeline.run_plan(robot, st, p, method=method, max_iter=args.max_iter, upper_body=args.upper_body)
        path = pipeline.save_plan_npz(out / f"plan_{method}.npz", robot, res)
        plans[method] = dict(np.load(path))
        d = plans[method]
        fl = d["support"] == gait.SUPPORT_FLIGHT
        fl_w = np.asarray(gait.support_of_segments(st)) == gait.SUPPORT_FLIGHT  # the waypoints starting a flight
        rpy = np.asarray(euler_of(jax.vmap(quat_to_mat)(d["qpos"][:, 3:7])))
        m = res.metrics
        summary["methods"][method] = {
            "converged": m["converged"], "iterations": m["iterations"], "qp_status": m["qp_status"],
            "qdot_ratio_max": m["qdot_ratio_max"], "qddot_ratio_max": m["qddot_ratio_max"],
            "torque_ratio_max": m["torque_ratio_max"], "cop_margin_min": m["cop_margin_min"],
            "sole_clearance_min": m["sole_clearance_min"],
            # kg m^2/s, x y z: the legs' (Algorithm 1's motion) and the whole body's (the dense motion)
            "legs_cam_flight_max_abs": np.abs(np.asarray(res.cam_plan.dyn.cam)[:-1][fl_w]).max(axis=0).tolist(),
            "cam_flight_max_abs": np.abs(d["cam_multibody"][fl]).max(axis=0).tolist(),
            "cam_rate_flight_max_abs": np.abs(d["cam_rate_multibody"][fl]).max(axis=0).tolist(),
            "plan_pitch_peak_to_peak": peak_to_peak(rpy[:, 1]), "plan_roll_peak_to_peak": peak_to_peak(rpy[:, 0]),
            # the base's pitch at each touch-down less its pitch at the take-off (rad)
            "plan_pitch_change_per_flight": [float(rpy[np.searchsorted(d["t"], b) - 1, 1]
                                                   - rpy[np.searchsorted(d["t"], a), 1])
                                             for a, b in flight_spans(d["t"], d["support"])],
            "upper_body": args.upper_body,
        }
        s = summary["methods"][method]
        print(f"{method}: planned, {m['iterations']} iterations (converged {m['converged']}), "
              f"legs' CAM in flight max |L| {np.round(s['legs_cam_flight_max_abs'], 2)}, planned base pitch "
              f"{np.degrees(s['plan_pitch_peak_to_peak']):.2f} deg, roll {np.degrees(s['plan_roll_peak_to_peak']):.2f}"
              f" deg peak to peak ({args.upper_body} upper body), pitch change per flight "
              f"{np.round(np.degrees(s['plan_pitch_change_per_flight']), 2)} deg")

    import mujoco

    d0 = plans[METHODS[0]]
    mj = mujoco.MjModel.from_xml_string(str(d0["model_xml"]))
    rm = rollout.rollout_model(mj, d0["leg_dofs"], dt=args.dt)
    n = rollout.grid_samples(rm, d0["t"]).shape[0] + int(round(mjx_validate.HOLD_SECONDS / args.dt))
    refs = [rollout.reference_from_plan(rm, plans[k], n) for k in METHODS]
    runner = mjx_validate.Runner(rm, len(METHODS), n)
    logs, mets = runner(refs)

    t = np.arange(n) * args.dt
    t_end = float(d0["t"][-1])
    curves, planned = {}, {}
    for k, method in enumerate(METHODS):
        plan_rpy = np.asarray(euler_of(jax.vmap(quat_to_mat)(refs[k].qpos[:, 3:7])))
        planned[method] = np.where((t <= t_end)[:, None], plan_rpy, np.nan)
        rpy = np.asarray(logs[k].base_rpy)
        met = mets[k]
        alive = (t <= t_end) & (t < (met["mjx_t_fall"] if met["mjx_fell"] else np.inf))
        dev = np.where(alive[:, None], rpy - plan_rpy, np.nan)  # the base's attitude off the plan's
        curves[method] = dev
        summary["methods"][method].update(
            mjx_fell=bool(met["mjx_fell"]), mjx_t_fall=met["mjx_t_fall"],
            mjx_torque_sat_share=met["mjx_torque_sat_share"], mjx_torque_sat_longest=met["mjx_torque_sat_longest"],
            mjx_pitch_peak_to_peak=peak_to_peak(dev[:, 1]), mjx_roll_peak_to_peak=peak_to_peak(dev[:, 0]),
            mjx_missed=mjx_validate.mjx_missed(met),
        )
        s = summary["methods"][method]
        fate = f"fell at {met['mjx_t_fall']:.2f} s" if met["mjx_fell"] else "stays up"
        print(f"{method}: MJX {fate}; base pitch {np.degrees(s['mjx_pitch_peak_to_peak']):.1f} deg, roll "
              f"{np.degrees(s['mjx_roll_peak_to_peak']):.1f} deg peak to peak; torque saturated "
              f"{100 * met['mjx_torque_sat_share']:.0f} % of the steps")
    # both up: the window where the methods compare before either falls
    t_up = min(s["mjx_t_fall"] if s["mjx_fell"] else t_end for s in summary["methods"].values())
    summary["t_both_up"] = t_up
    up = t < t_up
    for method in METHODS:
        s = summary["methods"][method]
        s["mjx_pitch_peak_to_peak_both_up"] = peak_to_peak(curves[method][up, 1])
        s["mjx_roll_peak_to_peak_both_up"] = peak_to_peak(curves[method][up, 0])
    print(f"while both are up (t < {t_up:.2f} s): base pitch peak to peak "
          + ", ".join(f"{m} {np.degrees(summary['methods'][m]['mjx_pitch_peak_to_peak_both_up']):.1f} deg"
                      for m in METHODS))
    (out / "summary.json").write_text(json.dumps(summary, indent=1))

    import matplotlib.pyplot as plt

    from jaxcam.maps import METHOD_STYLE
    from jaxcam.plots import _save  # sets the Agg backend

    # left: the plan (its own scale, about a degree); right: MJX (tens of degrees where it falls)
    fig, axes = plt.subplots(2, 2, figsize=(12, 5), sharex=True)
    for row, i, name in ((0, 1, "pitch"), (1, 0, "roll")):
        for col_i, ax in enumerate(axes[row]):
            for a, b in flight_spans(d0["t"], d0["support"]):
                ax.axvspan(a, b, color="0.85", lw=0)
            for method in METHODS:
                col, ls = METHOD_STYLE.get(method, ("C1", "-"))
                base = planned[method][:, i] - planned[method][0, i]
                y = base if col_i == 0 else base + curves[method][:, i]
                ax.plot(t, np.degrees(y), color=col, ls=ls, lw=1.5, label=method)
            ax.set_ylabel(f"base {name} [deg]")
    axes[0, 0].legend(fontsize=8, loc="upper left")
    for ax in axes[1]:
        ax.set_xlabel("t [s] (grey: flight)")
    axes[0, 0].set_title(f"planned ({args.upper_body} upper body)", fontsize=9)
    axes[0, 1].set_title("MJX (up to a fall)", fontsize=9)
    fig.suptitle(f"{Path(args.gait).name}: the base's attitude (Fig. 10)", fontsize=10)
    paths = _save(fig, out, "base_pitch")
    print("wrote", out / "summary.json", *paths)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
