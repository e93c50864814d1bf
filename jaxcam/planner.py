"""Algorithm 1 (Sections III, V, VI): CAM-aware eCMP offsets and swing waypoints.

The task-space trajectory of Section III (CoM from the DCM plan, base yaw
following the feet, stance feet fixed, swing feet from quintic waypoints W,
free joints at the nominal posture); computeIKwithCMM at every eCMP waypoint
(eq. 17: IK, then q_dot and q_ddot from the square task Jacobian and its
derivative); the CAM and its rate (eqs. 19, 20); the eCMP offsets of eq. (10);
and the loop of lines 8-21 (:func:`plan_cam`) with its switches, the swing QP
of eq. (21) living in :mod:`jaxcam.swing_qp`.

A run plans the same way: each swing QP's window crosses the flights on
either side of its stance (:func:`swing_windows`), where both legs swing and
both QPs act on the same CAM; the offsets act only in contact (in flight the
eCMP is the CoM, :func:`offsets_from_cam_rate`).

Task-space vector order (rows of J, as :func:`jaxcam.solvers.ik.whole_body_residual`):
CoM (3), base angular (3), left sole linear (3) and angular (3), right sole
(6), free joints (n_f). Angular rows are world-frame angular velocities.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import dcm, gait, kinematics as kin, swing
from jaxcam.rotations import euler_angular, euler_rotation, rz as _rz
from jaxcam.centroidal import task_jacobian_rates, task_jacobians_from_frames
from jaxcam import swing_qp
from jaxcam.solvers import ADMMSettings, QPSolution, Status, ik, implicit
from jaxcam.solvers.block_inverse import BlockPattern, block_inverse
from jaxcam.solvers.fixed_point import FixedPointIteration
from jaxcam.reduced import reduced_model

if TYPE_CHECKING:  # jaxcam.upper_body imports this module
    from jaxcam import upper_body


class PlannerModel(NamedTuple):
    """What the planner needs of a robot: the tree of its reduced model (the
    free joints q_f locked at nominal, :mod:`jaxcam.reduced`; traced numbers)
    and static indices. Build with :func:`planner_model`. Planner arrays (q,
    q_dot, J, A_l) are in the reduced layout; :meth:`full_qpos` and
    :meth:`full_qvel` give the full model's MuJoCo layout."""

    tree: kin.KinTree
    spec: ik.TaskSpec
    q_nominal: jax.Array  # (nq_r,)
    sole_rot0: jax.Array  # (2, 3, 3) sole orientations at the nominal posture (yaw 0)
    base_rot0: jax.Array  # (3, 3)
    mass: jax.Array
    leg_dofs: np.ndarray  # (12,) static: left leg then right leg dof indices (reduced layout)
    qd_max: jax.Array  # (12,) joint velocity limits of the leg dofs, rad/s
    qdd_max: jax.Array  # (12,) joint acceleration limits, rad/s^2
    qpos_full_idx: np.ndarray  # (nq_r,) static: full qpos index of each reduced entry
    dof_full_idx: np.ndarray  # (nv_r,)
    q_full_nominal: jax.Array  # (nq,) the full model's nominal posture
    nv_full: int
    # the full model, for the torques of the planned motion (jaxcam.dynamics)
    full_tree: kin.KinTree
    tau_max: jax.Array  # (nv,) motor torque limits of the full model's dofs (inf on the base)
    sole_sites_full: tuple[int, int]  # static: the sole sites in the full model (left, right)
    sole_half: jax.Array  # (2, 2) half length and width of each sole (left, right)
    mu: jax.Array  # Coulomb friction coefficient, soles on the floor
    blocks: BlockPattern | None = None  # static: the block structure of J (its inverse by a Schur complement)
    # static: the dense motion's upper body (jaxcam.upper_body); None holds it (Section III)
    upper: "upper_body.UpperBody | None" = None

    def full_qpos(self, q):
        """(..., nq_r) -> (..., nq), q_f at nominal."""
        base = jnp.broadcast_to(self.q_full_nominal.astype(q.dtype), q.shape[:-1] + self.q_full_nominal.shape)
        return base.at[..., self.qpos_full_idx].set(q)

    def full_qvel(self, v):
        """(..., nv_r) -> (..., nv), q_f_dot = 0 (velocities or accelerations)."""
        return jnp.zeros(v.shape[:-1] + (self.nv_full,), v.dtype).at[..., self.dof_full_idx].set(v)

    @property
    def leg_dofs_full(self) -> np.ndarray:
        """(12,) the leg dofs in the full model's layout."""
        return self.dof_full_idx[self.leg_dofs]


UPPER_BODY = ("fixed", "momentum")
"""How the dense whole-body motion moves the base orientation and the free
joints q_f: ``fixed`` as Section III (base roll and pitch held, q_f at the
nominal posture), ``momentum`` by resolved momentum control on the CAM
(:mod:`jaxcam.upper_body`)."""


def planner_model(robot, structured: bool = True, upper_body: str = "fixed",
                  upper_settings: "upper_body.UpperBodySettings | None" = None) -> PlannerModel:
    """The planner's model of ``robot`` (a full :class:`jaxcam.Robot`): q_f locked.

    ``structured``: solve with the task Jacobian's block structure (Powell's
    dogleg IK with Schur-complement Newton steps, J^-1 by blocks,
    :mod:`jaxcam.solvers.block_inverse`), the faster for large vmaps (timing
    case, one core, one vmap of 256: 131 plans/s against 117; level in
    sub-batches of 32, 132 against 131, with no LAPACK call); False: LM on the
    normal equations and LAPACK's J^-1, the faster for one plan at a time
    (batch 1: 46 to 52 plans/s against 29 to 30: fewer, larger operations;
    the sweep's chunks of 16 also: 1.67 gaits/s against 1.49, and half the
    compile time).
    Both solve to the IK tolerance; plans agree to ~1e-9.

    ``upper_body`` (:data:`UPPER_BODY`): ``momentum`` attaches the full
    model (q_f free) on which the dense motion moves the upper body
    (:attr:`PlannerModel.upper`) with ``upper_settings`` (checked; default
    :class:`jaxcam.upper_body.UpperBodySettings`); Algorithm 1 plans on the
    reduced model either way."""
    if upper_body not in UPPER_BODY:
        raise ValueError(f"upper_body {upper_body!r}: allowed {', '.join(UPPER_BODY)}")
    red = reduced_model(robot)
    model = _model_of(robot, red.robot, red.qpos_idx, red.dof_idx, structured)
    if upper_body == "momentum":
        from jaxcam import upper_body as ub

        full = _model_of(robot, robot, np.arange(robot.nq), np.arange(robot.nv), structured)
        settings = ub.check_settings(ub.UpperBodySettings() if upper_settings is None else upper_settings)
        model = model._replace(upper=ub.UpperBody(full, settings))
    return model


def _model_of(robot, r, qpos_idx, dof_idx, structured: bool) -> PlannerModel:
    """The :class:`PlannerModel` of ``r`` (``robot`` itself, or its reduced
    model), its arrays put into ``robot``'s layout by ``qpos_idx``, ``dof_idx``."""
    spec = ik.task_spec(r)
    q0 = jnp.asarray(r.q_nominal)
    # jitted: run op by op, the kinematics compiled ~165 one-op programs (5 s in every process)
    fr = jax.jit(functools.partial(kin.forward_kinematics, r.kin))(q0)
    legs = np.asarray(r.leg_dof_idx).reshape(-1)
    return PlannerModel(
        tree=r.kin, spec=spec, q_nominal=q0, sole_rot0=fr.site_xmat[np.asarray(spec.sole_sites)],
        base_rot0=fr.xmat[spec.base_body], mass=jnp.asarray(r.mass), leg_dofs=legs,
        qd_max=jnp.asarray(r.qvel_max[legs]), qdd_max=jnp.asarray(r.qacc_max[legs]),
        qpos_full_idx=qpos_idx, dof_full_idx=dof_idx, q_full_nominal=jnp.asarray(robot.q_nominal), nv_full=robot.nv,
        full_tree=robot.kin, tau_max=jnp.asarray(robot.effort_max),
        sole_sites_full=tuple(robot.site_id(f.site) for f in robot.feet),
        sole_half=jnp.asarray([f.half_size for f in robot.feet]), mu=jnp.asarray(robot.friction),
        blocks=ik.task_block_pattern(r.kin, spec, r.leg_dof_idx) if structured else None,
    )


def swing_steps(st: gait.GaitStructure) -> dict[str, list[int]]:
    """Steps k (1-based) in which each foot swings."""
    out = {"left": [], "right": []}
    for k in range(1, st.n_steps + 1):
        out[st.swing_side(k)].append(k)
    return out


class SwingSchedule(NamedTuple):
    """When and from where to where each step's foot swings: built once per
    gait (:func:`swing_schedule`) and read at every sample (:func:`task_point`)."""

    lift_off: jax.Array  # (n_steps,) s, the swing's start
    duration: jax.Array  # (n_steps,) s, T_sw of eqs. (13), (14)
    feet: jax.Array  # (n_steps + 2, 3) footholds F_-1 .. F_n
    feet_yaw: jax.Array  # (n_steps + 2,)


def swing_schedule(p: gait.GaitParams, st: gait.GaitStructure) -> SwingSchedule:
    """Step k's foot leaves F_{k-2} and lands on F_k. In a walk it swings
    through single support k (t_ss). In a run it lifts off at the take-off
    before stance k (k > 1) and lands at the touch-down after it (k < n), so
    that it also swings through the flights on either side: t_ss plus a
    t_flight for each."""
    fs = gait.footsteps(p, st)
    table = gait.phase_table(p, st)
    ss = [ph for ph in table if ph.kind == "ss"]
    if not st.running:
        return SwingSchedule(jnp.stack([ph.start for ph in ss]), jnp.stack([p.t_ss] * st.n_steps), fs.pos, fs.yaw)
    n = st.n_steps
    before = jnp.asarray([0.0] + [1.0] * (n - 1)) * p.t_flight
    after = jnp.asarray([1.0] * (n - 1) + [0.0]) * p.t_flight
    return SwingSchedule(jnp.stack([ph.start for ph in ss]) - before, p.t_ss + before + after, fs.pos, fs.yaw)


def swing_phases(p: gait.GaitParams, st: gait.GaitStructure) -> tuple[jax.Array, jax.Array, np.ndarray]:
    """Each step's swing: its lift-off time (n_steps,), its duration (n_steps,)
    and whether the right foot swings (n_steps,) bool, static."""
    sc = swing_schedule(p, st)
    return sc.lift_off, sc.duration, np.array([st.swing_side(k) == "right" for k in range(1, st.n_steps + 1)])


def swing_floor(p: gait.GaitParams, st: gait.GaitStructure) -> jax.Array:
    """(n_steps,) the floor under each step's swing: the lower of the two
    footholds it leaves and lands on (the swing QP keeps the sole above it)."""
    z = gait.footsteps(p, st).pos[:, 2]
    return jnp.minimum(z[:-2], z[2:])


@functools.partial(jax.jit, static_argnames=("st", "n_sw"))
def default_swing_waypoints(p: gait.GaitParams, st: gait.GaitStructure, n_sw: int = 5) -> jax.Array:
    """(n_steps, 3 n_sw, 6) Section III swing waypoints: step k moves F_{k-2} to F_k.
    Jitted: a planner calls it in several places (the cold start, the QP's
    default swing, continuation's shift), and JAX traces it once for all."""
    sc = swing_schedule(p, st)
    return jnp.stack([
        swing.initial_waypoints(sc.feet[k - 1], sc.feet[k + 1], sc.feet_yaw[k - 1], sc.feet_yaw[k + 1], p.swing_height,
                                sc.duration[k - 1], n_sw)
        for k in range(1, st.n_steps + 1)
    ])


class TaskPoint(NamedTuple):
    """Task-space targets and their rates at one time."""

    targets: ik.PoseTargets
    xd: jax.Array  # (k,) task velocity
    xdd: jax.Array  # (k,) task acceleration


def task_point(model: PlannerModel, sc: SwingSchedule, st: gait.GaitStructure, W: jax.Array,
               com: jax.Array, com_d: jax.Array, com_dd: jax.Array, t: jax.Array) -> TaskPoint:
    """The task-space trajectory x_task(t) of Section III at one time t, from
    the gait's :class:`SwingSchedule`."""
    n_sw = W.shape[1] // 3
    first_left = st.first_swing == "right"  # F_0, the first stance foot, is the left one
    feet = []
    for side, first in (("left", True), ("right", False)):
        # 6 spline coordinates (x, y, z, roll, pitch, yaw), their rates and accelerations
        k0 = 0 if (not first_left) == first else 1  # initial foothold F_-1 or F_0
        zero3 = jnp.zeros(3, sc.feet.dtype)
        pose = jnp.concatenate([sc.feet[k0], zero3.at[2].set(sc.feet_yaw[k0])])
        rate = jnp.zeros(6, sc.feet.dtype)
        accel = jnp.zeros(6, sc.feet.dtype)
        for k in swing_steps(st)[side]:
            T_sw = sc.duration[k - 1]
            tau = t - sc.lift_off[k - 1]
            P, V, A = swing.quintic_rows(tau, swing.knot_times(T_sw, n_sw))
            w = W[k - 1]
            inside = (tau > 0.0) & (tau < T_sw)
            after = tau >= 0.0
            pose = jnp.where(after, P @ w, pose)
            rate = jnp.where(inside, V @ w, jnp.where(after, 0.0, rate))
            accel = jnp.where(inside, A @ w, jnp.where(after, 0.0, accel))
        omega, omega_d = euler_angular(pose[3:], rate[3:], accel[3:])
        feet.append((pose, rate, accel, omega, omega_d))
    ez = jnp.array([0.0, 0.0, 1.0])
    yaw_b = 0.5 * (feet[0][0][5] + feet[1][0][5])
    yaw_bd = 0.5 * (feet[0][1][5] + feet[1][1][5])
    yaw_bdd = 0.5 * (feet[0][2][5] + feet[1][2][5])
    targets = ik.PoseTargets(
        com=com,
        base_rot=_rz(yaw_b) @ model.base_rot0,
        sole_pos=jnp.stack([feet[0][0][:3], feet[1][0][:3]]),
        sole_rot=jnp.stack([euler_rotation(feet[k][0][3:]) @ model.sole_rot0[k] for k in range(2)]),
        posture=model.q_nominal[np.asarray(model.spec.posture_qpos, dtype=int)],
    )
    n_f = len(model.spec.posture_qpos)
    xd = jnp.concatenate([com_d, yaw_bd * ez, feet[0][1][:3], feet[0][3], feet[1][1][:3], feet[1][3], jnp.zeros(n_f)])
    xdd = jnp.concatenate([com_dd, yaw_bdd * ez, feet[0][2][:3], feet[0][4], feet[1][2][:3], feet[1][4],
                           jnp.zeros(n_f)])
    return TaskPoint(targets, xd, xdd)


class WaypointDynamics(NamedTuple):
    """computeIKwithCMM (eq. 17) at one waypoint, plus the joint rates."""

    q: jax.Array  # (nq,)
    qd: jax.Array  # (nv,)
    qdd: jax.Array  # (nv,)
    A_l: jax.Array  # (3, nv) angular rows of A_G (about the CoM)
    A_l_dot: jax.Array
    J: jax.Array  # (k, nv) task Jacobian
    J_dot: jax.Array
    J_inv: jax.Array  # (nv, k) J^-1 (J square): J# of eqs. (19) and (20)
    cam: jax.Array  # (3,) l_c = A_l q_dot   (eq. 19)
    cam_rate: jax.Array  # (3,) l_c_dot = A_l q_ddot + A_l_dot q_dot   (eq. 20)
    ik_residual: jax.Array
    ik_converged: jax.Array
    ik_iterations: jax.Array


def _task_jacobian(model: PlannerModel, J_com, J_base, J_sites, rate: bool = False) -> jax.Array:
    """(k, nv) task Jacobian in the row order of the module docstring from the
    frame Jacobians (world-frame angular rows), or with ``rate`` its time
    derivative from theirs (the free-joint rows are constant selections)."""
    sel = np.zeros((len(model.spec.posture_dof), J_com.shape[1]))
    if not rate:
        sel[np.arange(sel.shape[0]), np.asarray(model.spec.posture_dof, dtype=int)] = 1.0
    rows = [J_com, J_base[3:]]
    for k in range(2):
        rows += [J_sites[k, :3], J_sites[k, 3:]]
    return jnp.concatenate(rows + [jnp.asarray(sel, J_com.dtype)])


class TaskJacobians(NamedTuple):
    """The square task Jacobian and the CMM's angular rows at one configuration,
    with the frames their rates are taken from (:func:`task_jacobians_at`)."""

    fr: kin.Frames
    comp: kin.Composite
    J: jax.Array  # (k, nv), the row order of the module docstring
    J_inv: jax.Array  # (nv, k)
    A_l: jax.Array  # (3, nv)


def task_jacobians_at(model: PlannerModel, q: jax.Array) -> TaskJacobians:
    """J, J^-1 (by blocks where ``model.blocks`` says) and A_l at q."""
    tree, spec = model.tree, model.spec
    fr = kin.forward_kinematics(tree, q)
    comp = kin.composite_inertias(tree, fr)
    _, (J_com, J_base, J_sites, A_G) = task_jacobians_from_frames(tree, fr, comp, spec.sole_sites, spec.base_body)
    J = _task_jacobian(model, J_com, J_base, J_sites)
    return TaskJacobians(fr, comp, J, block_inverse(model.blocks, J), A_G[3:])


def task_jacobian_rates_at(model: PlannerModel, at: TaskJacobians, qd: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(J_dot, A_l_dot) along q_dot at :func:`task_jacobians_at`'s configuration,
    in closed form (:func:`jaxcam.centroidal.task_jacobian_rates`)."""
    spec = model.spec
    J_com_d, J_base_d, J_sites_d, A_G_dot = task_jacobian_rates(model.tree, at.fr, at.comp, qd, spec.sole_sites,
                                                                spec.base_body)
    return _task_jacobian(model, J_com_d, J_base_d, J_sites_d, rate=True), A_G_dot[3:]


def compute_ik_with_cmm(model: PlannerModel, tp: TaskPoint, q0: jax.Array,
                        ik_settings: ik.IKSettings | None = None) -> WaypointDynamics:
    """Eq. (17): IK to q (warm start q0), then :func:`rates_and_cmm` at q."""
    res = ik.whole_body_ik(model.tree, model.spec, q0, tp.targets, ik_settings, model.blocks)
    return rates_and_cmm(model, tp, res)


def rates_and_cmm(model: PlannerModel, tp: TaskPoint, res: ik.IKResult) -> WaypointDynamics:
    """The second half of computeIKwithCMM (eq. 17) at the IK solution res.q:
    q_dot, q_ddot from the square task Jacobian, and A_l, A_l_dot, J, J_dot.

    The frames at q give J and A_l and, with q_dot = J^-1 x_dot_task, their
    time derivatives J_dot, A_l_dot in closed form
    (:func:`jaxcam.centroidal.task_terms` in two halves; a third of the cost
    of linearising them); J^-1 is formed once and serves both rates and the
    swing QP."""
    q = res.q
    at = task_jacobians_at(model, q)
    J, J_inv, A_l = at.J, at.J_inv, at.A_l
    qd = J_inv @ tp.xd  # J square (18 + n_f rows): J# = J^-1
    J_dot, A_l_dot = task_jacobian_rates_at(model, at, qd)
    qdd = J_inv @ (tp.xdd - J_dot @ qd)
    return WaypointDynamics(
        q=q, qd=qd, qdd=qdd, A_l=A_l, A_l_dot=A_l_dot, J=J, J_dot=J_dot, J_inv=J_inv,
        cam=A_l @ qd, cam_rate=A_l @ qdd + A_l_dot @ qd, ik_residual=res.residual_norm, ik_converged=res.converged,
        ik_iterations=res.iterations,
    )


def predict_configuration(model: PlannerModel, q, qd, qdd, dt, qddd=None) -> jax.Array:
    """q(t + dt) ~ q + q_dot dt + q_ddot dt^2 / 2 (+ q_dddot dt^3 / 6) on the
    configuration manifold: the IK's warm start at the next sample from the
    last one's rates (the error is third order in dt, fourth with the jerk:
    2.1 LM iterations a sample on the paper's timing case against 3.0 from
    the last configuration alone)."""
    v = qd + 0.5 * dt * qdd
    if qddd is not None:
        v = v + dt * dt / 6.0 * qddd
    return kin.integrate_qpos(model.tree, q, v, dt)


def joint_jerk(qdd, qdd_prev, dt) -> jax.Array:
    """q_dddot ~ (q_ddot - q_ddot_prev) / dt, zero where dt = 0 (the first
    sample): the jerk of :func:`predict_configuration`'s warm start."""
    return jnp.where(dt > 0.0, (qdd - qdd_prev) / jnp.where(dt > 0.0, dt, 1.0), 0.0)


def dynamics_along(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, W: jax.Array, X, Xd, Xdd,
                   t: jax.Array, q_init: jax.Array, keep=lambda wd: wd, alive: jax.Array | bool | None = None):
    """computeIKwithCMM along the samples t (time order; CoM X, Xd, Xdd there),
    a scan: each IK warm-started from the previous sample's configuration
    advanced by its rates and the jerk of the last two samples
    (:func:`predict_configuration`, :func:`joint_jerk`: 1.25 IK iterations a
    sample on the paper's timing case against 1.87 without the jerk), the first from
    q_init at rest. Returns ``keep(wd)`` of every sample, stacked.

    ``alive`` (traced bool; None: never): give up at the first sample whose
    IK fails, or at once where ``alive`` is False. The later samples get no
    IK iterations (their q is the warm start, ``ik_converged`` False): a
    motion with one unreachable sample is unreachable whatever the rest is,
    and under ``vmap`` its IK loops would otherwise run every later sample
    to the cap for the whole batch."""
    cap = ik.IKSettings().max_iter

    sc = swing_schedule(p, st)

    def step(carry, i):
        q_prev, qd_prev, qdd_prev, t_prev, jerk, ok = carry
        tp = task_point(model, sc, st, W, X[i], Xd[i], Xdd[i], t[i])
        q0 = predict_configuration(model, q_prev, qd_prev, qdd_prev, t[i] - t_prev, jerk)
        s = None if alive is None else ik.IKSettings(max_iter=jnp.where(ok, cap, 0))
        wd = compute_ik_with_cmm(model, tp, q0, s)
        ok = ok if alive is None else ok & wd.ik_converged
        return (wd.q, wd.qd, wd.qdd, t[i], joint_jerk(wd.qdd, qdd_prev, t[i] - t_prev), ok), keep(wd)

    zero = jnp.zeros(model.tree.nv, X.dtype)
    ok0 = jnp.asarray(True if alive is None else alive)
    return jax.lax.scan(step, (q_init, zero, zero, t[0], zero, ok0), jnp.arange(t.shape[0]))[1]


def waypoint_dynamics(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, plan: dcm.DCMPlan,
                      W: jax.Array, q_init: jax.Array | None = None, alive=None) -> WaypointDynamics:
    """Lines 12-14 of Algorithm 1: computeIKwithCMM at all n_w waypoints, each
    IK warm-started from the previous waypoint's solution and rates (a scan,
    :func:`dynamics_along`, which also says what ``alive`` does)."""
    q_init = model.q_nominal if q_init is None else q_init
    return dynamics_along(model, p, st, W, plan.X, plan.Xd, plan.Xdd, plan.t, q_init, alive=alive)


def midpoint_order(st: gait.GaitStructure) -> tuple[np.ndarray, np.ndarray]:
    """Static time order of [waypoints; swing midpoints]: waypoint i sorts as
    2 i, the midpoint of interval i (after waypoint i) as 2 i + 1. Returns
    (order, where): sorted = cat[order], cat = sorted[where]."""
    key = np.concatenate([2 * np.arange(st.n_waypoints), 2 * swing_windows(st).intervals + 1])
    order = np.argsort(key, kind="stable")
    where = np.empty_like(order)
    where[order] = np.arange(order.size)
    return order, where


def dynamics_samples(st: gait.GaitStructure, plan: dcm.DCMPlan):
    """(X, Xd, Xdd, t) of the CoM at the waypoints and the swing midpoints, in
    time order (the samples of :func:`waypoint_and_midpoint_dynamics`)."""
    i = swing_windows(st).intervals
    t_mid = 0.5 * (plan.t[i] + plan.t[i + 1])
    c = dcm.evaluate(plan, t_mid)
    order, _ = midpoint_order(st)
    cat = lambda a, b: jnp.concatenate([a, b])[order]  # noqa: E731
    return cat(plan.X, c.x), cat(plan.Xd, c.xd), cat(plan.Xdd, c.xdd), cat(plan.t, t_mid)


def waypoint_and_midpoint_dynamics(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure,
                                   plan: dcm.DCMPlan, W: jax.Array,
                                   alive=None) -> tuple[WaypointDynamics, WaypointDynamics]:
    """:func:`waypoint_dynamics` plus computeIKwithCMM at the midpoints of the
    swing windows' intervals (the swing QP's extra constraint samples, CoM
    from the closed form), all in one time-ordered scan of warm-started IK
    solves; a midpoint two windows share (a run's flight) is solved once.
    Returns (at the n_w waypoints, per step at its window's midpoints
    (n_steps, n_p - 1), padded as :class:`SwingWindows` pads)."""
    return split_samples(st, dynamics_along(model, p, st, W, *dynamics_samples(st, plan), model.q_nominal,
                                            alive=alive))


def split_samples(st: gait.GaitStructure, out):
    """Per-sample values in the time order of :func:`dynamics_samples` ->
    (at the n_w waypoints, per step at its window's midpoints (n_steps, n_p - 1))."""
    win = swing_windows(st)
    n_w = st.n_waypoints
    _, where = midpoint_order(st)
    at_w = jax.tree_util.tree_map(lambda a: a[where[:n_w]], out)
    at_mid = jax.tree_util.tree_map(lambda a: a[where[n_w:]][win.mid], out)
    return at_w, at_mid


def contact_plane_z(plan: dcm.DCMPlan) -> jax.Array:
    """(n_w,) height of the contact plane under each waypoint (the desired CoP's z)."""
    return plan.P[:, 2]


def offsets_from_cam_rate(plan: dcm.DCMPlan, cam_rate: jax.Array, mass) -> jax.Array:
    """Line 19: Delta E_xy of eq. (10), its CAM part (:func:`jaxcam.dcm.cam_offset`;
    the other part is zero in a walk, E_z = P_z, and solved with the waypoints
    in a run), the CoM's height taken from the contact plane under each
    waypoint, the CAM rate world-aligned; zero where no contact force acts
    (flight, take-off, touch-down: the eCMP is the CoM there)."""
    h = plan.X[:, 2] - contact_plane_z(plan)
    return dcm.cam_offset(h, cam_rate[:, :2], plan.b, mass) * plan.contact[:, None]


def cop_on_contact_plane(x, f, cam_rate, z0, unloaded) -> jax.Array:
    """(N, 3) CoP of eq. (6) from CoM x, contact force f = m (x_ddot - g) and the
    CAM rate, each sample measured from (and returned on) its contact plane z0.
    A sample with no contact force (|f| below ``gait.NO_FORCE``: a run's
    flight, take-off and touch-down) has no CoP; it gets ``unloaded`` (N, 3),
    the desired CoP, so that it reads as no error."""
    none = gait.no_contact_force(f)
    f_safe = f.at[:, 2].set(jnp.where(none, 1.0, f[:, 2]))
    cop_xy = jax.vmap(dcm.cop_from_wrench)(x.at[:, 2].add(-z0), f_safe, cam_rate)
    return jnp.where(none[:, None], unloaded, jnp.concatenate([cop_xy, z0[:, None]], axis=1))


def multibody_cop(plan: dcm.DCMPlan, cam_rate: jax.Array, mass) -> jax.Array:
    """(n_w, 3) CoP of eq. (6) at the waypoints from the planned CoM acceleration
    and the multi-body CAM rate (the validation quantity of Fig. 4)."""
    f = dcm.contact_force(plan.X, plan.E, plan.b, mass)  # = m (x_ddot - g): eq. (5)
    return cop_on_contact_plane(plan.X, f, cam_rate, contact_plane_z(plan), plan.P)


# --- Algorithm 1 with the swing QP (lines 8-21) --------------------------------

METHODS = ("baseline", "ecmp", "swing", "cam")
"""baseline: iteration 0 (no offsets, default swing); ecmp: eCMP offsets only
(lines 15-17 off); swing: swing optimisation only (lines 18-20 off); cam: both."""


class PlannerSettings(NamedTuple):
    """Traced planner numbers (weights, bounds, tolerances, limit scaling)."""

    tol: float = 1e-5  # |Delta E_k+1 - Delta E_k|_inf (m), line 21
    weights: swing_qp.SwingWeights = swing_qp.SwingWeights()
    bounds: swing_qp.SwingBounds = swing_qp.SwingBounds()
    # the swing QPs are nearly flat along some directions of W: rho 1e-3 solves
    # them in ~15 iterations instead of ~280 (experiments/benchmarks/bench_qp.py),
    # and the polish (swing_qp.SWING_SOLVER) takes ADMM's iterate to the exact
    # solution; its passes hardly depend on eps (issue 19). max_iter 400: the
    # polish also finishes a QP that ADMM left at max_iter, so 400 lose no
    # solution that 4000 found on the default map, and a QP that is infeasible
    # (no certificate within the cap) costs a tenth (experiments/benchmarks/README.md)
    qp: ADMMSettings = ADMMSettings(rho=1e-3, eps_abs=1e-5, eps_rel=1e-5, max_iter=400)
    qd_scale: float = 1.0  # scales q_dot_max (what-if studies, tests)
    qdd_scale: float = 1.0  # scales q_ddot_max
    tau_scale: float = 1.0  # scales the motors' torque limits (the feasibility check, jaxcam.sweep)
    mu_scale: float = 1.0  # scales the soles' friction coefficient (the feasibility check)
    # the QP meets the limits exactly at its samples (waypoints and midpoints);
    # between them the swing overshoots by up to 1.5 % (measured on the sweep
    # gait at 5 ms), so the QP is given the limits x 0.98
    limit_backoff: float = 0.98


class SwingWindows(NamedTuple):
    """Static sample layout of the swing QPs (:func:`swing_windows`), numpy.

    Step k's window holds the waypoints from its lift-off to its touch-down.
    The windows of one gait may differ in length (a run's first and last
    steps cross one flight, the others two), and the QPs are vmapped over
    the steps, so each is padded to the longest, n_p waypoints: the padding
    repeats the window's first interior waypoint (and midpoint) with cost
    weight 0. A repeated constraint row changes no QP's solution."""

    idx: np.ndarray  # (n_steps, n_p) waypoint index of each QP sample
    weight: np.ndarray  # (n_steps, n_p) cost weight: 1, 0 on the padding
    intervals: np.ndarray  # (n_mid,) sorted waypoint intervals i in some window (midpoint of t_i, t_i+1)
    mid: np.ndarray  # (n_steps, n_p - 1) each window's midpoints, as positions in ``intervals``


@functools.lru_cache(maxsize=64)
def swing_windows(st: gait.GaitStructure) -> SwingWindows:
    """Each step's swing window (:class:`SwingWindows`), the waypoint
    layout of :func:`swing_schedule`: in a walk single support k; in a run
    the flight before stance k (k > 1), stance k and the flight after it
    (k < n). A walk's windows are all n_ss + 1 waypoints, with no padding."""
    start = gait.phase_starts(st)
    spans = []
    for k in range(1, st.n_steps + 1):
        a, b = start["ss", k], start["ss", k] + st.n_ss
        if st.running and k > 1:
            a = start["fl", k - 1]
        if st.running and k < st.n_steps:
            b = start["fl", k] + st.n_fl
        spans.append((a, b))
    n_p = 1 + max(b - a for a, b in spans)
    intervals = np.unique(np.concatenate([np.arange(a, b) for a, b in spans]))
    pos = {int(j): n for n, j in enumerate(intervals)}
    idx, weight, mid = [], [], []
    for a, b in spans:
        pad = n_p - 1 - (b - a)
        w = np.arange(a, b + 1)
        idx.append(np.concatenate([w[:1], np.repeat(w[1], pad + 1), w[2:]]))
        weight.append(np.concatenate([[1.0, 1.0], np.zeros(pad), np.ones(b - a - 1)]))
        m = np.asarray([pos[j] for j in range(a, b)])
        mid.append(np.concatenate([np.repeat(m[0], pad + 1), m[1:]]))
    return SwingWindows(np.stack(idx), np.stack(weight), intervals, np.stack(mid))


class CAMPlan(NamedTuple):
    delta_e_xy: jax.Array  # (n_w, 2)
    W: jax.Array  # (n_steps, 3 n_sw, 6)
    plan: dcm.DCMPlan
    dyn: WaypointDynamics  # along the final plan (IK at every waypoint)
    cam_rate_model: jax.Array  # (n_w, 3) L_c_dot used for the last offsets (QP model in swing phases)
    qp_status: jax.Array  # (n_steps,) of the last iteration (0 where the QP is off)
    qp_iterations: jax.Array
    iterations: jax.Array
    converged: jax.Array
    delta: jax.Array  # (max_iter,) change per iteration
    delta_history: jax.Array  # (max_iter, n_w, 2) offsets after each iteration (frozen after the last)
    W_history: jax.Array  # (max_iter, n_steps, 3 n_sw, 6)
    qp: QPSolution  # (n_steps, ...) the last iteration's swing QP solutions (a warm start)
    limit_scale: jax.Array  # (n_steps, 2, n_leg) the factors on each phase's q_dot, q_ddot bounds


def _swing_update(model, p, st, plan, dyn, mid, W, W_def, s: PlannerSettings, cam_ref, cam_rate_ref, warm=None,
                  limit_scale=None):
    """Lines 15-18: one QP per swing phase (vmapped over the steps), the new W
    and the CAM rate of eq. (20) predicted by the QP's linear model. ``mid``:
    computeIKwithCMM at the swing windows' midpoints (more constraint
    samples), or None (constraints at the waypoints only, as the paper).
    ``limit_scale`` (n_steps, 2, n_leg): factors on each phase's joint velocity
    and acceleration bounds (:func:`jaxcam.validate.plan_within_limits`)."""
    win = swing_windows(st)
    idx = win.idx
    starts, durations, sides = swing_phases(p, st)
    floor = swing_floor(p, st)
    take = lambda a: a[idx]  # noqa: E731
    data = swing_qp.PhaseData(
        tau=plan.t[idx] - starts[:, None], J_inv=take(dyn.J_inv), J_dot=take(dyn.J_dot), A_l=take(dyn.A_l),
        A_l_dot=take(dyn.A_l_dot), qd=take(dyn.qd), qdd=take(dyn.qdd), cam=take(dyn.cam),
        cam_rate=take(dyn.cam_rate), cam_ref=cam_ref[idx], cam_rate_ref=cam_rate_ref[idx],
        weight=jnp.asarray(win.weight, plan.t.dtype),
    )
    # the midpoints between the phase's waypoints (IK there too): more constraint samples
    mids = None
    if mid is not None:
        tau_mid = 0.5 * (data.tau[:, 1:] + data.tau[:, :-1])
        mids = data._replace(tau=tau_mid, J_inv=mid.J_inv, J_dot=mid.J_dot, A_l=mid.A_l, A_l_dot=mid.A_l_dot,
                             qd=mid.qd, qdd=mid.qdd, cam=None, cam_rate=None, cam_ref=None, cam_rate_ref=None,
                             weight=None)
    qd_max = model.qd_max * s.qd_scale * s.limit_backoff
    qdd_max = model.qdd_max * s.qdd_scale * s.limit_backoff

    n_leg = model.leg_dofs.shape[0] // 2
    if limit_scale is None:
        limit_scale = jnp.ones((st.n_steps, 2, n_leg), plan.t.dtype)

    def one(data_k, mid_k, W_k, Wd_k, T_sw, floor_k, right, init, scale_k):
        # (23) on the swing leg's joints (S_q): with CoM, base and stance foot
        # held as tasks, the stance leg's rates do not depend on the swing
        legs = jnp.where(right, jnp.arange(n_leg, 2 * n_leg), jnp.arange(n_leg))
        dofs = jnp.asarray(model.leg_dofs)[legs]
        r = swing_qp.solve_swing_qp(
            data_k, mid_k, W_k, Wd_k, T_sw, floor_k, right, dofs, qd_max[legs] * scale_k[0],
            qdd_max[legs] * scale_k[1], s.weights, s.bounds, s.qp, init,
        )
        # an unsolved QP leaves the swing as it was; its status is reported
        ok = r.qp.status == Status.SOLVED
        keep = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
        return r._replace(W=keep(r.W, W_k), cam=keep(r.cam, data_k.cam), cam_rate=keep(r.cam_rate, data_k.cam_rate))

    res = jax.vmap(one)(data, mids, W, W_def, durations, floor, jnp.asarray(sides), warm, limit_scale)
    # the QPs' predicted changes added up: where two swings share a sample (a run's
    # flight), the CAM rate moves with both legs. Both QPs correct the same CAM
    # there (a Jacobi step); solving them in turn (Gauss-Seidel) took Algorithm 1
    # the same 23 iterations on a run (issue 21's note): the CAM weight is light
    change = (res.cam_rate - data.cam_rate) * data.weight[..., None]
    cam_rate = dyn.cam_rate.at[idx.reshape(-1)].add(change.reshape(-1, 3))
    return res, cam_rate


def _cold_start(st: gait.GaitStructure, n_sw: int, midpoints: bool = True) -> QPSolution:
    """A zero QPSolution per swing phase (a cold start) with the swing QP's sizes."""
    n = 3 * (n_sw - 2) * 6
    n_p = swing_windows(st).idx.shape[1]
    n_s = 2 * n_p - 3 if midpoints else n_p - 2  # interior waypoints (+ midpoints)
    m = n_s * (6 + 2 * 6)  # samples x (cartesian, q_dot, q_ddot)
    z = lambda *shape: jnp.zeros((st.n_steps,) + shape)  # noqa: E731
    i = jnp.zeros(st.n_steps, jnp.int32)
    return QPSolution(z(n), z(m), z(m), jnp.zeros((st.n_steps, m), jnp.int8), i, i, z(), z(),
                      jnp.zeros(st.n_steps, bool))


class PlanStart(NamedTuple):
    """Where Algorithm 1's loop starts: offsets, swing waypoints, QP solutions."""

    delta_e_xy: jax.Array  # (n_w, 2)
    W: jax.Array  # (n_steps, 3 n_sw, 6)
    qp: QPSolution

    @staticmethod
    def cold(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, n_sw: int = 5,
             midpoints: bool = True) -> "PlanStart":
        """Iteration 0: no offsets, the Section III swing, zero QP iterates."""
        return PlanStart(jnp.zeros((st.n_waypoints, 2)), default_swing_waypoints(p, st, n_sw),
                         _cold_start(st, n_sw, midpoints))

    @staticmethod
    def of(cp: "CAMPlan") -> "PlanStart":
        """A converged plan's state: a warm start for a nearby problem."""
        return PlanStart(cp.delta_e_xy, cp.W, cp.qp)

    def relative(self, p: gait.GaitParams, st: gait.GaitStructure) -> "PlanStart":
        """This state with the swing (W and the QP's primal, the interior knots
        of W) measured from gait ``p``'s Section III swing: the form that
        carries to another gait (:meth:`at`). The offsets are per waypoint
        already; the QP's duals are per constraint row."""
        return self._swing_shifted(p, st, -1.0)

    def at(self, p: gait.GaitParams, st: gait.GaitStructure) -> "PlanStart":
        """A :meth:`relative` state put on gait ``p``'s swing: continuation, a
        neighbouring gait's converged plan as this gait's start."""
        return self._swing_shifted(p, st, 1.0)

    def _swing_shifted(self, p: gait.GaitParams, st: gait.GaitStructure, sign: float) -> "PlanStart":
        """W and the QP's primal plus ``sign`` x gait ``p``'s Section III swing."""
        W0 = default_swing_waypoints(p, st, self.W.shape[1] // 3)
        return PlanStart(self.delta_e_xy, self.W + sign * W0, self.qp._replace(x=self.qp.x + sign * _interior(W0)))


def _interior(W: jax.Array) -> jax.Array:
    """(n_steps, 3 n_sw, 6) -> (n_steps, n): the swing QP's variables (the interior knots, row-major)."""
    return W[:, swing.interior_mask(W.shape[1] // 3)].reshape(W.shape[0], -1)


IMPLICIT_TOL = 1e-11
"""``plan_cam(diff="implicit")``: the relative residual (2-norm) to which
restarted GMRES (:func:`jaxcam.solvers.implicit.gmres`) solves the implicit
derivative's linear system (I - dT/dx) v = (dT/dtheta) dtheta. The map
contracts slowly along a few directions at the frontier (a Richardson
iteration, as Algorithm 1 itself converges, needed its cap of 200 products
for a step-length tangent there); a Krylov space takes them out in a few."""
IMPLICIT_RESTART = 20
"""... the Krylov vectors per GMRES cycle (products of dT/dx per cycle, static) ..."""
IMPLICIT_CYCLES = 5
"""... and the cycles at most."""


def plan_cam(model: PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, method: str = "cam",
             settings: PlannerSettings | None = None, max_iter: int = 5, n_sw: int = 5,
             cam_ref: jax.Array | None = None, cam_rate_ref: jax.Array | None = None,
             midpoints: bool = True, limit_scale: jax.Array | None = None, start: PlanStart | None = None,
             give_up: bool = False, active: jax.Array | None = None,
             check_start: jax.Array | bool = True, diff: str = "none") -> CAMPlan:
    """Algorithm 1 (lines 8-21) for one gait; ``method`` in METHODS (static).

    ``midpoints`` (static): the swing QP's joint and Cartesian limits at the
    phase's interior waypoints and at the midpoints between them
    (computeIKwithCMM there too: 55 samples an iteration on the paper's
    timing case instead of 30; limits at the waypoints alone let the swing
    exceed them between waypoints, see :mod:`jaxcam.swing_qp`); False: at
    the eCMP waypoints only, as the paper (Sec. V-B, eqs. 17, 22, 23).
    ``limit_scale`` (n_steps, 2, n_leg): factors on each swing phase's joint
    velocity (row 0) and acceleration (row 1) bounds, default ones;
    ``start``: where the loop starts (:class:`PlanStart`; default
    ``PlanStart.cold``, iteration 0; a converged plan's is a warm start, the
    fixed point is the same to the tolerance). Algorithm 1 begins at
    iteration 0, the baseline's plan, and a gait whose iteration 0 the IK
    cannot reach is unreachable (its loop stops there). So a gait given a
    ``start`` is checked there first: the loop's first pass is the cold
    start's IK alone (no QP), and only where that is reached does the loop
    go on from ``start``; an unreachable one ends as its cold start does,
    whatever its start (a neighbour's state can reach plans its iteration 0
    cannot). That pass is not an iteration (not counted, not in the
    history, not against ``max_iter``), and it is Algorithm 1's own first
    pass, so the program holds one copy of it. ``check_start`` (traced
    bool) False skips it where the caller knows the answer (a cold
    ``start``, or a later round from a plan of this gait that was reached).
    ``give_up`` (static): the final
    plan's IK stops at its first unreachable waypoint (:func:`dynamics_along`'s
    ``alive``; the sweep's: the plan is unreachable whatever the rest is); the
    iterations' IK always does, an iteration that fails is discarded.
    ``active`` (traced bool, default True): False plans nothing (no iteration,
    no IK or QP iteration; the result is meaningless): a member of a vmapped
    batch whose plan the caller discards, so that it holds no one's loops
    (:func:`jaxcam.validate.plan_within_limits`' later rounds). Under ``vmap``
    the members that have converged are told the same inside the loop
    (:class:`FixedPointIteration`'s ``pass_active``).

    ``diff`` (static): ``"none"``, JAX differentiates what it can of the
    loop as it ran (forward mode through its iterations); ``"implicit"``,
    the converged offsets and swing waypoints are differentiated by the
    implicit function theorem at the fixed point of lines 8-21 in forward
    and reverse mode (:func:`jaxcam.solvers.implicit.fixed_point`; the IK's
    and the swing QPs' own implicit derivatives inside), with respect to
    the gait parameters ``p``, the ``settings`` (the QP weights, the limit
    scales), the CAM references and ``limit_scale``. Where the loop did not
    converge the derivative is that of its last iterate's map, and
    ``converged`` says so."""
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed {', '.join(METHODS)}")
    if diff not in ("none", "implicit"):
        raise ValueError(f"plan_cam diff = {diff!r}: allowed 'none', 'implicit'")
    s = PlannerSettings() if settings is None else settings
    use_swing = method in ("swing", "cam")
    use_offsets = method in ("ecmp", "cam")
    n_iter = 0 if method == "baseline" else max_iter
    L_ref, Ld_ref = gait.cam_waypoints(st)
    cam_ref = L_ref if cam_ref is None else cam_ref
    cam_rate_ref = Ld_ref if cam_rate_ref is None else cam_rate_ref
    W0 = default_swing_waypoints(p, st, n_sw)
    n_leg = model.leg_dofs.shape[0] // 2
    scale = jnp.ones((st.n_steps, 2, n_leg)) if limit_scale is None else limit_scale

    cold = PlanStart.cold(model, p, st, n_sw, midpoints)
    checks = start is not None and n_iter > 0 and check_start is not False  # a static False compiles none
    given = tuple(cold if start is None else start)
    sched = dcm.dcm_schedule(p, st)  # the gait's waypoint maps, once (eq. 11)
    # what the map reads beside its iterate (the implicit derivative's theta)
    theta = (p, s, cam_ref, cam_rate_ref, scale, W0, given, sched)

    def T(x, theta, on):
        p, s, cam_ref, cam_rate_ref, scale, W0, given, sched = theta
        delta, W, warm, check, jumped = x
        plan = dcm.plan_of(sched, delta)  # line 10 (and 20 for the previous offsets)
        # lines 11-14. An iteration whose IK fails somewhere is discarded (below), so its
        # scan gives up at the first failure (alive), and an iteration whose result is
        # discarded anyway (on False: a converged member of a batch) solves nothing
        if use_swing:
            if midpoints:
                dyn, mid = waypoint_and_midpoint_dynamics(model, p, st, plan, W, alive=on)
                reached = jnp.all(dyn.ik_converged) & jnp.all(mid.ik_converged) & on
            else:
                dyn, mid = waypoint_dynamics(model, p, st, plan, W, alive=on), None
                reached = jnp.all(dyn.ik_converged) & on
            # lines 15-18; each QP warm-started from its solution of the previous iteration.
            # A motion the IK cannot reach gives the QPs no model to solve: they get no
            # iterations, so an unreachable gait in a batch holds no one's loop.
            # The check of a given start (at the cold one) solves no QP either.
            s_k = s._replace(qp=s.qp._replace(max_iter=jnp.where(reached & ~check, s.qp.max_iter, 0)))
            res, cam_rate = _swing_update(model, p, st, plan, dyn, mid, W, W0, s_k, cam_ref, cam_rate_ref, warm, scale)
            W_new, status, its, warm = res.W, res.qp.status, res.qp.iterations, res.qp
        else:
            dyn = waypoint_dynamics(model, p, st, plan, W, alive=on)
            reached = jnp.all(dyn.ik_converged) & on
            cam_rate, W_new = dyn.cam_rate, W
            status = its = jnp.zeros(st.n_steps, jnp.int32)
        delta_new = offsets_from_cam_rate(plan, cam_rate, model.mass) if use_offsets else delta  # line 19
        # unreachable: the iterate stays where it is, so the loop ends for this gait (the
        # plan is reported unreachable and not converged, below)
        keep = lambda new, old: jnp.where(reached, new, old)  # noqa: E731
        new = (keep(delta_new, delta), keep(W_new, W), warm)
        if checks:  # static: a loop with no check to make selects nothing
            go = check & reached  # the check passed: on from the given start
            new = jax.tree_util.tree_map(lambda g, n: jnp.where(go, g, n), given, new)
            jumped = jumped | go
        return (*new, jnp.asarray(False), jumped), (cam_rate, status, its)

    def distance(a, b):  # line 21: on the offsets; on the swing when the offsets are off
        d = jnp.max(jnp.abs(a[0] - b[0])) if use_offsets else jnp.max(jnp.abs(a[1] - b[1]))
        return jnp.where(a[4] & ~b[4], jnp.inf, d)  # the check's pass converges nothing

    if checks:
        check0 = jnp.asarray(check_start) & (True if active is None else active)
        x0 = jax.tree_util.tree_map(lambda c, g: jnp.where(check0, c, g), tuple(cold), given)
    else:
        check0, x0 = jnp.asarray(False), given
    fp = FixedPointIteration(T, max_iter=n_iter + int(checks), distance=distance, keep_history=True,
                             pass_active=True)
    budget = n_iter + check0.astype(jnp.int32) if checks else None

    def loop(init, theta):
        x0, check0, active, budget = init
        res = fp.run((*x0, check0, jnp.asarray(False)), theta, theta[1].tol, active, budget=budget)
        return res.x[:2], res

    def map_at(x, theta, res):
        """Lines 10-19 once more, from the converged state's QP warm starts. What
        the loop never changes (the swing's fixed knots, all of it without a swing
        QP) is the Section III swing of theta's gait, so that the fixed point
        holds its derivative too."""
        delta, W = x
        W0 = theta[5]
        W = jnp.where(swing.interior_mask(n_sw)[None, :, None], W, W0) if use_swing else W0
        on = jnp.asarray(True)
        return T((delta, W, res.x[2], jnp.asarray(False), jnp.asarray(False)), theta, on)[0][:2]

    if diff == "implicit" and n_iter > 0:
        solve = implicit.gmres(IMPLICIT_TOL, IMPLICIT_RESTART, IMPLICIT_CYCLES)
        (delta, W), res = implicit.fixed_point(loop, map_at, solve)(
            (x0, check0, active, budget), theta)
    elif diff == "implicit":  # no iteration: the plan is its start, whose derivative needs no loop
        _, res = loop(jax.lax.stop_gradient((x0, check0, active, budget)), jax.lax.stop_gradient(theta))
        delta, W = x0[0], x0[1]  # (reverse mode cannot cross the loop's while, even one of no pass)
    else:
        (delta, W), res = loop((x0, check0, active, budget), theta)
    _, _, qp_last, _, jumped = res.x

    def iterations_only(h):
        """The loop's per-pass history without the check's pass (the first, where it ran)."""
        if not checks:
            return h
        return jnp.where(jumped.reshape((1,) * jnp.ndim(h)), h[1:], h[:-1])
    plan = dcm.plan_of(sched, delta)
    alive = active if active is not None else (True if give_up else None)
    dyn = waypoint_dynamics(model, p, st, plan, W, alive=alive)
    cam_rate_model, status, its = res.aux
    if n_iter == 0:
        cam_rate_model = dyn.cam_rate
    d_hist, W_hist = (iterations_only(h) for h in res.history[:2])
    converged = res.converged & jnp.all(dyn.ik_converged)  # an unreachable plan is no fixed point
    return CAMPlan(delta, W, plan, dyn, cam_rate_model, status, its, res.iterations - jumped.astype(jnp.int32),
                   converged, iterations_only(res.delta), d_hist, W_hist, qp_last, scale)
