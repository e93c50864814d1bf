"""Planner throughput: plans/s of Algorithm 1 on a batch of slightly different gaits.

Used by ``jaxcam bench`` and ``experiments/benchmarks/bench_plan.py``. Compile
time is measured apart (AOT ``lower().compile()``); outputs are
``block_until_ready``; the steady state is the best of ``repeats`` calls.
The gait varies across the batch (step length +-5 %, t_ss +-3 %), so no
plan is shared. The stage breakdown times each stage of one Algorithm-1
iteration on the same batch, jitted alone: DCM (eqs. 9-12), IK at all
waypoints, CMM and task terms at all waypoints (given q), and the swing QPs.
"""

from __future__ import annotations

import dataclasses
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import dcm, gait, planner
from jaxcam.centroidal import task_terms
from jaxcam.solvers import ik


def jittered_batch(p: gait.GaitParams, st: gait.GaitStructure, batch: int, seed: int = 0) -> gait.GaitParams:
    rng = np.random.default_rng(seed)
    sl = np.asarray(p.step_length)[None] * rng.uniform(0.95, 1.05, (batch, 1))
    tss = float(p.t_ss) * rng.uniform(0.97, 1.03, batch)
    stacked = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,) + jnp.shape(a)), p)
    return dataclasses.replace(stacked, step_length=jnp.asarray(sl), t_ss=jnp.asarray(tss))


def _time(fn, args, repeats):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return compile_s, best


def bench_planner(robot, st: gait.GaitStructure, p: gait.GaitParams, batch: int = 1, method: str = "cam",
                  max_iter: int = 2, repeats: int = 3) -> dict:
    model = planner.planner_model(robot)
    pb = jittered_batch(p, st, batch)
    s = planner.PlannerSettings(tol=0.0)  # run exactly max_iter iterations

    def plans(pb):
        res = jax.vmap(lambda q: planner.plan_cam(model, q, st, method=method, settings=s, max_iter=max_iter))(pb)
        return res.delta_e_xy, res.W, res.qp_status

    compile_s, total = _time(plans, (pb,), repeats)

    # --- stage breakdown (one iteration's work, same batch) ---
    W0 = jax.vmap(lambda q: planner.default_swing_waypoints(q, st))(pb)
    plan0 = jax.vmap(lambda q: dcm.plan_dcm(q, st))(pb)
    dyn0, mid0 = jax.jit(jax.vmap(lambda q, pl, w: planner.waypoint_and_midpoint_dynamics(model, q, st, pl, w)))(
        pb, plan0, W0)

    def stage_ik(pb, plan, W):
        def one(q, pl, w):
            def step(q_prev, i):
                tp = planner.task_point(model, q, st, w, pl.X[i], pl.Xd[i], pl.Xdd[i], pl.t[i])
                r = ik.whole_body_ik(model.tree, model.spec, q_prev, tp.targets)
                return r.q, r.residual_norm
            return jax.lax.scan(step, model.q_nominal, jnp.arange(pl.t.shape[0]))[1]
        return jax.vmap(one)(pb, plan, W)

    def stage_cmm(q, qd):
        # one flat vmap over (batch x waypoints): a nested vmap of task_terms hit an XLA
        # algebraic-simplifier RET_CHECK at batch 256 (jaxlib 0.10.2)
        flat = lambda a: a.reshape((-1,) + a.shape[2:])  # noqa: E731
        f = jax.vmap(lambda a, b: task_terms(model.tree, a, b, model.spec.sole_sites).A_G_dot)
        return f(flat(q), flat(qd))

    def stage_qp(pb, plan, dyn, mid, W):
        L, Ld = gait.cam_waypoints(st)
        f = lambda q, pl, d, md, w: planner._swing_update(model, q, st, pl, d, md, w, w, s, L, Ld)[0].W  # noqa: E731
        return jax.vmap(f)(pb, plan, dyn, mid, W)

    stages = {
        "dcm": _time(lambda pb: jax.vmap(lambda q: dcm.plan_dcm(q, st).X)(pb), (pb,), repeats),
        "ik": _time(stage_ik, (pb, plan0, W0), repeats),
        "cmm": _time(stage_cmm, (dyn0.q, dyn0.qd), repeats),
    }
    if method in ("swing", "cam"):
        stages["qp"] = _time(stage_qp, (pb, plan0, dyn0, mid0, W0), repeats)
    return {
        "robot": robot.name, "batch": batch, "method": method, "iterations": max_iter,
        "waypoints": st.n_waypoints, "plans_per_second": batch / total, "ms_per_plan": 1e3 * total / batch,
        "compile_seconds": compile_s,
        "stage_ms_per_plan_per_iteration": {k: 1e3 * v[1] / batch for k, v in stages.items()},
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "anchor": "paper: 6.87 ms per plan (146 plans/s) on one i7-11700K core",
    }
