"""Benchmark: the cost of a derivative of a converged CAM-aware plan, against one plan.

    python experiments/benchmarks/bench_gradient.py [--gait configs/gaits/sweep_walk.yaml]
        [--set step_length=0.43359375 --set t_ss=0.468 --set t_ds=0.132] [--out DIR]

On Talos, one gait (the sweep's gait by default), one process, float64:

- ``plan``: Algorithm 1 to convergence (``plan_cam``, diff "none"), the
  named baseline of this run;
- ``outputs``: ``objectives.plan_outputs`` (the plan with its dense
  motion, torques and smooth margins), the primal of what is differentiated;
- ``jacfwd``: the forward Jacobian of the margins, the RMS CoP error and the
  speed in ``--params`` (step length, t_ss, CoM height, a factor on the QP's
  CAM weight), the optimizer's evaluation;
- ``grad``: reverse mode of one scalar (the smallest smooth margin).

Compile time apart from steady state (best of ``--repeat``), outputs
block_until_ready, peak RSS reported.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxcam import objectives, planner
from jaxcam.gait import load_gait
from jaxcam.robot import load_robot


def timed(fn, args, repeat):
    t0 = time.perf_counter()
    exe = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(exe(*args))
        best = min(best, time.perf_counter() - t0)
    return {"compile_seconds": compile_s, "seconds": best}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gait", default="configs/gaits/sweep_walk.yaml")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a gait number (the sweep's frontier gait at 0.6 s: the line above)")
    ap.add_argument("--max-iter", type=int, default=15)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default="results/bench_gradient")
    args = ap.parse_args()
    model = planner.planner_model(load_robot("talos"))
    st, p0, _ = load_gait(args.gait)
    for item in args.set:
        k, v = item.split("=")
        p0 = dataclasses.replace(p0, **{k: jnp.full_like(getattr(p0, k), float(v))})
    theta0 = jnp.array([float(jnp.mean(p0.step_length)), float(p0.t_ss), float(p0.com_height), 1.0])

    def gait_of(th):
        p = dataclasses.replace(p0, step_length=jnp.full((st.n_steps,), th[0]), t_ss=th[1], com_height=th[2])
        s = planner.PlannerSettings()
        return p, s._replace(weights=s.weights._replace(Q1=th[3] * jnp.asarray(s.weights.Q1)))

    def plan(th):
        p, s = gait_of(th)
        return planner.plan_cam(model, p, st, method="cam", settings=s, max_iter=args.max_iter).delta_e_xy

    def outputs(th):
        p, s = gait_of(th)
        o = objectives.plan_outputs(model, p, st, method="cam", settings=s, max_iter=args.max_iter)
        return jnp.concatenate([jnp.stack(list(o.margins)), jnp.stack([o.cop_error_rms, o.speed])])

    cases = {"plan": plan, "outputs": outputs, "jacfwd": jax.jacfwd(outputs),
             "grad": jax.grad(lambda th: jnp.min(outputs(th)[:5]))}
    rows = {}
    for name, fn in cases.items():
        rows[name] = timed(fn, (theta0,), args.repeat)
        rows[name]["ratio_to_plan"] = rows[name]["seconds"] / rows["plan"]["seconds"]
        print(name, json.dumps(rows[name]))
    rows["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rows["gait"] = args.gait
    rows["set"] = args.set
    print("\n| case | steady s | x plan | compile s |\n|---|---|---|---|")
    for name in cases:
        r = rows[name]
        print(f"| {name} | {r['seconds']:.3f} | {r['ratio_to_plan']:.2f} | {r['compile_seconds']:.1f} |")
    print(f"peak RSS {rows['peak_rss_mb']:.0f} MB")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_gradient.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
