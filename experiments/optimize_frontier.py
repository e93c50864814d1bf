"""Gait design beyond the grid (issue 20): from a sweep's frontier, the
fastest gait at a few step durations by gradient, per method, each checked
by the sweep's hard checks and an MJX rollout.

For each method and step duration T, the start is the sweep's fastest
feasible gait in the grid column nearest T. `jaxcam.optimize` then varies
the step length with the double-support share, the CoM height, the swing
height and the step width (and, for the methods with a swing QP, factors on
the QP's four weights) at that step duration, to maximise the speed with
every smooth margin at or above zero; the durations of a method run one
after the other on one compiled optimizer. The optimized gaits go through the sweep's own planner and
verdict (`optimize.hard_check`) and through MJX (`mjx_validate.validate_gaits`),
the grid gaits they start from through MJX too.

    python experiments/optimize_frontier.py results/sweep_default --durations 0.6,0.7,0.8 \
        --out results/optimize_frontier

writes table.csv, summary.json and frontier.png / .svg into --out. Run it
from where the sweep ran (the sweep folder names its sweep file).
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import gait, mjx_validate, optimize, planner, sweep
from jaxcam.robot import load_robot
from jaxcam.solvers.box import BoxSettings
from jaxcam.workers import worker_pool

GAIT_VARY = ("step_length", "ds_share", "com_height", "swing_height", "step_width")


def grid_starts(cfg, rows, method: str, durations: list[float]) -> list[dict]:
    """Per duration: the sweep's fastest feasible gait of ``method`` in the grid
    column nearest it (its row)."""
    mine = [r for r in rows if r["method"] == method and r["feasible"]]
    columns = np.unique([round(float(r["step_duration"]), 9) for r in mine])
    out = []
    for T in durations:
        col = columns[np.argmin(np.abs(columns - T))]
        best = max((r for r in mine if abs(float(r["step_duration"]) - col) < 1e-6), key=lambda r: r["speed"])
        out.append(best)
    return out


def run_method(robot, cfg, st, base, pset, method, starts, box, upper, cop_margin):
    """The optimizations of every start of ``method``, one after the other on
    one executable (the starts are numbers: no recompile); the hard checks
    and MJX of all of them, batched."""
    model = planner.planner_model(robot)
    vary = GAIT_VARY + (optimize.QP_WEIGHTS if method in ("swing", "cam") else ())
    design = optimize.Design(model, st, vary, "speed", method, cfg.max_iter, cfg.per_interval)
    params = [gait.make_params(st, **(base | cfg.rows[int(r["gait_index"])])) for r in starts]
    lo, hi = optimize.bounds(design, {"step_length": (0.05, upper)})
    x0s = [np.clip(design.start(p), lo, hi) for p in params]
    results, compile_s, run_s = [], 0.0, []
    for p, x0 in zip(params, x0s):
        r, times = optimize.optimize(design, lo, hi, x0, optimize.theta_of(p, pset, cop_margin), box)
        results.append(r)
        compile_s += times["compile_seconds"]
        run_s.append(times["run_seconds"])
        print(f"{method}: T = {float(p.t_ss + p.t_ds):.3f} s, {int(r.evaluations)} evaluations in "
              f"{times['run_seconds']:.0f} s (compile {times['compile_seconds']:.0f} s)", flush=True)
    # each run's answer: its last point where that meets every margin, else its best
    # feasible point (a run cut short), else the start (nothing gained)
    answers = [optimize.answer(ri) for ri in results]
    xs = np.stack([x if x is not None else x0 for (x, _), x0 in zip(answers, x0s)])
    r = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *results)
    theta = optimize.theta_of(jax.tree_util.tree_map(lambda *a: jnp.stack(a), *params), pset, cop_margin)
    t0 = time.perf_counter()
    hard = optimize.hard_check(robot, design, xs, theta, batched=True)
    t_hard = time.perf_counter() - t0
    # MJX: the grid gaits and the optimized gaits (their QP weights too), planned as
    # the sweep plans them, in one batch: a grid gait the hard check passes may fail in MJX
    # as well, and the gain counts only gaits that pass both
    both = theta._replace(gait=jax.tree_util.tree_map(lambda a: jnp.concatenate([a, a]), theta.gait))
    pq, sq = jax.vmap(design.gait_and_settings, in_axes=(0, optimize.DesignTheta(0, None, None, None)))(
        jnp.concatenate([jnp.stack(x0s), xs]), both)
    t0 = time.perf_counter()
    mjx_all = mjx_validate.validate_gaits(robot, st, method, pq, sq, cfg.max_iter, cfg.per_interval)
    t_mjx = time.perf_counter() - t0
    n = len(starts)
    mjx_grid, mjx = mjx_all[:n], mjx_all[n:]
    pq = jax.tree_util.tree_map(lambda a: a[n:], pq)
    out = []
    for i, start in enumerate(starts):
        ri = jax.tree_util.tree_map(lambda a: a[i], r)
        s = optimize.summary(design, ri, {})
        speed_opt = float(optimize.objectives.speed(jax.tree_util.tree_map(lambda a: a[i], pq)))
        out.append({
            "method": method, "step_duration": float(start["step_duration"]),
            "grid_speed": float(start["speed"]), "grid_step_length": float(start["step_length"]),
            "grid_gait_index": int(start["gait_index"]),
            "speed": speed_opt, "gain": speed_opt / float(start["speed"]) - 1.0,
            **{f"x_{k}": v for k, v in zip(design.vary, xs[i].tolist())},
            "answer": answers[i][1], "status": s["status"], "evaluations": s["evaluations"], "violation": s["violation"],
            "run_seconds": run_s[i], "seconds_per_evaluation": run_s[i] / max(s["evaluations"], 1),
            **{f"last_{k}": v for k, v in s["constraints"].items()},  # the run's last point's smooth margins
            "hard_reason": hard[i]["reason"], "hard_feasible": hard[i]["reason"] == "feasible",
            **{f"hard_{k}": hard[i][k] for k in ("qdot_ratio_max", "qddot_ratio_max", "torque_ratio_max",
                                                  "friction_ratio_max", "cop_margin_min")},
            "mjx_ok": bool(mjx[i]["mjx_ok"]), "mjx_success": bool(mjx[i]["mjx_success"]),
            "mjx_failed_on": failed_on(mjx[i]),
            "mjx_cop_err_mean_x": mjx[i]["mjx_cop_err_mean_x"],
            **{f"mjx_{k}": mjx[i].get(f"mjx_{k}") for k in mjx_validate.SUCCESS},
            "grid_mjx_success": bool(mjx_grid[i]["mjx_success"]), "grid_mjx_failed_on": failed_on(mjx_grid[i]),
            "grid_mjx_cop_err_mean_x": mjx_grid[i]["mjx_cop_err_mean_x"],
            **{f"grid_mjx_{k}": mjx_grid[i].get(f"mjx_{k}") for k in mjx_validate.SUCCESS},
        })
    timing = {"compile_seconds": compile_s, "run_seconds": float(np.sum(run_s)),
              "evaluations": int(jnp.sum(r.evaluations)), "hard_check_seconds": t_hard, "mjx_seconds": t_mjx}
    return out, timing


def failed_on(m: dict) -> str:
    """What an MJX rollout missed (:func:`jaxcam.mjx_validate.mjx_missed`), with the values ('' where it passed)."""
    return " ".join(f"{k} {float(m[f'mjx_{k}']):.4f}" if k in mjx_validate.SUCCESS else k
                    for k in mjx_validate.mjx_missed(m))


def method_job(folder: str, method: str, durations: list[float], max_evals: int, upper: float,
               cop_margin: float | None):
    """One method's optimizations, hard checks and rollouts (a worker process's job)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    summary = json.loads((Path(folder) / "summary.json").read_text())
    cfg = sweep.load_sweep(summary["sweep_file"])
    rows = sweep.read_table(Path(folder) / "table.csv")
    st, base, pset, _ = sweep._inputs(cfg)
    box = BoxSettings(tol=1e-4, constraint_tol=1e-4, max_evals=max_evals)
    margin = cfg.cop_margin if cop_margin is None else cop_margin
    return run_method(load_robot(cfg.robot), cfg, st, base, pset, method, grid_starts(cfg, rows, method, durations),
                      box, upper, jnp.asarray(margin))


def frontier(rows, method):
    """(durations, max feasible speed) of the sweep's columns for ``method``."""
    best = {}
    for r in rows:
        if r["method"] == method and r["feasible"]:
            T = round(float(r["step_duration"]), 9)
            best[T] = max(best.get(T, 0.0), float(r["speed"]))
    T = sorted(best)
    return np.array(T), np.array([best[t] for t in T])


def plot(rows, results, methods, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    colours = {"baseline": "tab:blue", "ecmp": "tab:green", "swing": "tab:purple", "cam": "tab:orange"}
    # the grid's own bound: its longest step over the step duration (a frontier on it is the grid's, not the robot's)
    L_max = max(float(r["step_length"]) for r in rows)
    T_all = np.unique([float(r["step_duration"]) for r in rows])
    ax.plot(T_all, L_max / T_all, color="0.6", ls="--", lw=1.0, label=f"grid edge: longest step {L_max:.2f} m / T")
    for m in methods:
        T, v = frontier(rows, m)
        ax.plot(T, v, color=colours[m], lw=1.5, label=f"{m}: sweep frontier (grid)")
        mine = [r for r in results if r["method"] == m]
        for r in mine:
            ok = r["hard_feasible"] and r["mjx_success"]
            ax.annotate("", xy=(r["step_duration"], r["speed"]), xytext=(r["step_duration"], r["grid_speed"]),
                        arrowprops=dict(arrowstyle="->", color=colours[m], lw=1.0))
            ax.plot(r["step_duration"], r["speed"], "o" if ok else "x", color=colours[m], ms=7,
                    mfc=colours[m] if ok else "none")
            ax.plot(r["step_duration"], r["grid_speed"], "s", color=colours[m], ms=5,
                    mfc=colours[m] if r["grid_mjx_success"] else "white")
        ax.plot([], [], "o", color=colours[m], label=f"{m}: optimized (hard check and MJX pass)")
        if any(not (r["hard_feasible"] and r["mjx_success"]) for r in mine):
            ax.plot([], [], "x", color=colours[m], label=f"{m}: optimized, hard check or MJX fails")
        ax.plot([], [], "s", color=colours[m], ms=5, label=f"{m}: grid start (hollow: fails in MJX)")
    ax.set_xlabel("step duration t_ss + t_ds (s)")
    ax.set_ylabel("walking speed (m/s)")
    ax.set_title("Fastest feasible gait: the sweep's grid against gait design by gradient")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    paths = [out / "frontier.png", out / "frontier.svg"]
    for p in paths:
        fig.savefig(p, dpi=150)
    plt.close(fig)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep_folder", help="a `jaxcam sweep` output folder (the main job's: results/sweep_default)")
    ap.add_argument("--durations", default="0.6,0.7,0.8", help="step durations, s")
    ap.add_argument("--methods", default="baseline,cam")
    ap.add_argument("--max-evals", type=int, default=100)
    ap.add_argument("--upper", type=float, default=0.7, help="the step length's upper bound, m")
    ap.add_argument("--cop-margin", type=float, default=None,
                    help="m: the multi-body CoP this far inside the stance sole, in the design and its hard check "
                         "(default: the sweep's); the grid's starts keep the sweep's verdict")
    ap.add_argument("--out", default="results/optimize_frontier")
    args = ap.parse_args(argv)
    folder, out = Path(args.sweep_folder), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    durations = [float(x) for x in args.durations.split(",")]
    methods = [m.strip() for m in args.methods.split(",")]
    if not (folder / "summary.json").is_file() or not methods:
        raise SystemExit(f"{folder}: not a sweep folder (no summary.json), or no --methods")
    rows = sweep.read_table(folder / "table.csv")  # evaluated and inferred: the map's verdicts
    results, timing = [], {}
    t0 = time.perf_counter()
    # one worker process per method, each pinned to a core: the methods' compiles side by side
    with worker_pool(len(methods)) as pool:
        jobs = {m: pool.submit(method_job, str(folder), m, durations, args.max_evals, args.upper,
                                 args.cop_margin) for m in methods}
        for m in methods:
            res, timing[m] = jobs[m].result()
            results += res
            print(json.dumps(timing[m]))
            for r in res:
                print(f"{m} T={r['step_duration']:.3f} s: grid {r['grid_speed']:.3f} m/s -> {r['speed']:.3f} m/s "
                      f"({100 * r['gain']:+.1f} %), {r['status']}, {r['evaluations']} evaluations, hard check "
                      f"{r['hard_reason']}, MJX {'ok' if r['mjx_success'] else 'FAILED: ' + r['mjx_failed_on']} "
                      f"(grid gait: {'ok' if r['grid_mjx_success'] else 'FAILED: ' + r['grid_mjx_failed_on']})")
    keys = list(results[0])
    for r in results[1:]:
        keys += [k for k in r if k not in keys]
    with open(out / "table.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(results)
    # the fastest gait per method: of the map (hard check), of the grid starts and of the
    # optimized gaits that pass the hard check and MJX, and of the optimized gaits by the hard check
    best = {m: {"grid": max(float(r["speed"]) for r in rows if r["method"] == m and r["feasible"]),
                "grid_mjx": max([r["grid_speed"] for r in results if r["method"] == m and r["grid_mjx_success"]],
                                default=None),
                "optimized_hard": max([r["speed"] for r in results if r["method"] == m and r["hard_feasible"]],
                                      default=None),
                "optimized": max([r["speed"] for r in results if r["method"] == m and r["hard_feasible"]
                                  and r["mjx_success"]], default=None)} for m in methods}
    (out / "summary.json").write_text(json.dumps({"sweep": str(folder), "durations": durations,
                                                  "cop_margin": args.cop_margin, "best": best,
                                                  "timing": timing, "wall_seconds": time.perf_counter() - t0},
                                                 indent=2))
    paths = plot(rows, results, methods, out)

    def v(x):
        return "none" if x is None else f"{x:.3f}"

    print("fastest gait, grid (map, hard check) -> optimized (hard check): " + ", ".join(
        f"{m} {b['grid']:.3f} -> {v(b['optimized_hard'])} m/s" for m, b in best.items()))
    print("fastest gait passing the hard check and MJX, grid starts -> optimized: " + ", ".join(
        f"{m} {v(b['grid_mjx'])} -> {v(b['optimized'])} m/s" for m, b in best.items())
        + f"; wrote {out / 'table.csv'}, {paths[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

