"""One gait, end to end: Algorithm 1, the dense whole-body motion, the metrics, plan.npz.

Host-side glue used by ``jaxcam plan`` (and the tests): it compiles once per
(robot, gait structure, method), times compile and the planning apart, and
writes the results in the documented plan.npz layout.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import dcm, gait, planner, validate
from jaxcam.cache import load_or_compile, tree_digest


class PlanOutput(NamedTuple):
    cam_plan: planner.CAMPlan
    motion: validate.DenseMotion
    metrics: dict
    cam_ref: np.ndarray  # (N, 3) line 22: Hermite CAM reference, z zeroed
    compile_seconds: float
    plan_seconds: float
    W_default: np.ndarray  # (n_steps, 3 n_sw, 6) Section III swing (Fig. 8's comparison)
    t_ss: float


def sole_half_sizes(robot) -> np.ndarray:
    """(2,) half length and half width of the sole (both feet share one size)."""
    left = [f for f in robot.feet if f.side == "left"][0]
    return np.asarray(left.half_size, dtype=float)


def hermite_cam(t_w, L, Ld, tq):
    """Line 22: cubic Hermite CAM reference through (L, L_dot) at the waypoints; z set to zero."""
    i = dcm.segment_index(t_w, tq)
    T = t_w[i + 1] - t_w[i]
    s = ((tq - t_w[i]) / jnp.where(T > 0, T, 1.0))[:, None]
    T = T[:, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    out = h00 * L[i] + h10 * T * Ld[i] + h01 * L[i + 1] + h11 * T * Ld[i + 1]
    return out.at[:, 2].set(0.0)


def per_iteration_cop(robot, st, p, out: "PlanOutput", rate_hz: float = 1000.0) -> dict:
    """Fig. 3 and 4 per iteration: the offsets and the dense multi-body CoP error of
    iteration 0 (the baseline) to the last, each validated at 1 kHz (vmapped),
    with the upper body ``out``'s motion had."""
    model = planner.planner_model(robot, structured=False, upper_body=out.metrics.get("upper_body", "fixed"))
    cp = out.cam_plan
    n = int(cp.iterations)
    times = jnp.asarray(dcm.dense_times(p, st, rate_hz))
    W0 = jnp.asarray(out.W_default)
    deltas = jnp.concatenate([jnp.zeros((1,) + cp.delta_e_xy.shape), cp.delta_history[:n]])
    Ws = jnp.concatenate([W0[None], cp.W_history[:n]])

    @jax.jit
    def errs(deltas, Ws):
        def one(d, W):
            m = validate.dense_motion_of(model, p, st, dcm.plan_dcm(p, st, d), W, cp.dyn.q[0], times)
            ss = (m.support == gait.SUPPORT_LEFT) | (m.support == gait.SUPPORT_RIGHT)
            e = m.cop[:, :2] - m.cop_ref[:, :2]
            return jnp.where(ss[:, None], e, jnp.nan)
        return jax.lax.map(lambda a: one(*a), (deltas, Ws))

    e = np.asarray(errs(deltas, Ws))
    return {"delta_ecmp_per_iteration": np.asarray(deltas), "cop_err_per_iteration": e,
            "cop_err_mean_per_iteration": np.nanmean(np.abs(e), axis=1)}


def run_plan(robot, st: gait.GaitStructure, p: gait.GaitParams, method: str = "cam", max_iter: int = 5,
             settings: planner.PlannerSettings | None = None, rate_hz: float = 1000.0,
             midpoints: bool = True, upper_body: str = "fixed") -> PlanOutput:
    """Algorithm 1 on one gait with its limits held at every 1 kHz sample, the
    dense motion (its upper body :data:`jaxcam.planner.UPPER_BODY`), the metrics."""
    model = planner.planner_model(robot, structured=False, upper_body=upper_body)  # one plan at a time: latency
    half = sole_half_sizes(robot)
    times = jnp.asarray(dcm.dense_times(p, st, rate_hz))
    s = planner.PlannerSettings() if settings is None else settings

    def full(p, s):  # the limits held at every 1 kHz sample
        cp, m = validate.plan_within_limits(model, p, st, method, s, max_iter, lambda p, cp: times, midpoints)
        metrics = validate.metrics(model, p, st, m, half)
        cam_ref = hermite_cam(cp.plan.t, cp.dyn.cam, cp.dyn.cam_rate, times)
        return cp, m, metrics, cam_ref

    # what `full` closes over, the key of its stored executable (jaxcam.cache.load_or_compile)
    key = repr(("run_plan", tree_digest((model, times, half)), st, method, max_iter, midpoints))
    t0 = time.perf_counter()
    compiled, _, _ = load_or_compile(jax.jit(full), (p, s), key)
    t1 = time.perf_counter()
    cp, m, metrics, cam_ref = jax.block_until_ready(compiled(p, s))
    t2 = time.perf_counter()
    metrics = {k: np.asarray(v).tolist() for k, v in metrics.items()}
    metrics.update(
        iterations=int(cp.iterations), converged=bool(cp.converged), method=method, midpoints=midpoints,
        upper_body=upper_body,
        qp_status=np.asarray(cp.qp_status).tolist(), plan_seconds=t2 - t1, compile_seconds=t1 - t0,
    )
    W_default = np.asarray(planner.default_swing_waypoints(p, st))
    return PlanOutput(cp, m, metrics, np.asarray(cam_ref), t1 - t0, t2 - t1, W_default, float(p.t_ss))


def save_plan_npz(path: str | Path, robot, out: PlanOutput, extra: dict | None = None) -> Path:
    """plan.npz: the self-contained model, the 1 kHz whole-body motion and the references."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cp, m = out.cam_plan, out.motion
    delta = np.asarray(cp.delta)
    np.savez_compressed(
        path,
        model_xml=np.array(robot.to_xml()),
        t=np.asarray(m.t), qpos=np.asarray(m.qpos), qvel=np.asarray(m.qvel), qacc=np.asarray(m.qacc),
        support=np.asarray(m.support, dtype=np.int32),
        cop_ref=np.asarray(m.cop_ref), cop_multibody=np.asarray(m.cop), com_ref=np.asarray(m.com),
        ecmp_ref=np.asarray(m.ecmp_ref), cam_ref=out.cam_ref, cam_multibody=np.asarray(m.cam),
        cam_rate_multibody=np.asarray(m.cam_rate),
        waypoint_t=np.asarray(cp.plan.t), ecmp_waypoints=np.asarray(cp.plan.E), cop_waypoints=np.asarray(cp.plan.P),
        delta_ecmp=np.asarray(cp.delta_e_xy), swing_waypoints=np.asarray(cp.W),
        swing_waypoints_default=np.asarray(out.W_default),
        delta_ecmp_norm=delta[np.isfinite(delta)],  # |Delta E_k+1 - Delta E_k|_inf per iteration (line 21)
        leg_dofs=np.asarray(robot.leg_dof_idx).reshape(-1),
        qvel_max_legs=np.asarray(robot.qvel_max)[np.asarray(robot.leg_dof_idx).reshape(-1)],
        t_ss=np.asarray(out.t_ss), metrics_json=np.array(__import__("json").dumps(out.metrics)),
        **(extra or {}),
    )
    return path
