"""Benchmark: MJX rollouts on CPU against MuJoCo C, same model, same controller.

    python experiments/benchmarks/bench_mjx.py [--batches 1 16 64] [--steps 500] [--plan results/plan.npz]

The reference is a standing Talos (or a plan.npz's walk with --plan), at the
rollout's physics step (2 ms), with jaxcam's controller (joint PD plus the
contact-consistent feed-forward). MJX: one jit(vmap) per batch size; compile
time apart (lower + compile), then the best of 3 steady-state runs with
block_until_ready; env-steps/s = batch x steps / seconds. The baseline in the
same process: MuJoCo C mj_step on the same MjModel (same solver options),
stepping one rollout with the same controller in NumPy, and mj_step alone.
Prints one JSON object (also --out).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import jax
import mujoco
import numpy as np

import jaxcam
from jaxcam import rollout as ro


def c_rollout(rm: ro.RolloutModel, ref: ro.Reference, s: ro.RolloutSettings, controller: bool = True) -> float:
    """Seconds for one MuJoCo C rollout of ``ref`` (the controller in NumPy, or zero torque)."""
    m = rm.mj_model
    d = mujoco.MjData(m)
    Q, V, T = (np.asarray(a) for a in (ref.qpos, ref.qvel, ref.tau_ff))
    d.qpos[:], d.qvel[:] = Q[0], V[0]
    mujoco.mj_forward(m, d)
    kp = np.where(rm.act_is_leg, s.kp_leg, s.kp)
    kd = np.where(rm.act_is_leg, s.kd_leg, s.kd)
    t0 = time.perf_counter()
    for k in range(Q.shape[0]):
        if controller:
            u = T[k] + kp * (Q[k, rm.act_qpos] - d.qpos[rm.act_qpos]) + kd * (V[k, rm.act_dof] - d.qvel[rm.act_dof])
            d.ctrl[:] = np.clip(u, rm.ctrl_lo, rm.ctrl_hi)
        mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 64])
    ap.add_argument("--steps", type=int, default=500, help="physics steps per rollout (standing reference)")
    ap.add_argument("--plan", help="roll out this plan.npz instead of standing")
    ap.add_argument("--dt", type=float, default=0.002)
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args()

    robot = jaxcam.load_robot("talos")
    rm = ro.rollout_model(robot.mj_model, robot.leg_dof_idx, dt=args.dt)
    if args.plan:
        ref = ro.reference_from_plan(rm, dict(np.load(args.plan)))
    else:
        ref = ro.standing_reference(rm, robot.q_nominal, args.steps)
    n = int(ref.qpos.shape[0])
    s = ro.RolloutSettings()
    rows = []
    for b in args.batches:
        fn = ro.batch_rollout_fn(rm)
        refs = ro.stack_references([ref] * b)
        t0 = time.perf_counter()
        exe = fn.lower(s, refs).compile()
        compile_s = time.perf_counter() - t0
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(exe(s, refs))
            best = min(best, time.perf_counter() - t0)
        rows.append({"batch": b, "compile_seconds": compile_s, "seconds": best, "env_steps_per_second": b * n / best})
        print(json.dumps(rows[-1]), flush=True)
    c_ctrl = min(c_rollout(rm, ref, s) for _ in range(3))
    c_phys = min(c_rollout(rm, ref, s, controller=False) for _ in range(3))
    c_rate = n / c_ctrl
    for r in rows:
        r["ratio_to_mujoco_c"] = r["env_steps_per_second"] / c_rate
    out = {
        "model": "talos", "dt": args.dt, "steps_per_rollout": n, "reference": args.plan or "standing",
        "solver_iterations": int(rm.mj_model.opt.iterations), "ls_iterations": int(rm.mj_model.opt.ls_iterations),
        "mjx": rows,
        "mujoco_c_steps_per_second_with_controller": c_rate,
        "mujoco_c_steps_per_second_physics_only": n / c_phys,
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        "devices": str(jax.devices()),
    }
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
