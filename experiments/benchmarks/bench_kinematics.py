"""Benchmark: poses, task Jacobians, A_G and their time derivatives per configuration.

The set per configuration (jaxcam.centroidal.task_terms): body/site poses, CoM,
CoM Jacobian, base and both sole 6D Jacobians, A_G, and the time derivatives
of all Jacobians and of A_G. Anchor: MuJoCo C in a Python loop in the same
process computing poses (mj_kinematics, mj_comPos), the same Jacobians
(mj_jacSubtreeCom, mj_jacBody, mj_jacSite x2), mj_comVel (cdof_dot, MuJoCo's
basis for Jdot v) and mj_subtreeVel (centroidal momentum h = A_G v: MuJoCo has
no A_G routine, so its anchor computes less than we do).

    python experiments/benchmarks/bench_kinematics.py [--robot talos] [--batches 1 64 1024 8192]

Reports compile time apart from steady state (best of --repeats, outputs
block_until_ready), microseconds per configuration and configurations/s.
XLA on CPU runs one jitted computation on one core, so these are per-core.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import jaxcam
from jaxcam import centroidal as C


def mujoco_loop(robot, Q, V):
    m = robot.mj_model
    d = mujoco.MjData(m)
    sites = [robot.site_id("left_sole"), robot.site_id("right_sole")]
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    t = time.perf_counter()
    for q, v in zip(Q, V):
        d.qpos[:] = q
        d.qvel[:] = v
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSubtreeCom(m, d, jp, 1)
        mujoco.mj_jacBody(m, d, jp, jr, 1)
        for s in sites:
            mujoco.mj_jacSite(m, d, jp, jr, s)
        mujoco.mj_comVel(m, d)
        mujoco.mj_subtreeVel(m, d)
    return (time.perf_counter() - t) / len(Q)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot", default="talos")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 8192])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    robot = jaxcam.load_robot(args.robot)
    sites = (robot.site_id("left_sole"), robot.site_id("right_sole"))
    rng = np.random.default_rng(0)
    rows = []
    n_mj = 2000
    Qm = np.tile(robot.q_nominal, (n_mj, 1))
    Qm[:, 7:] += rng.normal(0, 0.2, (n_mj, robot.nq - 7))
    Vm = rng.normal(size=(n_mj, robot.nv))
    mj_s = min(mujoco_loop(robot, Qm, Vm) for _ in range(3))
    for B in args.batches:
        f = jax.jit(jax.vmap(lambda q, v: C.task_terms(robot.kin, q, v, sites)))
        Q = np.tile(robot.q_nominal, (B, 1))
        Q[:, 7:] += rng.normal(0, 0.2, (B, robot.nq - 7))
        Q, V = jnp.asarray(Q), jnp.asarray(rng.normal(size=(B, robot.nv)))
        t = time.perf_counter()
        jax.block_until_ready(f(Q, V))
        compile_s = time.perf_counter() - t
        best = np.inf
        reps = max(args.repeats, int(2000 // B))
        for _ in range(reps):
            t = time.perf_counter()
            jax.block_until_ready(f(Q, V))
            best = min(best, time.perf_counter() - t)
        us = best / B * 1e6
        rows.append(
            {
                "robot": robot.name,
                "batch": B,
                "compile_s": round(compile_s, 3),
                "us_per_config": round(us, 2),
                "configs_per_s": round(B / best),
                "mujoco_loop_us_per_config": round(mj_s * 1e6, 2),
                "speedup_vs_mujoco_loop": round(mj_s * 1e6 / us, 2),
            }
        )
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if args.json:
        print(json.dumps({"rows": rows, "peak_rss_mb": round(peak_mb)}, indent=2))
        return
    print(f"{'robot':6s} {'batch':>6s} {'compile s':>9s} {'us/config':>10s} {'configs/s':>10s} {'MuJoCo C loop us':>16s} {'ratio':>6s}")
    for r in rows:
        print(
            f"{r['robot']:6s} {r['batch']:6d} {r['compile_s']:9.2f} {r['us_per_config']:10.2f} "
            f"{r['configs_per_s']:10d} {r['mujoco_loop_us_per_config']:16.2f} {r['speedup_vs_mujoco_loop']:6.2f}"
        )
    print(f"peak RSS {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
