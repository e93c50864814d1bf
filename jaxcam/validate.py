"""Dense whole-body motion of a plan and its multi-body validation (Fig. 4).

The planned task trajectory (CoM from the closed form, feet from the swing
waypoints W, base and free joints) is tracked by IK at every sample of a
dense grid (1 kHz by default), each solve warm-started from the previous
sample. The base's orientation and the free joints are Section III's, or,
where the model's ``upper`` is set (:func:`jaxcam.planner.planner_model`'s
``upper_body="momentum"``), they move so that the upper body holds the
momentum (:mod:`jaxcam.upper_body`, on the full model). From q, q_dot,
q_ddot: the CAM rate of the multi-body model
(A_l q_ddot + A_l_dot q_dot), and with the CoM acceleration the CoP of
eq. (6) on the contact plane. The metrics of Section VI / Fig. 4:
CoP error p_mb - p over single support (mean of |error| and max, x and y),
the CoP's margin to the stance sole's edges, max |q_dot| / q_dot_max and
|q_ddot| / q_ddot_max per leg joint, IK residual. From the inverse dynamics
of the full model with the contact wrenches the plan implies
(:func:`motion_dynamics`): max |tau| / tau_max over the motors, the soles'
friction ratio |f_xy| / (mu f_z) and the least normal force of a loaded sole.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import dcm, dynamics, gait, kinematics as kin, planner, upper_body
from jaxcam.planner import CAMPlan, PlannerModel, cop_on_contact_plane, dynamics_along
from jaxcam.rotations import rz
from jaxcam.solvers import Status


class DenseMotion(NamedTuple):
    t: jax.Array  # (N,)
    qpos: jax.Array  # (N, nq) the full model's MuJoCo layout
    qvel: jax.Array  # (N, nv)
    qacc: jax.Array  # (N, nv)
    support: jax.Array  # (N,) 0 double, 1 left, 2 right, 3 flight
    com: jax.Array  # (N, 3) planned (= realised) CoM
    com_acc: jax.Array
    cop_ref: jax.Array  # (N, 3) desired CoP p(t)
    ecmp_ref: jax.Array  # (N, 3) eCMP, linear between waypoints
    cop: jax.Array  # (N, 3) multi-body CoP, eq. (6)
    cam: jax.Array  # (N, 3)
    cam_rate: jax.Array  # (N, 3)
    ik_residual: jax.Array  # (N,)
    ik_converged: jax.Array
    stance: jax.Array  # (N,) int: the stance foothold (footsteps' pos index) in single support, 0 elsewhere


def interval_times(t_w: jax.Array, per_interval: int) -> jax.Array:
    """(n_intervals per_interval + 1,) times: each waypoint interval split into
    ``per_interval`` equal parts (a fixed count for any timing, so gaits of
    different durations batch; 1 kHz needs :func:`jaxcam.dcm.dense_times`)."""
    s = jnp.arange(per_interval, dtype=t_w.dtype) / per_interval
    inner = (t_w[:-1, None] + s[None, :] * (t_w[1:] - t_w[:-1])[:, None]).reshape(-1)
    return jnp.concatenate([inner, t_w[-1:]])


def dense_motion(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, cp: CAMPlan,
                 times: jax.Array, give_up: bool = False, active: jax.Array | None = None) -> DenseMotion:
    """IK tracking of the planned task trajectory at ``times`` (a scan, warm starts).
    ``give_up`` (static): a plan whose waypoints the IK did not reach gets no
    dense IK, and the motion stops solving at its first unreachable sample
    (:func:`jaxcam.planner.dynamics_along`'s ``alive``): either way the motion is
    IK-unreachable, and the rest of it would hold a vmapped batch's IK loops
    at their cap (the sweep's chunks). ``active`` False (with ``give_up``): no
    IK at all (a batch member whose motion the caller discards)."""
    return dense_motion_at(model, p, st, cp.plan, cp.W, cp.dyn.q, cp.dyn.ik_converged, times, give_up, active)


def dense_motion_at(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, plan: dcm.DCMPlan,
                    W: jax.Array, q_w: jax.Array, reached: jax.Array, times: jax.Array, give_up: bool = False,
                    active: jax.Array | None = None) -> DenseMotion:
    """:func:`dense_motion` from the plan's parts that it reads: the DCM plan,
    the swing ``W``, the waypoints' IK configurations ``q_w`` and whether
    each was ``reached`` (what reads no method: the sweep's shared program)."""
    alive = jnp.all(reached) & (True if active is None else active) if give_up else None
    return dense_motion_of(model, p, st, plan, W, q_w[0], times, alive)


def dense_motion_of(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, plan: dcm.DCMPlan,
                    W: jax.Array, q0: jax.Array, times: jax.Array, alive=None) -> DenseMotion:
    """:func:`dense_motion` for any DCM plan and swing waypoints (one iteration's)."""
    c = dcm.evaluate(plan, times)

    if model.upper is None:  # Section III's upper body: the reduced model
        q, qd, qdd, cam, cam_rate, res, ok = dynamics_along(
            model, p, st, W, c.x, c.xd, c.xdd, times, q0,
            keep=lambda wd: (wd.q, wd.qd, wd.qdd, wd.cam, wd.cam_rate, wd.ik_residual, wd.ik_converged), alive=alive)
        q, qd, qdd = model.full_qpos(q), model.full_qvel(qd), model.full_qvel(qdd)
    else:  # the upper body holds the momentum: the full model, from the nominal posture
        ms = upper_body.momentum_motion(model.upper.model, model.upper.settings, p, st, plan, W, times, alive)
        q, qd, qdd, cam, cam_rate, res, ok = ms.q, ms.qd, ms.qdd, ms.cam, ms.cam_rate, ms.ik_residual, ms.ik_converged
    # a sample's support and its stance foothold from one segment index (a sample at a
    # phase boundary then has the sole its support names, whatever the rounding)
    seg = dcm.segment_index(plan.t, times)
    support = jnp.asarray(gait.support_of_segments(st))[seg]
    stance = jnp.asarray(gait.stance_of_segments(st))[seg]
    cop_ref = dcm.linear_between(plan.t, plan.P, times)
    z0 = cop_ref[:, 2]
    f = model.mass * (c.xdd + jnp.array([0.0, 0.0, gait.GRAVITY]))  # eq. (5): m (x_ddot - g)
    cop = cop_on_contact_plane(c.x, f, cam_rate, z0, cop_ref)
    # the whole-body motion in the full model's MuJoCo layout
    ecmp_ref = dcm.linear_between(plan.t, plan.E, times)
    return DenseMotion(times, q, qd, qdd, support, c.x, c.xdd, cop_ref, ecmp_ref, cop, cam, cam_rate, res, ok, stance)


class MotionDynamics(NamedTuple):
    """The dense motion's joint torques and contact wrenches (:mod:`jaxcam.dynamics`)."""

    tau: jax.Array  # (N, nv) generalised forces of the full model; the six base rows are the residual
    wrench: dynamics.ContactWrenches  # (N, 2, ...) the soles' wrenches, left first
    friction: jax.Array  # (N, 2) |f_xy| / (mu f_z) of each loaded sole
    sole_pos: jax.Array  # (N, 2, 3) the sole sites' positions, left first
    sole_rot: jax.Array  # (N, 2, 3, 3) their orientations (x along the sole, z its normal)


def motion_dynamics(model: PlannerModel, m: DenseMotion) -> MotionDynamics:
    """Inverse dynamics of the full model along the dense motion with the contact
    wrenches the plan implies: the centroidal wrench (the planned CoM acceleration,
    the multi-body CAM rate, the CoP of eq. 6) on the stance sole, split between
    the soles in double support (:func:`jaxcam.dynamics.contact_wrenches`)."""
    tree = model.full_tree
    sites = np.asarray(model.sole_sites_full, dtype=int)
    bodies = tuple(tree.site_body[i] for i in sites)
    g = jnp.array([0.0, 0.0, gait.GRAVITY])

    def one(q, v, a, support, x, xdd, cam_rate, cop):
        fr = kin.forward_kinematics(tree, q)
        R = fr.site_xmat[sites]
        yaw = jnp.arctan2(R[:, 1, 0], R[:, 0, 0])  # the sole rectangles' x axes
        w = dynamics.contact_wrenches(support, x, model.mass * (xdd + g), cam_rate, cop, fr.site_xpos[sites], yaw,
                                      model.sole_half)
        ext = dynamics.ExternalWrenches(bodies, w.cop, w.force, w.moment)
        tau = dynamics.inverse_dynamics_from_frames(tree, fr, v, a, ext)
        return tau, w, dynamics.friction_ratio(w, model.mu), fr.site_xpos[sites], R

    return MotionDynamics(*jax.vmap(one)(m.qpos, m.qvel, m.qacc, m.support, m.com, m.com_acc, m.cam_rate, m.cop))


def stance_sole(p: gait.GaitParams, st: gait.GaitStructure, stance: jax.Array):
    """Centre (N, 3) and yaw (N,) of the stance sole, the foothold the CoP must
    stay on in single support, of the samples' ``stance`` indices
    (:attr:`DenseMotion.stance`)."""
    fs = gait.footsteps(p, st)
    return fs.pos[stance], fs.yaw[stance]


def cop_in_stance_sole(p: gait.GaitParams, st: gait.GaitStructure, m: DenseMotion) -> jax.Array:
    """(N, 2) the multi-body CoP in the stance sole's frame (along it, across it)
    at each dense sample (meaningful in single support)."""
    centre, yaw = stance_sole(p, st, m.stance)
    return jnp.einsum("nji,nj->ni", jax.vmap(rz)(yaw)[:, :2, :2], m.cop[:, :2] - centre[:, :2])


def sole_clearance(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, m: DenseMotion,
                   md: MotionDynamics) -> jax.Array:
    """(n_steps,) over each swing (lift-off to touch-down, flights included),
    the height of the swinging sole's lowest corner above the floor under it
    (the lower of the two footholds it leaves and lands on, the swing QP's
    floor): 0 at lift-off and touch-down, negative where the sole would
    enter the ground. The swing QP holds the sole's centre above the floor
    at its samples; a corner dips lower where the sole rolls or pitches,
    and between the samples the quintic may dip too."""
    starts, durations, right = planner.swing_phases(p, st)
    inside = (m.t[None] >= starts[:, None]) & (m.t[None] <= starts[:, None] + durations[:, None])  # (n_steps, N)
    floor = planner.swing_floor(p, st)
    hx, hy = model.sole_half[:, 0], model.sole_half[:, 1]  # (2,)
    sx = jnp.asarray([1.0, 1.0, -1.0, -1.0])
    sy = jnp.asarray([1.0, -1.0, 1.0, -1.0])
    corners = (sx[None, :, None] * hx[:, None, None] * md.sole_rot[:, :, None, :, 0]
               + sy[None, :, None] * hy[:, None, None] * md.sole_rot[:, :, None, :, 1])  # (N, 2, 4, 3)
    low = jnp.min(md.sole_pos[:, :, 2, None] + corners[..., 2], axis=2)  # (N, 2)
    z = low[:, right.astype(int)].T  # (n_steps, N) the swinging sole's
    return jnp.min(jnp.where(inside, z - floor[:, None], jnp.inf), axis=1)


def flight_unreached(st: gait.GaitStructure, m: DenseMotion, reached_w: jax.Array) -> jax.Array:
    """Whether the first sample the IK could not reach is in a flight (take-off
    to touch-down): the waypoints' first (``reached_w``, (n_w,)), else the
    dense motion's. A run's legs reach the floor from a CoM that the
    flight has lifted; at the touch-down they are the most extended."""
    free = jnp.asarray(gait.waypoint_rules(st)[0] == gait.WAYPOINT_FREE)
    in_flight = m.support == gait.SUPPORT_FLIGHT

    def first_is(ok, where):
        return jnp.any(~ok) & where[jnp.argmax(~ok)]

    return jnp.where(jnp.all(reached_w), first_is(m.ik_converged, in_flight), first_is(reached_w, free))


def finite_dynamics(md: MotionDynamics) -> jax.Array:
    """(N,) the samples whose joint torques and contact forces are finite (the
    others: a motion the IK lost, whose warm starts diverged)."""
    return jnp.all(jnp.isfinite(md.tau), axis=1) & jnp.all(jnp.isfinite(md.wrench.force), axis=(1, 2))


def worst(x: jax.Array) -> jax.Array:
    """The largest of ``x``, a NaN (a sample the IK gave up on, whose warm start
    diverged) counted as +inf: XLA:CPU's max reductions do not promise to
    propagate NaN, and two programs computing the same maximum gave 2e16 and
    -inf."""
    return jnp.max(jnp.where(jnp.isnan(x), jnp.inf, x))


def metrics(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, m: DenseMotion,
            sole_half: np.ndarray) -> dict[str, jax.Array]:
    """Fig. 4 numbers over single support, plus limits and IK (jittable)."""
    ss = (m.support == gait.SUPPORT_LEFT) | (m.support == gait.SUPPORT_RIGHT)
    w = ss.astype(m.t.dtype)
    n = jnp.maximum(w.sum(), 1.0)
    err = jnp.abs(m.cop[:, :2] - m.cop_ref[:, :2])
    margin = jnp.min(jnp.asarray(sole_half)[None] - jnp.abs(cop_in_stance_sole(p, st, m)), axis=1)
    legs = model.leg_dofs_full
    qd_ratio = jnp.max(jnp.abs(m.qvel[:, legs]) / model.qd_max[None], axis=0)
    qdd_ratio = jnp.max(jnp.abs(m.qacc[:, legs]) / model.qdd_max[None], axis=0)
    md = motion_dynamics(model, m)
    # over the samples where the motion is finite: a failed motion (IK diverged) keeps
    # finite margins, its reason code says it failed, and no NaN reaches a reduction
    ok = finite_dynamics(md)
    tau_ratio = jnp.max(jnp.where(ok[:, None], jnp.abs(md.tau[:, 6:]) / model.tau_max[None, 6:], 0.0), axis=0)
    loaded = jnp.any(md.wrench.share > 0.0, axis=1) & ok
    return {
        "torque_ratio_max": jnp.max(tau_ratio),  # every motor
        "torque_ratio_per_joint": tau_ratio[legs - 6],
        "friction_ratio_max": jnp.max(jnp.where(ok[:, None], md.friction, 0.0)),
        # the centroidal wrench's normal force where a sole is loaded (each sole carries
        # a share of it, so each is pushed whenever this is positive)
        "normal_force_min": jnp.min(jnp.where(loaded, jnp.sum(md.wrench.force[:, :, 2], axis=1), jnp.inf)),
        "base_wrench_residual": jnp.max(jnp.where(ok[:, None], jnp.abs(md.tau[:, :6]), 0.0)),
        "cop_err_mean_x": jnp.sum(w * err[:, 0]) / n,
        "cop_err_mean_y": jnp.sum(w * err[:, 1]) / n,
        "cop_err_max_x": jnp.max(jnp.where(ss, err[:, 0], 0.0)),
        "cop_err_max_y": jnp.max(jnp.where(ss, err[:, 1], 0.0)),
        "cop_margin_min": jnp.min(jnp.where(ss, margin, jnp.inf)),
        "qdot_ratio_max": jnp.max(qd_ratio),
        "qddot_ratio_max": jnp.max(qdd_ratio),
        "qdot_ratio_per_joint": qd_ratio,
        "qddot_ratio_per_joint": qdd_ratio,
        "sole_clearance_min": jnp.min(jnp.where(jnp.all(ok), sole_clearance(model, p, st, m, md), jnp.inf)),
        "ik_residual_max": worst(m.ik_residual),
        "ik_converged": jnp.all(m.ik_converged),
    }


# --- the limits held at every sample -----------------------------------------------

LIMIT_SAFETY = 0.99
"""A phase whose swing overshoots a limit between the QP's samples is planned
again with that joint's bound times ``LIMIT_SAFETY / overshoot``."""


def limit_overshoot(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, m: DenseMotion,
                    s: planner.PlannerSettings) -> jax.Array:
    """(n_steps, 2, n_leg): over each swing phase's dense samples, the peak |q_dot|
    (row 0) and |q_ddot| (row 1) of each joint of the swing leg, over its limit
    (the robot's, times ``qd_scale`` / ``qdd_scale``): above 1 where the motion
    breaks a limit that the swing QP of that phase held at its samples only."""
    starts, durations, right = planner.swing_phases(p, st)
    inside = (m.t[None] >= starts[:, None]) & (m.t[None] <= starts[:, None] + durations[:, None])  # (n_steps, N)
    n_leg = model.leg_dofs.shape[0] // 2
    side = right.astype(int)
    dofs = model.leg_dofs_full.reshape(2, n_leg)[side]  # (n_steps, n_leg) static
    lim = jnp.stack([model.qd_max.reshape(2, n_leg)[side] * s.qd_scale,
                     model.qdd_max.reshape(2, n_leg)[side] * s.qdd_scale], axis=1)  # (n_steps, 2, n_leg)

    def peak(x):  # (N, nv) -> (n_steps, n_leg)
        v = jnp.abs(jnp.moveaxis(x[:, dofs], 0, 1))  # (n_steps, N, n_leg)
        return jnp.max(jnp.where(inside[..., None], v, 0.0), axis=1)

    return jnp.stack([peak(m.qvel), peak(m.qacc)], axis=1) / lim


class LimitRounds(NamedTuple):
    """The state of :func:`plan_within_limits`' rounds (batched like the gaits)."""

    r: jax.Array  # rounds done
    start: planner.PlanStart  # where the next round starts
    scale: jax.Array  # (..., n_steps, 2, n_leg) the factors on the swing QPs' joint bounds
    cp: CAMPlan  # the plan so far
    m: DenseMotion  # its dense motion
    need: jax.Array  # (...) bool: the next round plans this gait again
    its: jax.Array  # Algorithm 1 iterations over all rounds


ROUNDS = 2
"""Limit rounds after the first, at most (:func:`plan_within_limits`)."""


def unit_scale(model: PlannerModel, st: gait.GaitStructure, start: planner.PlanStart) -> jax.Array:
    """(..., n_steps, 2, n_leg) ones, batched like ``start``: the swing QPs'
    joint bounds as the robot's (the first round's)."""
    n_leg = model.leg_dofs.shape[0] // 2
    return jnp.ones(start.delta_e_xy.shape[:-2] + (st.n_steps, 2, n_leg), start.W.dtype)


def first_round(start: planner.PlanStart, scale: jax.Array, cp0: CAMPlan, m0: DenseMotion) -> LimitRounds:
    """The rounds' state before the first: every gait to plan, its bounds
    ``scale`` (:func:`unit_scale`); ``cp0``, ``m0`` anything shaped as a
    round's plan and motion."""
    need = jnp.ones(scale.shape[:-3], bool)
    return LimitRounds(jnp.zeros((), jnp.int32), start, scale, cp0, m0, need, jnp.zeros(need.shape, jnp.int32))


def round_update(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, s: planner.PlannerSettings,
                 c: LimitRounds, cp_n: CAMPlan, m_n: DenseMotion, rounds: int, batched: bool) -> LimitRounds:
    """One round of :func:`plan_within_limits` after its plan ``cp_n`` and dense
    motion ``m_n``: the gaits planned keep them; where a gait's QPs solved and
    its motion overshoots a limit between their samples, the offending phase
    and joint get their bound scaled by ``LIMIT_SAFETY / overshoot`` and the
    gait is planned again (``rounds`` more rounds at most)."""
    vm = jax.vmap if batched else (lambda f: f)

    def pick(take, a, b):
        return jax.tree_util.tree_map(lambda x, y: jnp.where(take.reshape(take.shape + (1,) * (x.ndim - take.ndim)),
                                                             x, y), a, b)

    cp, m = pick(c.need, (cp_n, m_n), (c.cp, c.m))
    its = c.its + jnp.where(c.need, cp_n.iterations, 0)
    over = vm(lambda p, m: limit_overshoot(model, p, st, m, s))(p, m)
    solved = jnp.all(cp.qp_status == Status.SOLVED, axis=-1)
    need = jnp.any(over > 1.0, axis=(-3, -2, -1)) & solved & (c.r < rounds)
    bad = (over > 1.0) & need[..., None, None, None]
    scale = jnp.where(bad, c.scale * LIMIT_SAFETY / jnp.where(bad, over, 1.0), c.scale)
    return LimitRounds(c.r + 1, planner.PlanStart.of(cp), scale, cp, m, need, its)


def run_rounds(plan, dense, update, c0: LimitRounds, check, on_host: bool = False) -> LimitRounds:
    """The rounds of :func:`plan_within_limits` from ``c0`` while a gait needs one:
    ``plan(scale, start, need, check) -> cp`` the round's plans (``check``: the
    first round's, :func:`jaxcam.planner.plan_cam`'s ``check_start``; False
    after), ``dense(cp, need) -> m`` their dense motion, ``update(c, cp, m)``
    (:func:`round_update`). ``on_host``: a Python loop over the three (the
    sweep's, each its own stored executable), else a ``lax.while_loop``."""
    def body(c, first):
        cp = plan(c.scale, c.start, c.need, check & first)
        return update(c, cp, dense(cp, c.need))

    if not on_host:
        return jax.lax.while_loop(lambda c: jnp.any(c.need), lambda c: body(c, c.r == 0), c0)
    c, first = c0, True
    while np.any(np.asarray(c.need)):
        c, first = body(c, first), False
    return c


def round_plan(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, method: str,
               s: planner.PlannerSettings, max_iter: int, scale: jax.Array, start: planner.PlanStart,
               active: jax.Array | None, check: jax.Array | bool, midpoints: bool = True,
               give_up: bool = False) -> CAMPlan:
    """One round's plan of :func:`plan_within_limits` for one gait: Algorithm 1
    with the swing QPs' joint bounds scaled by ``scale``, from ``start``
    (:func:`jaxcam.planner.plan_cam`; ``active``, ``check``: its ``active``
    and ``check_start``)."""
    return planner.plan_cam(model, p, st, method=method, settings=s, max_iter=max_iter, midpoints=midpoints,
                            limit_scale=scale, start=start, give_up=give_up, active=active, check_start=check)


def plan_within_limits(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, method: str,
                       s: planner.PlannerSettings, max_iter: int, times_of, midpoints: bool = True,
                       batched: bool = False, rounds: int = ROUNDS,
                       start: planner.PlanStart | None = None, give_up: bool = False,
                       check_start: jax.Array | bool = True) -> tuple[CAMPlan, DenseMotion]:
    """Algorithm 1 and its dense motion at ``times_of(p, cp)``, with the joint limits
    held at every dense sample, not only at the swing QP's.

    The QP meets the limits at its samples; between them a swing may overshoot
    (:func:`limit_overshoot`). Where a gait's QPs solved and its motion
    overshoots, each offending phase and joint gets its bound scaled by
    ``LIMIT_SAFETY / overshoot`` and the gait is planned again from its
    converged plan (``rounds`` times at most; ``iterations`` counts them all;
    :func:`round_update`). One ``while_loop`` holds the plan (traced once;
    :func:`run_rounds`); ``batched``: ``p`` has a leading batch axis (the
    sweep's chunks), and a further round runs only when some member needs it.
    ``start``: where the first round starts
    (:class:`jaxcam.planner.PlanStart`, batched with ``p``; default the cold
    start), the later rounds from the last round's plan; ``check_start``
    (traced, batched with ``p``): the first round checks that the gait's
    iteration 0 is reachable (:func:`jaxcam.planner.plan_cam`), the later
    ones need not (their start is a plan of this gait that was). ``give_up``: the final
    plan's and the dense motion's IK stop at their first unreachable sample
    (:func:`jaxcam.planner.plan_cam`, :func:`dense_motion`; the sweep's)."""
    vm = jax.vmap if batched else (lambda f: f)

    # batched with give_up (the sweep's chunks): a member that a round does not
    # re-plan is inactive in it (plan_cam's ``active``), so it holds no one's loops
    skip = batched and give_up

    if start is None:  # cold: iteration 0 is where it starts, nothing to check
        start, check_start = vm(lambda p: planner.PlanStart.cold(model, p, st, midpoints=midpoints))(p), False
    checks = check_start is not False  # static: no check is compiled where none can be asked

    def plan_round(p, scale, start, need, check):
        return round_plan(model, p, st, method, s, max_iter, scale, start, need if skip else None,
                          check if checks else False, midpoints, give_up)

    def dense_round(p, cp, need):
        return dense_motion(model, p, st, cp, times_of(p, cp), give_up, need if skip else None)

    # jitted: traced once, for the rounds' initial shapes and in their body
    planned, densed = jax.jit(vm(plan_round)), jax.jit(vm(dense_round))
    ones = unit_scale(model, st, start)
    need0 = jnp.ones(ones.shape[:-3], bool)
    check0 = jnp.broadcast_to(jnp.asarray(check_start), need0.shape)
    if method not in ("swing", "cam"):  # no swing QP: nothing to hold
        cp = planned(p, ones, start, need0, check0)
        return cp, densed(p, cp, need0)

    cp_shapes = jax.eval_shape(planned, p, ones, start, need0, check0)
    m_shapes = jax.eval_shape(densed, p, cp_shapes, need0)
    zeros = lambda t: jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), t)  # noqa: E731
    c = run_rounds(lambda scale, start, need, check: planned(p, scale, start, need, check),
                   lambda cp, need: densed(p, cp, need),
                   lambda c, cp, m: round_update(model, p, st, s, c, cp, m, rounds, batched),
                   first_round(start, ones, zeros(cp_shapes), zeros(m_shapes)), check0)
    return c.cp._replace(iterations=c.its), c.m
