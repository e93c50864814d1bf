"""The ``jaxcam`` command line. It parses arguments and prints; no physics here."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _cmd_robots(args) -> int:
    from jaxcam.robot import builtin_robot_names, load_robot

    rows = []
    for name in builtin_robot_names():
        r = load_robot(name)
        feet = {f.side: {"body": f.body, "sole_size_m": [2 * f.half_size[0], 2 * f.half_size[1]]} for f in r.feet}
        rows.append(
            {
                "name": r.name,
                "mass_kg": round(r.mass, 6),
                "nq": r.nq,
                "nv": r.nv,
                "n_free_joints": len(r.free_joints),
                "feet": feet,
                "legs": {"left": list(r.leg_joints[0]), "right": list(r.leg_joints[1])},
                "source": r.source,
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        print(f"{row['name']}: {row['mass_kg']:.3f} kg, nq {row['nq']}, nv {row['nv']}, {row['n_free_joints']} free joints")
        for side, f in row["feet"].items():
            sx, sy = f["sole_size_m"]
            print(f"  {side} sole ({f['body']}): {sx:.4f} x {sy:.4f} m")
        for side, joints in row["legs"].items():
            print(f"  {side} leg: {', '.join(joints)}")
        print(f"  model: {row['source']}")
    return 0


def parse_sets(items: list[str]) -> dict:
    """--set key=value pairs; values parsed as YAML (numbers, lists)."""
    import yaml

    out = {}
    for it in items or []:
        if "=" not in it:
            raise SystemExit(f"--set {it!r}: expected key=value")
        k, v = it.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def _cmd_dcm(args) -> int:
    """Plan the 3D-DCM baseline (iteration 0) of a gait; write waypoints, 1 kHz CoM and a plot."""
    from pathlib import Path

    import jax.numpy as jnp
    import numpy as np

    from jaxcam import dcm as D
    from jaxcam.gait import load_gait, support_of_segments

    try:
        st, params, _ = load_gait(args.gait, parse_sets(args.set))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    plan = D.plan_dcm_jit(params, st)
    t = D.dense_times(params, st, 1000.0)
    dense = D.evaluate(plan, jnp.asarray(t))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seg = np.asarray(D.segment_index(plan.t, jnp.asarray(t)))
    np.savez(
        out / "dcm_plan.npz",
        waypoint_t=np.asarray(plan.t), cop_waypoints=np.asarray(plan.P), ecmp_waypoints=np.asarray(plan.E),
        dcm_waypoints=np.asarray(plan.Xi), com_waypoints=np.asarray(plan.X), feet=np.asarray(plan.feet),
        t=t, com_ref=np.asarray(dense.x), com_vel=np.asarray(dense.xd), com_acc=np.asarray(dense.xdd),
        dcm_ref=np.asarray(dense.xi), vrp_ref=np.asarray(dense.v), support=support_of_segments(st)[seg],
    )
    from jaxcam.plots import plot_dcm_plan

    paths = plot_dcm_plan(plan, dense, t, out)
    speed = float(params.step_length.mean() / params.step_period)
    print(f"{st.n_steps} steps, {st.n_waypoints} waypoints, {t[-1]:.2f} s, {speed:.3f} m/s; wrote {out / 'dcm_plan.npz'}, {paths[0]}")
    return 0


def _planner_inputs(args):
    """(robot, structure, params) from --robot, the gait YAML and --set; None after
    printing the error (the field, the value, the allowed range) for bad input."""
    from jaxcam.gait import load_gait
    from jaxcam.planner import METHODS
    from jaxcam.robot import RobotConfigError, load_robot

    if args.method not in METHODS:
        print(f"error: --method {args.method!r}: allowed {', '.join(METHODS)}", file=sys.stderr)
        return None
    try:
        st, params, _ = load_gait(args.gait, parse_sets(args.set))
        robot = load_robot(args.robot)
    except (ValueError, RobotConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return None
    return robot, st, params


def _cmd_plan(args) -> int:
    """Algorithm 1 on one gait, the 1 kHz whole-body motion, its metrics and plan.npz."""
    from jaxcam.pipeline import per_iteration_cop, run_plan, save_plan_npz

    loaded = _planner_inputs(args)
    if loaded is None:
        return 2
    robot, st, params = loaded
    out = run_plan(robot, st, params, method=args.method, max_iter=args.max_iter, midpoints=not args.waypoints_only,
                   upper_body=args.upper_body)
    extra = per_iteration_cop(robot, st, params, out) if args.plot else None  # Figs. 3 and 4 per iteration
    path = save_plan_npz(args.out, robot, out, extra)
    if args.plot:
        from jaxcam.plots import plot_plan

        plot_plan(path, args.plot)
    if args.json:
        print(json.dumps(out.metrics))
        return 0
    m = out.metrics
    print(
        f"{robot.name}, {args.method}: CoP error mean x {1e3 * m['cop_err_mean_x']:.3f} mm, y {1e3 * m['cop_err_mean_y']:.3f}"
        f" mm (max {1e3 * m['cop_err_max_x']:.2f} / {1e3 * m['cop_err_max_y']:.2f}), CoP margin {1e3 * m['cop_margin_min']:.1f}"
        f" mm, qdot/qdot_max {m['qdot_ratio_max']:.3f}, qddot/qddot_max {m['qddot_ratio_max']:.3f},"
        f" {m['iterations']} iterations (converged {m['converged']}), plan {m['plan_seconds']:.2f} s"
        f" + compile {m['compile_seconds']:.1f} s; wrote {path}"
    )
    return 0


def _cmd_bench(args) -> int:
    """Steady-state plans/s of Algorithm 1 on a jittered batch of one gait."""
    from jaxcam.bench import CHUNK, bench_planner

    if args.batch < 1:
        print(f"error: --batch {args.batch}: must be >= 1", file=sys.stderr)
        return 2
    loaded = _planner_inputs(args)
    if loaded is None:
        return 2
    robot, st, params = loaded
    if args.workers < 0:
        print(f"error: --workers {args.workers}: allowed 0 (one per core) or a count >= 1", file=sys.stderr)
        return 2
    chunk = CHUNK if args.chunk is None else args.chunk
    if chunk < 1:
        print(f"error: --chunk {chunk}: must be >= 1", file=sys.stderr)
        return 2
    r = bench_planner(robot, st, params, batch=args.batch, method=args.method, max_iter=args.max_iter,
                      workers=args.workers, chunk=chunk, midpoints=not args.waypoints_only)
    if args.json:
        print(json.dumps(r))
        return 0
    stages = ", ".join(f"{k} {v:.2f}" for k, v in r["stage_ms_per_plan_per_iteration"].items())
    print(f"{r['robot']} {r['method']}, batch {r['batch']}, {r['waypoints']} waypoints "
          f"({r['samples_per_iteration']} IK samples an iteration), {r['iterations']} iterations: "
          f"{r['plans_per_second']:.1f} plans/s ({r['ms_per_plan']:.2f} ms/plan) on {r['workers']} worker process(es) "
          f"in sub-batches of {r['chunk']}, "
          f"{r['plans_per_second_one_process']:.1f} in one process; compile {r['compile_seconds']:.1f} s; "
          f"stages ms/plan/iteration: {stages}; peak RSS {r['peak_rss_mb']:.0f} MB ({r['anchor']})")
    return 0


def _cmd_sweep(args) -> int:
    """A gait grid through both methods: table.csv, summary.json and the maps."""
    from jaxcam.robot import RobotConfigError
    from jaxcam.sweep import SweepConfigError, load_sweep, run_sweep

    try:
        cfg = load_sweep(args.sweep)
    except (SweepConfigError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.out or f"results/sweep_{Path(args.sweep).stem}"
    if args.workers < 0:
        print(f"error: --workers {args.workers}: allowed 0 (one per core) or a count >= 1", file=sys.stderr)
        return 2
    try:
        s = run_sweep(cfg, out, resume=args.resume, progress=not args.no_progress, workers=args.workers)
    except (SweepConfigError, RobotConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from jaxcam.maps import plot_sweep

    paths = plot_sweep(out)
    if args.json:
        print(json.dumps(s, default=str))
        return 0
    best = ", ".join(f"{m} {v:.3f} m/s" if v else f"{m} none" for m, v in s["max_feasible_speed"].items())
    rate = s.get("gaits_per_second")
    print(f"{s['n_rows']} rows ({s['n_gaits']} gaits x {len(cfg.methods)} methods"
          f"{'' if s['complete'] else ', incomplete'}"
          + (f"; refined: {s['evaluated']} of {s['grid_size']} gaits planned" if cfg.refine_stride else "")
          + f"); max feasible speed: {best}"
          + (f"; {rate:.2f} gaits/s steady on {s['workers']} worker process(es), compile {s['compile_seconds']:.0f} s"
             f", wall {s['wall_seconds']:.0f} s"
             if rate else "")
          + f"; wrote {Path(out) / 'table.csv'}, {paths[0]}")
    return 0


def _cmd_plot(args) -> int:
    """Redraw a sweep folder's maps from table.csv and summary.json."""
    folder = Path(args.folder)
    if not (folder / "table.csv").is_file() or not (folder / "summary.json").is_file():
        print(f"error: {folder}: no table.csv and summary.json (a `jaxcam sweep` output folder)", file=sys.stderr)
        return 2
    from jaxcam.maps import plot_sweep

    for p in plot_sweep(folder):
        print(p)
    return 0


def _cmd_validate(args) -> int:
    """MJX rollouts of a plan.npz or of a sweep folder's gaits."""
    from jaxcam import mjx_validate

    target = Path(args.target)
    if args.n < 1:
        print(f"error: --n: {args.n} must be >= 1", file=sys.stderr)
        return 2
    if args.batch < 1:
        print(f"error: --batch: {args.batch} must be >= 1", file=sys.stderr)
        return 2
    if not 0.0 < args.dt <= 0.005:
        print(f"error: --dt: {args.dt} s outside (0, 0.005]", file=sys.stderr)
        return 2
    methods = {"both": None, "baseline": ("baseline",), "cam": ("cam",)}.get(args.method, "bad")
    if methods == "bad":
        print(f"error: --method: {args.method!r} not one of baseline, cam, both", file=sys.stderr)
        return 2
    try:
        if target.is_file() and target.suffix == ".npz":
            res = mjx_validate.validate_plan_file(target, dt=args.dt, out_dir=args.plot or target.parent)
            if args.json:
                print(json.dumps(res, default=str))
            else:
                fate = "stood" if res["mjx_ok"] else f"FELL at {res['mjx_t_fall']:.2f} s"
                print(f"{target}: {fate}; measured CoP error mean x {res['mjx_cop_err_mean_x'] * 1e3:.2f} mm, "
                      f"y {res['mjx_cop_err_mean_y'] * 1e3:.2f} mm; slip {res['mjx_slip_max'] * 1e3:.1f} mm; "
                      f"wrote {res['figures'][0]}")
            return 0
        if not (target / "table.csv").is_file() or not (target / "summary.json").is_file():
            print(f"error: {target}: neither a plan.npz nor a `jaxcam sweep` folder (table.csv, summary.json)",
                  file=sys.stderr)
            return 2
        res = mjx_validate.validate_sweep(target, n=args.n, methods=methods, batch=args.batch, dt=args.dt,
                                          progress=not args.no_progress, plot_gait=args.plot_gait)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res, default=str))
        return 0
    for m, r in res["per_method"].items():
        frac = r["mjx_pass_fraction_of_sweep_feasible"]
        ex, ey = r["mjx_cop_err_mean_x"], r["mjx_cop_err_mean_y"]
        print(f"{m}: {r['mjx_passed']} of {r['sweep_feasible']} sweep-feasible gaits stood in MJX"
              + (f" ({frac:.0%})" if frac is not None else "")
              + (f"; measured CoP error mean x {ex * 1e3:.2f} mm, y {ey * 1e3:.2f} mm" if ex is not None else ""))
    pe = res["paired"]
    if pe["gaits"]:
        print(f"on the {len(pe['gaits'])} gaits feasible and standing with every method, measured CoP error mean x / y: "
              + ", ".join(f"{m} {pe[f'{m}_mjx_cop_err_mean_x'] * 1e3:.2f} / {pe[f'{m}_mjx_cop_err_mean_y'] * 1e3:.2f} mm"
                          for m in res["methods"]))
    print(mjx_validate.format_agreement(res["agreement"]))
    print(f"{res['env_steps_per_second']:.0f} env-steps/s, rollout compile {res['compile_seconds_rollout']:.0f} s; "
          f"wrote {target / 'mjx_table.csv'}, {target / 'mjx_summary.json'}, {target / mjx_validate.AGREEMENT}"
          + (f", {res['figures'][0]}" if res["figures"] else ""))
    return 0


def _parse_bounds(items: list[str]) -> dict:
    """--bounds key=lo:hi pairs."""
    out = {}
    for it in items or []:
        k, sep, v = it.partition("=")
        lo, sep2, hi = v.partition(":")
        try:
            if not (sep and sep2):
                raise ValueError
            out[k.strip()] = (float(lo), float(hi))
        except ValueError:
            raise ValueError(f"--bounds {it!r}: expected key=lo:hi, e.g. step_length=0.2:0.6") from None
    return out


def _cmd_optimize(args) -> int:
    """Gait design by gradient: the best gait of a family under the robot's limits."""
    import time

    import numpy as np

    from jaxcam import optimize, planner

    loaded = _planner_inputs(args)
    if loaded is None:
        return 2
    robot, st, params = loaded
    vary = tuple(k.strip() for item in args.vary for k in item.split(",") if k.strip())
    try:
        if args.max_evals < 1:
            raise ValueError(f"--max-evals {args.max_evals}: must be >= 1")
        if args.per_interval < 1:
            raise ValueError(f"--per-interval {args.per_interval}: must be >= 1")
        if not 0.0 <= args.cop_margin < 0.1:
            raise ValueError(f"--cop-margin {args.cop_margin}: allowed [0, 0.1) m")
        t0 = time.perf_counter()
        design = optimize.Design(planner.planner_model(robot), st, vary, args.objective, args.method,
                                 args.max_iter, args.per_interval, not args.waypoints_only)
        lo, hi = optimize.bounds(design, _parse_bounds(args.bounds))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    theta = optimize.theta_of(params, cop_margin=args.cop_margin)
    from jaxcam.solvers.box import BoxSettings

    box = BoxSettings(tol=args.tol, constraint_tol=args.tol, max_evals=args.max_evals)
    x0 = np.clip(design.start(params), lo, hi)
    r, times = optimize.optimize(design, lo, hi, x0, theta, box)
    out = {"gait": str(args.gait), "robot": robot.name, "method": args.method, "start": dict(zip(vary, x0.tolist())),
           "bounds": {k: [a, b] for k, a, b in zip(vary, lo.tolist(), hi.tolist())},
           **optimize.summary(design, r, times)}
    out["seconds_per_evaluation"] = times["run_seconds"] / max(out["evaluations"], 1)
    x_answer, _ = optimize.answer(r)
    if not args.no_check and x_answer is not None:
        out["hard_check"] = optimize.hard_check(robot, design, x_answer, theta)
    out["wall_seconds"] = time.perf_counter() - t0
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    if args.json:
        print(json.dumps(out))
        return 0
    xs = ", ".join(f"{k} {v:.4g}" for k, v in out["x"].items())
    check = f"; hard check: {out['hard_check']['reason']}" if "hard_check" in out else ""
    what = f"speed {-out['f']:.3f} m/s" if args.objective == "speed" else f"CoP error RMS {out['f'] * 10:.2f} mm"
    print(f"{robot.name}, {args.method}: {out['status']} after {out['evaluations']} evaluations "
          f"({out['seconds_per_evaluation']:.1f} s each, compile {times['compile_seconds']:.0f} s): {xs}; {what}; "
          f"smallest margin {min(out['constraints'].values()):.4f}{check}; wrote {args.out}")
    if out["answer"] == "best_feasible":
        print(f"the last point violates a margin by {out['violation']:.2g}: the answer is the best feasible point "
              f"evaluated, {', '.join(f'{k} {v:.4g}' for k, v in out['x_feasible'].items())}")
    # 0: a gait that meets every margin (and the hard check, where it ran); how the
    # search ended (solved, stalled at the edge of reach, out of evaluations) is its status
    checked = "hard_check" not in out or out["hard_check"]["reason"] == "feasible"
    return 0 if out["answer"] != "none" and checked else 1


def _planner_arguments(parser, example_gait: str, max_iter: int, max_iter_help: str) -> None:
    """The arguments `plan` and `bench` share (what :func:`_planner_inputs` reads)."""
    parser.add_argument("gait", help=f"gait YAML, e.g. {example_gait}")
    parser.add_argument("--robot", default="talos", help="built-in robot name or robot YAML")
    parser.add_argument("--method", default="cam", help="baseline | ecmp | swing | cam")
    parser.add_argument("--max-iter", type=int, default=max_iter, help=max_iter_help)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a gait field")
    parser.add_argument("--waypoints-only", action="store_true",
                        help="swing-QP limits (and computeIKwithCMM) at the eCMP waypoints only, as the paper; "
                             "default: also at the midpoints of the swing windows")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jaxcam", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("robots", help="list the built-in robots")
    r.add_argument("--json", action="store_true", help="print one JSON array")
    r.set_defaults(func=_cmd_robots)
    d = sub.add_parser("dcm", help="plan the 3D-DCM baseline of a gait and plot it")
    d.add_argument("gait", help="gait YAML, e.g. configs/gaits/paper_flat_walk.yaml")
    d.add_argument("--out", default="results/dcm", help="output folder")
    d.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a gait field")
    d.set_defaults(func=_cmd_dcm)
    pl = sub.add_parser("plan", help="CAM-aware plan of one gait (Algorithm 1), validated at 1 kHz")
    _planner_arguments(pl, "configs/gaits/paper_flat_walk.yaml", 8, "Algorithm 1 iterations at most")
    pl.add_argument("--out", default="results/plan.npz", help="plan.npz path")
    pl.add_argument("--plot", metavar="DIR", help="write the plan's figures into DIR")
    pl.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    pl.add_argument("--upper-body", default="fixed", choices=("fixed", "momentum"),
                    help="the 1 kHz motion's base orientation and free joints: fixed as Section III, or moved so "
                         "that the whole-body CAM follows line 22's reference and stays constant in flight")
    pl.set_defaults(func=_cmd_plan)
    b = sub.add_parser("bench", help="plans/s of Algorithm 1 (compile apart, stage breakdown)")
    _planner_arguments(b, "configs/gaits/paper_timing_case.yaml", 2, "Algorithm 1 iterations (run exactly)")
    b.add_argument("--batch", type=int, default=1)
    b.add_argument("--workers", type=int, default=0,
                   help="worker processes, one pinned per core, the batch split between them (0: one per core)")
    b.add_argument("--chunk", type=int, default=None,
                   help="plans vmapped together; a larger batch runs in sub-batches of this size "
                        "(default jaxcam.bench.CHUNK = 32)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_cmd_bench)
    sw = sub.add_parser("sweep", help="speed-feasibility sweep of a gait grid, baseline and CAM-aware")
    sw.add_argument("sweep", help="sweep YAML, e.g. configs/sweeps/default.yaml")
    sw.add_argument("--out", help="output folder (default results/sweep_<name>)")
    sw.add_argument("--resume", action="store_true", help="skip the chunks (per method) already written in --out")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--workers", type=int, default=0,
                    help="worker processes, one pinned per core, each computing whole chunks of one method "
                         "(0: one per core; 1: this process alone)")
    sw.add_argument("--json", action="store_true", help="print summary.json's content")
    sw.set_defaults(func=_cmd_sweep)
    pt = sub.add_parser("plot", help="redraw the maps of a sweep folder")
    pt.add_argument("folder", help="a `jaxcam sweep` output folder")
    pt.set_defaults(func=_cmd_plot)
    v = sub.add_parser("validate", help="MJX rollouts (closed-loop physics) of a plan.npz or a sweep's gaits")
    v.add_argument("target", help="a plan.npz (jaxcam plan --out) or a sweep folder (jaxcam sweep --out)")
    v.add_argument("--n", type=int, default=16, help="sweep: how many sweep-feasible gaits (each with every method)")
    v.add_argument("--method", default="both", help="sweep: baseline | cam | both")
    v.add_argument("--batch", type=int, default=16, help="rollouts per compiled batch")
    v.add_argument("--dt", type=float, default=0.002, help="physics step, s (the plan is sampled on this grid)")
    v.add_argument("--plot-gait", type=int, help="sweep: gait_index of the Fig. 6 plot (default: the baseline's "
                   "fastest feasible gait)")
    v.add_argument("--plot", metavar="DIR", help="plan.npz: folder of the plot (default: beside the file)")
    v.add_argument("--no-progress", action="store_true", help="no progress bar")
    v.add_argument("--json", action="store_true", help="print the results as one JSON object")
    v.set_defaults(func=_cmd_validate)
    o = sub.add_parser("optimize", help="gait design by gradient: the best gait under the robot's limits")
    _planner_arguments(o, "configs/gaits/short_walk.yaml", 30, "Algorithm 1 iterations at most per plan")
    o.add_argument("--objective", default="speed", help="speed (maximise) | cop_error (minimise the RMS CoP error)")
    o.add_argument("--vary", action="append", default=[], metavar="KEY[,KEY...]",
                   help="design variables: gait keys (step_length, com_height, ds_share, ...) or Q1..Q4 (QP weight factors)")
    o.add_argument("--bounds", action="append", default=[], metavar="KEY=LO:HI", help="a variable's box")
    o.add_argument("--per-interval", type=int, default=4, help="dense samples per waypoint interval (the margins')")
    o.add_argument("--cop-margin", type=float, default=0.0, help="m, the CoP's least distance to the sole's edge")
    o.add_argument("--max-evals", type=int, default=60, help="plans with their derivative, at most")
    o.add_argument("--tol", type=float, default=1e-4, help="stationarity and constraint tolerance")
    o.add_argument("--no-check", action="store_true", help="skip the sweep's hard check of the result")
    o.add_argument("--out", default="results/optimize.json", help="result JSON")
    o.add_argument("--json", action="store_true", help="print the result as one JSON object")
    o.set_defaults(func=_cmd_optimize)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
