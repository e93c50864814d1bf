"""Planner throughput: plans/s of Algorithm 1 on a batch of slightly different gaits.

Used by ``jaxcam bench`` and ``experiments/benchmarks/bench_plan.py``. Compile
time is measured apart (AOT ``lower().compile()``); outputs are
``block_until_ready``; the steady state is the best of ``repeats`` calls.
The gait varies across the batch (step length +-5 %, t_ss +-3 %), so no
plan is shared. With ``workers`` > 1 the batch is split over that many
worker processes, one pinned to each core (:mod:`jaxcam.workers`: XLA:CPU
keeps this work on one thread), after the single-process run of the whole
batch, the baseline of the same run. Each process vmaps sub-batches of
``chunk`` plans (:data:`CHUNK`). The stage breakdown times each stage of one
Algorithm-1 iteration on the first sub-batch, jitted alone, at the samples of one iteration
(the waypoints, and with the swing QP the single-support midpoints too,
unless ``midpoints`` is False):
DCM (eqs. 9-12); "dynamics", computeIKwithCMM along them (the loop's scan,
eq. 17); its two halves alone, "ik" (each sample from the warm start the
scan gave it) and "cmm" (J, J^-1, the joint rates, A_l and the time
derivatives at the IK solutions), each sample by sample over the sub-batch
as in the scan; and the swing QPs (build and ADMM).
"""

from __future__ import annotations

import dataclasses
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import dcm, gait, planner
from jaxcam.solvers import ik
from jaxcam.workers import resolve_workers, worker_pool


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


def _peak_rss_mb() -> float:
    """This process's peak resident memory: VmHWM (a spawned worker's own,
    where getrusage's ru_maxrss carries its parent's peak across exec)."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


CHUNK = 32
"""Plans vmapped together: a larger batch runs in sub-batches of this size
(``jax.lax.map(..., batch_size=CHUNK)``), since the vmap of a whole large
batch spills the caches (timing case, one core, batch 256: 108 plans/s in
one vmap, 130 to 132 in sub-batches of 16, 32 or 64)."""


def _plans_fn(model: planner.PlannerModel, st: gait.GaitStructure, method: str, max_iter: int, chunk: int = CHUNK,
              midpoints: bool = True):
    """The benchmarked function: Algorithm 1 with exactly max_iter iterations,
    vmapped over sub-batches of ``chunk`` plans."""
    s = planner.PlannerSettings(tol=0.0)  # run exactly max_iter iterations

    def one(q):
        res = planner.plan_cam(model, q, st, method=method, settings=s, max_iter=max_iter, midpoints=midpoints)
        return res.delta_e_xy, res.W, res.qp_status

    def plans(pb):
        batch = jax.tree_util.tree_leaves(pb)[0].shape[0]
        return jax.vmap(one)(pb) if batch <= chunk else jax.lax.map(one, pb, batch_size=chunk)
    return plans


def _worker_times(robot, st, pb, method, max_iter, repeats, barrier, chunk, midpoints):
    """In a worker process: compile its share of the batch, then ``repeats``
    timed calls, each started at the barrier with the other workers."""
    compiled = jax.jit(_plans_fn(planner.planner_model(robot, structured=True), st, method, max_iter, chunk,
                                 midpoints))
    t0 = time.perf_counter()
    compiled = compiled.lower(pb).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(pb))
    times = []
    for _ in range(repeats):
        barrier.wait()
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(pb))
        times.append(time.perf_counter() - t0)
    return compile_s, times, _peak_rss_mb()


def _time_workers(robot, st, pb, batch, method, max_iter, repeats, workers, chunk, midpoints):
    """Steady-state seconds of the whole batch split over ``workers`` processes
    (one per core, :mod:`jaxcam.workers`): per repeat the slowest worker's
    time (all start together), best of the repeats; and the longest compile."""
    import multiprocessing as mp

    bounds = np.linspace(0, batch, workers + 1).round().astype(int)
    parts = [jax.tree_util.tree_map(lambda a, i=i: np.asarray(a[bounds[i]:bounds[i + 1]]), pb) for i in range(workers)]
    with mp.get_context("spawn").Manager() as manager, worker_pool(workers) as pool:
        barrier = manager.Barrier(workers)
        futures = [pool.submit(_worker_times, robot, st, part, method, max_iter, repeats, barrier, chunk, midpoints)
                   for part in parts]
        results = [f.result() for f in futures]
    per_repeat = np.max(np.array([r[1] for r in results]), axis=0)
    return max(r[0] for r in results), float(per_repeat.min()), max(r[2] for r in results)


def bench_planner(robot, st: gait.GaitStructure, p: gait.GaitParams, batch: int = 1, method: str = "cam",
                  max_iter: int = 2, repeats: int = 3, workers: int = 1, chunk: int = CHUNK,
                  midpoints: bool = True) -> dict:
    """Throughput of Algorithm 1 on a jittered batch (module docstring).

    ``plans_per_second`` is that of ``workers`` processes, one per core, the
    batch split between them (``workers`` 0: one per available core);
    ``plans_per_second_one_process``, the named baseline, that of this
    process alone on the whole batch, measured first in the same run.
    A batch of one plans with ``planner_model(robot, structured=False)``
    (LM and LAPACK: the lower latency), a larger batch with the structured
    solvers (``structured`` in the result). Each process vmaps ``chunk``
    plans at a time (:data:`CHUNK`). ``midpoints`` as in
    :func:`jaxcam.planner.plan_cam` (False: the paper's samples,
    computeIKwithCMM at the eCMP waypoints only)."""
    if int(chunk) < 1:
        raise ValueError(f"chunk = {chunk}: must be >= 1")
    workers = min(resolve_workers(workers), batch)
    structured = batch > 1  # the planner's solver path for this regime (planner.planner_model)
    model = planner.planner_model(robot, structured)
    pb = jittered_batch(p, st, batch)
    s = planner.PlannerSettings(tol=0.0)  # run exactly max_iter iterations
    plans = _plans_fn(model, st, method, max_iter, chunk, midpoints)

    compile_s, total = _time(plans, (pb,), repeats)
    one_process = batch / total
    workers_compile_s = worker_rss = None
    if workers > 1:
        workers_compile_s, total, worker_rss = _time_workers(robot, st, pb, batch, method, max_iter, repeats, workers,
                                                             chunk, midpoints)

    # --- stage breakdown (one iteration's work, on the first sub-batch of the same batch) ---
    n_stage = min(chunk, batch)
    pb = jax.tree_util.tree_map(lambda a: a[:n_stage], pb)
    # the samples of one iteration: waypoints (+ single-support midpoints with the swing QP), time order
    use_swing = method in ("swing", "cam")
    W0 = jax.vmap(lambda q: planner.default_swing_waypoints(q, st))(pb)
    plan0 = jax.vmap(lambda q: dcm.plan_dcm(q, st))(pb)
    if use_swing and midpoints:
        samples = jax.jit(jax.vmap(lambda pl: planner.dynamics_samples(st, pl)))(plan0)
    else:
        samples = (plan0.X, plan0.Xd, plan0.Xdd, plan0.t)

    def stage_dynamics(pb, W, X, Xd, Xdd, t):  # computeIKwithCMM along the samples (the loop's scan)
        return jax.vmap(lambda q, w, *c: planner.dynamics_along(model, q, st, w, *c, model.q_nominal))(
            pb, W, X, Xd, Xdd, t)

    dyn0 = jax.jit(stage_dynamics)(pb, W0, *samples)
    # each sample's task targets, and the IK warm start the scan gave it
    tps = jax.jit(jax.vmap(lambda q, w, X, Xd, Xdd, t: jax.vmap(
        lambda *c: planner.task_point(model, planner.swing_schedule(q, st), st, w, *c))(X, Xd, Xdd, t)))(pb, W0, *samples)
    shift = lambda a, first: jnp.concatenate([jnp.broadcast_to(first, a[:, :1].shape), a[:, :-1]], axis=1)  # noqa: E731
    zero = jnp.zeros(model.tree.nv)
    t = samples[3]
    dt = t - shift(t, t[:, :1])
    jerk = jax.vmap(jax.vmap(planner.joint_jerk))(dyn0.qdd, shift(dyn0.qdd, zero), dt)  # after each sample
    q_warm = jax.jit(jax.vmap(jax.vmap(lambda *a: planner.predict_configuration(model, *a))))(
        shift(dyn0.q, model.q_nominal), shift(dyn0.qd, zero), shift(dyn0.qdd, zero), dt, shift(jerk, zero))
    # timed as the scan runs them: sample by sample (jax.lax.map), each a vmap
    # over the sub-batch, so a solver's while loop runs as long as the slowest
    # plan at that sample (one flat vmap over batch x samples would run every
    # sample as long as the slowest of all, and spill the caches)
    def by_sample(tree):
        return jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), tree)

    def stage_ik(tps, q_warm):
        solve = lambda tp, q0: ik.whole_body_ik(model.tree, model.spec, q0, tp.targets, blocks=model.blocks)  # noqa: E731
        return jax.lax.map(lambda a: jax.vmap(solve)(*a), (by_sample(tps), by_sample(q_warm)))

    res0 = jax.jit(stage_ik)(tps, q_warm)

    def stage_cmm(tps, res):  # J, J^-1, rates, A_l, A_l_dot and J_dot at the IK solutions
        # res comes from stage_ik's lax.map, already (samples, batch, ...)
        one = lambda tp, r: planner.rates_and_cmm(model, tp, r).cam_rate  # noqa: E731
        return jax.lax.map(lambda a: jax.vmap(one)(*a), (by_sample(tps), res))

    def stage_qp(pb, plan, dyn, W):
        L, Ld = gait.cam_waypoints(st)

        def one(q, pl, d, w):
            at_w, at_mid = planner.split_samples(st, d) if midpoints else (d, None)
            return planner._swing_update(model, q, st, pl, at_w, at_mid, w, w, s, L, Ld)[0].W
        return jax.vmap(one)(pb, plan, dyn, W)

    stages = {
        "dcm": _time(lambda pb: jax.vmap(lambda q: dcm.plan_dcm(q, st).X)(pb), (pb,), repeats),
        "dynamics": _time(stage_dynamics, (pb, W0, *samples), repeats),
        "ik": _time(stage_ik, (tps, q_warm), repeats),
        "cmm": _time(stage_cmm, (tps, res0), repeats),
    }
    if use_swing:
        stages["qp"] = _time(stage_qp, (pb, plan0, dyn0, W0), repeats)
    return {
        "robot": robot.name, "batch": batch, "method": method, "iterations": max_iter,
        "waypoints": st.n_waypoints, "midpoints": midpoints, "samples_per_iteration": int(samples[3].shape[1]),
        "workers": workers, "chunk": chunk, "structured": structured,
        "plans_per_second": batch / total,
        "ms_per_plan": 1e3 * total / batch, "plans_per_second_one_process": one_process,
        "worker_speedup": batch / total / one_process, "compile_seconds": compile_s,
        "worker_compile_seconds": workers_compile_s,
        "stage_ms_per_plan_per_iteration": {k: 1e3 * v[1] / n_stage for k, v in stages.items()},
        "peak_rss_mb": _peak_rss_mb(),
        "worker_peak_rss_mb": worker_rss,  # the largest worker's
        "anchor": "paper: 6.87 ms per plan (146 plans/s) on one i7-11700K core",
    }
