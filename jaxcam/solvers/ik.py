"""Damped Gauss-Newton (Levenberg-Marquardt) inverse kinematics (eq. 17).

:func:`levenberg_marquardt` is generic: a residual function returning the
stacked task residual r(q) (k,) and its Jacobian (k, nv) with respect to the
tangent velocity (MuJoCo's qvel layout), and a retraction that moves q along
a tangent step on the manifold (the free joint's quaternion). Each problem
gets a converged flag, its residual and its iteration count; nothing raises
under jit; a warm start is just the q0 you pass.

:func:`whole_body_ik` stacks the planner's tasks (Section III / eq. 17): CoM
position (3), base orientation (3), both soles' position and orientation
(2 x 6) and the free joints q_f at the nominal posture (n_f). For a robot
with two 6-DoF legs that is 18 + n_f = nv rows: J is square.

Orientation residuals are world-frame rotation vectors e = log(R R_t'),
with Jacobian J_l(e)^-1 J_omega (exact, not the small-angle approximation).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import kinematics as kin
from jaxcam.solvers import implicit
from jaxcam.solvers.block_inverse import BlockPattern, block_solve, check_pattern
from jaxcam.rotations import so3_left_jacobian_inv, so3_log


class IKSettings(NamedTuple):
    """Numeric settings, traced."""

    max_iter: int = 50
    tol: float = 1e-10  # converged when |r|_inf <= tol
    damping: float = 1e-6  # initial LM lambda (relative to the mean diagonal of J'J)
    step_tol: float = 1e-14  # stalled when the accepted step |dq|_inf is below this
    radius: float = 1.0  # initial trust radius of the dogleg (|dq|_2 in qvel units: m and rad)


class IKResult(NamedTuple):
    q: jax.Array  # (nq,)
    residual: jax.Array  # (k,) stacked task residual at q
    residual_norm: jax.Array  # |r|_inf
    iterations: jax.Array
    converged: jax.Array  # bool


class _IterState(NamedTuple):
    """An iterate of :func:`levenberg_marquardt` or :func:`powell_dogleg`;
    ``step`` is the LM damping lambda or the dogleg's trust radius."""

    q: jax.Array
    r: jax.Array
    J: jax.Array
    cost: jax.Array
    step: jax.Array
    it: jax.Array
    done: jax.Array


def _accepted(st: _IterState, ok, q_new, r_new, J_new, cost_new):
    """(q, r, J, cost) of the new point where ``ok``, else of the old."""
    return tuple(jnp.where(ok, new, old) for new, old in ((q_new, st.q), (r_new, st.r), (J_new, st.J),
                                                            (cost_new, st.cost)))


def levenberg_marquardt(
    residual_fn: Callable[[jax.Array], tuple[jax.Array, jax.Array]],
    retract: Callable[[jax.Array, jax.Array], jax.Array],
    q0: jax.Array,
    settings: IKSettings | None = None,
) -> IKResult:
    """Minimise 1/2 |r(q)|^2 from q0.

    Step: (J'J + lam diag(J'J + 1e-9)) dq = -J'r (Marquardt's scaling);
    accept when the cost falls (lam / 3), else reject (lam x 4).
    """
    s = IKSettings() if settings is None else settings
    r0, J0 = residual_fn(q0)
    lam0 = jnp.asarray(s.damping, r0.dtype)
    st = _IterState(q0, r0, J0, 0.5 * r0 @ r0, lam0, jnp.zeros((), jnp.int32), jnp.max(jnp.abs(r0)) <= s.tol)

    def body(st: _IterState) -> _IterState:
        JtJ = st.J.T @ st.J
        g = st.J.T @ st.r
        D = jnp.diag(JtJ) + 1e-9
        dq = -jnp.linalg.solve(JtJ + st.step * jnp.diag(D), g)
        q_new = retract(st.q, dq)
        r_new, J_new = residual_fn(q_new)
        cost_new = 0.5 * r_new @ r_new
        ok = jnp.isfinite(cost_new) & (cost_new < st.cost)
        q, r, J, cost = _accepted(st, ok, q_new, r_new, J_new, cost_new)
        lam = jnp.where(ok, jnp.maximum(st.step / 3.0, 1e-15), jnp.minimum(st.step * 4.0, 1e12))
        converged = jnp.max(jnp.abs(r)) <= s.tol
        stalled = (ok & (jnp.max(jnp.abs(dq)) < s.step_tol)) | (st.step >= 1e12)
        return _IterState(q, r, J, cost, lam, st.it + 1, converged | stalled)

    st = jax.lax.while_loop(lambda st: (~st.done) & (st.it < s.max_iter), body, st)
    norm = jnp.max(jnp.abs(st.r))
    return IKResult(st.q, st.r, norm, st.it, norm <= s.tol)


def powell_dogleg(
    residual_fn: Callable[[jax.Array], tuple[jax.Array, jax.Array]],
    retract: Callable[[jax.Array, jax.Array], jax.Array],
    solve: Callable[[jax.Array, jax.Array], jax.Array],
    q0: jax.Array,
    settings: IKSettings | None = None,
) -> IKResult:
    """Solve the square system r(q) = 0 from q0 by Powell's dogleg (the hybrid
    method of MINPACK's hybrj; Nocedal and Wright, Numerical Optimization,
    Alg. 4.1 and Sec. 4.1): the Newton step dq_N = -J^-1 r where it fits the
    trust radius, else the path from the Cauchy step -|g|^2 / |J g|^2 g
    (g = J'r) towards it, cut at the radius. The step is accepted when the
    cost 1/2 |r|^2 falls by at least 1e-4 of the fall the linear model
    predicts; the radius shrinks to |dq| / 4 below 1/4 of it and doubles
    above 3/4 on a step at the radius.

    ``solve(J, b)`` = J^-1 b: here the structured
    :func:`jaxcam.solvers.block_inverse.block_solve`, no LAPACK. Same result
    type and stopping rules as :func:`levenberg_marquardt`.
    """
    s = IKSettings() if settings is None else settings
    r0, J0 = residual_fn(q0)
    dt = r0.dtype
    st = _IterState(q0, r0, J0, 0.5 * r0 @ r0, jnp.asarray(s.radius, dt), jnp.zeros((), jnp.int32),
                      jnp.max(jnp.abs(r0)) <= s.tol)

    def body(st: _IterState) -> _IterState:
        dq_n = -solve(st.J, st.r)
        g = st.J.T @ st.r
        Jg = st.J @ g
        dq_c = -(g @ g) / jnp.maximum(Jg @ Jg, 1e-300) * g
        n_n, n_c = jnp.linalg.norm(dq_n), jnp.linalg.norm(dq_c)
        # on the segment dq_c + tau (dq_n - dq_c), the tau in [0, 1] that reaches the radius
        d = dq_n - dq_c
        a, b, c = d @ d, 2.0 * dq_c @ d, n_c**2 - st.step**2
        tau = (-b + jnp.sqrt(jnp.maximum(b * b - 4.0 * a * c, 0.0))) / jnp.maximum(2.0 * a, 1e-300)
        dq = jnp.where(n_n <= st.step, dq_n,
                       jnp.where(n_c >= st.step, st.step / jnp.maximum(n_c, 1e-300) * dq_c, dq_c + tau * d))
        r_lin = st.r + st.J @ dq
        predicted = st.cost - 0.5 * r_lin @ r_lin
        q_new = retract(st.q, dq)
        r_new, J_new = residual_fn(q_new)
        cost_new = 0.5 * r_new @ r_new
        ratio = (st.cost - cost_new) / jnp.maximum(predicted, 1e-300)
        ok = jnp.isfinite(cost_new) & (cost_new < st.cost) & (ratio > 1e-4)
        n_dq = jnp.linalg.norm(dq)
        radius = jnp.where(ratio < 0.25, 0.25 * n_dq,
                           jnp.where((ratio > 0.75) & (n_dq >= 0.99 * st.step), 2.0 * st.step, st.step))
        radius = jnp.where(jnp.isfinite(ratio), radius, 0.25 * n_dq)
        q, r, J, cost = _accepted(st, ok, q_new, r_new, J_new, cost_new)
        converged = jnp.max(jnp.abs(r)) <= s.tol
        stalled = (ok & (jnp.max(jnp.abs(dq)) < s.step_tol)) | (radius < s.step_tol)
        return _IterState(q, r, J, cost, radius, st.it + 1, converged | stalled)

    st = jax.lax.while_loop(lambda st: (~st.done) & (st.it < s.max_iter), body, st)
    norm = jnp.max(jnp.abs(st.r))
    return IKResult(st.q, st.r, norm, st.it, norm <= s.tol)


# --- the planner's whole-body tasks -------------------------------------------


class TaskSpec(NamedTuple):
    """Static task description built from a Robot (indices only)."""

    sole_sites: tuple[int, int]  # left, right
    base_body: int
    posture_qpos: tuple[int, ...]  # qpos indices of the free joints q_f
    posture_dof: tuple[int, ...]  # their dof indices


def task_block_pattern(tree: kin.KinTree, spec: TaskSpec, leg_dofs) -> BlockPattern | None:
    """The block structure of the square task Jacobian (rows in the order of
    :func:`whole_body_residual`) for :func:`jaxcam.solvers.block_inverse.block_inverse`:
    each sole's 6 rows against its own leg's 6 dofs (``leg_dofs`` (2, 6),
    left first), the rest against the rest. None when J is not square or a
    sole's kinematic chain holds a dof of the other leg (then D is not block
    diagonal and the dense inverse is used)."""
    legs = np.asarray(leg_dofs, dtype=int).reshape(2, -1)
    k = 18 + len(spec.posture_dof)
    if k != tree.nv or legs.shape[1] != 6:
        return None
    chains = kin.chain_mask(tree)
    for side in range(2):
        if np.any(chains[tree.site_body[spec.sole_sites[side]], legs[1 - side]]):
            return None
    sole_rows = (tuple(range(6, 12)), tuple(range(12, 18)))
    rest_rows = tuple(range(6)) + tuple(range(18, k))
    rest_cols = tuple(int(d) for d in range(tree.nv) if d not in set(legs.ravel().tolist()))
    pattern = BlockPattern(sole_rows, tuple(tuple(int(d) for d in leg) for leg in legs), rest_rows, rest_cols)
    check_pattern(pattern, k)
    return pattern


def task_spec(robot) -> TaskSpec:
    """Indices of the planner's IK tasks for a :class:`jaxcam.Robot`."""
    m = robot.mj_model
    jids = [m.joint(name).id for name in robot.free_joints]
    return TaskSpec(
        sole_sites=(robot.site_id("left_sole"), robot.site_id("right_sole")),
        base_body=1,
        posture_qpos=tuple(int(m.jnt_qposadr[j]) for j in jids),
        posture_dof=tuple(int(m.jnt_dofadr[j]) for j in jids),
    )


class PoseTargets(NamedTuple):
    """Targets of the whole-body IK, world frame, SI units."""

    com: jax.Array  # (3,)
    base_rot: jax.Array  # (3, 3)
    sole_pos: jax.Array  # (2, 3) left, right
    sole_rot: jax.Array  # (2, 3, 3)
    posture: jax.Array  # (n_f,) free-joint angles


def _orientation_task(R, R_t, J_omega):
    e = so3_log(R @ R_t.T)
    return e, so3_left_jacobian_inv(e) @ J_omega


def whole_body_residual(tree: kin.KinTree, spec: TaskSpec, q: jax.Array, t: PoseTargets):
    """Stacked residual [CoM; base rot; left sole (pos, rot); right sole; q_f] and its (k, nv) Jacobian."""
    fr = kin.forward_kinematics(tree, q)
    comp = kin.composite_inertias(tree, fr)
    res = [comp.total_com - t.com]
    jac = [kin.com_jacobian(tree, fr, comp)]
    Jb = kin.body_jacobian(tree, fr, spec.base_body)
    e, Je = _orientation_task(fr.xmat[spec.base_body], t.base_rot, Jb[3:])
    res.append(e)
    jac.append(Je)
    for k, site in enumerate(spec.sole_sites):
        Js = kin.site_jacobian(tree, fr, site)
        res.append(fr.site_xpos[site] - t.sole_pos[k])
        jac.append(Js[:3])
        e, Je = _orientation_task(fr.site_xmat[site], t.sole_rot[k], Js[3:])
        res.append(e)
        jac.append(Je)
    if spec.posture_qpos:
        qi = np.asarray(spec.posture_qpos)
        res.append(q[qi] - t.posture)
        sel = np.zeros((len(qi), tree.nv))
        sel[np.arange(len(qi)), np.asarray(spec.posture_dof)] = 1.0
        jac.append(jnp.asarray(sel, q.dtype))
    return jnp.concatenate(res), jnp.concatenate(jac, axis=0)


def whole_body_ik(
    tree: kin.KinTree, spec: TaskSpec, q0: jax.Array, targets: PoseTargets, settings: IKSettings | None = None,
    blocks: BlockPattern | None = None,
) -> IKResult:
    """IK of eq. (17) at one waypoint from q0 (warm start: the previous waypoint's q).

    With ``blocks`` (the square task Jacobian's structure,
    :func:`task_block_pattern`) Powell's dogleg on the square system, its
    Newton steps by :func:`jaxcam.solvers.block_inverse.block_solve`;
    without, Levenberg-Marquardt on the normal equations.
    Differentiable in forward and reverse mode by the implicit function
    theorem (:func:`_ik_solve`), not through the iterations.
    """
    s = IKSettings() if settings is None else settings
    return _ik_solve(spec, blocks, tree, targets, q0, s)


def _ik_solve(spec: TaskSpec, blocks: BlockPattern | None, tree, targets, q0, s) -> IKResult:
    """The solve, its q differentiated in (tree, targets), in both modes, by
    the implicit function theorem (:func:`jaxcam.solvers.implicit.root`) in
    the tangent space at the solution q*: the variable is the velocity v that
    moves q* to retract(q*, v), zero at the solution, and the optimality
    function the normal equations J(q*)' r(retract(q*, v)) = 0 (the least
    squares solution where r(q*) != 0), so that dv = -(J'J)^-1 J' (dr/dtheta)
    dtheta, dq = (d retract / dv) dv. q0 and the settings carry no derivative
    (the solution does not depend on them); the residual's tangent is its own
    first-order change."""
    residual = lambda tr, q, tg: whole_body_residual(tr, spec, q, tg)  # noqa: E731
    retract = lambda tr, q, v: kin.integrate_qpos(tr, q, v, 1.0)  # noqa: E731

    def solver(init, theta):
        (tr, tg), (q_start, settings) = theta, init
        r = lambda q: residual(tr, q, tg)  # noqa: E731
        move = lambda q, dq: retract(tr, q, dq)  # noqa: E731
        if blocks is None:
            out = levenberg_marquardt(r, move, q_start, settings)
        else:
            out = powell_dogleg(r, move, lambda J, b: block_solve(blocks, J, b), q_start, settings)
        return jnp.zeros(tr.nv, out.q.dtype), out

    def optimality(v, theta, out):
        tr, tg = theta
        J = jax.lax.stop_gradient(residual(tr, out.q, tg)[1])
        return J.T @ residual(tr, retract(tr, out.q, v), tg)[0]

    def linear_solve(v, theta, out):
        J = residual(theta[0], out.q, theta[1])[1]
        JtJ = J.T @ J
        M = JtJ + 1e-12 * jnp.trace(JtJ) / JtJ.shape[0] * jnp.eye(JtJ.shape[0], dtype=JtJ.dtype)
        return (lambda matvec, b: jnp.linalg.solve(M, b)), None

    def aux_jvp(v, theta, out, v_dot, theta_dot):
        _, q_dot = jax.jvp(lambda v: retract(theta[0], out.q, v), (v,), (v_dot,))
        _, r_dot = jax.jvp(lambda v, th: residual(th[0], retract(th[0], out.q, v), th[1])[0], (v, theta),
                           (v_dot, theta_dot))
        return implicit.zero_tangents(out)._replace(q=q_dot, residual=r_dot)

    return implicit.root(solver, optimality, linear_solve, aux_jvp)((q0, s), (tree, targets))[1]
