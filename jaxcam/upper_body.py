"""The upper body holds the momentum: base orientation and free joints by resolved momentum control.

Section III holds the base's roll and pitch and the free joints q_f (arms,
torso, head) at the nominal posture, so the plan's CAM is whatever the legs
make. In the paper a motion optimizer then moves the base and the upper body
to realise the reference CAM of Algorithm 1's line 22 (Fig. 2, Sec. IV-C,
its ref. [25]). In flight that is physics, not a choice: with no contact the
CAM is conserved, and what the legs swing the rest of the body must swing back.

:func:`momentum_motion` gives the dense whole-body motion that does it, on the
full model (q_f free), along a time grid. The upper-body coordinates
u = (base orientation R_b, q_f), with rates u_dot = (omega_b in the world
frame, q_f_dot), are a state integrated along the grid; at each sample the IK
of eq. (17) solves the rest (base position, legs) for the planned CoM and
soles at that u (the planner's square task system, its base-orientation and
posture targets set to u). With the square task Jacobian J,
q_dot = J^-1 [x_dot_task; u_dot], so the CAM is affine in u_dot and its rate
in u_ddot (eqs. 19, 20 with the u rows apart):

    l_c     = A_l q_dot                  = l_0     + B u_dot,   B = A_l J^-1 S_u
    l_c_dot = A_l q_ddot + A_l_dot q_dot = l_0_dot + B u_ddot

(S_u: the task rows of u). Resolved momentum control (Kajita et al., IROS
2003) picks u_dot and u_ddot nearest, in the weights W, to their targets
(u_dot: the last sample's u_dot + dt u_ddot; u_ddot: a PD back to Section
III's base orientation and posture) subject to the CAM:

* the vertical CAM is zero (line 22: the paper zeroes the vertical
  reference), held exactly in contact and so also in flight, where it is
  conserved: the arms and the torso swing against the legs' yaw momentum;
* in flight, the CAM stays at its take-off value, exactly at both levels
  (no external moment; the CoM is ballistic by the 3D-DCM plan): what the
  legs swing, the arms, the torso and the base swing back;
* in contact, x and y follow line 22's reference, the CAM l_fix that the
  legs make with Section III's upper body (u_dot = its rates), plus the
  momentum of the base turning back upright, l_goal = l_fix - (kp / kd)
  B_b e_b (e_b the base's orientation error, B_b its columns of B): at the
  acceleration level l_c_dot = l_fix_dot + k (l_goal - l_c) with
  k = cam_gain f_z / (m g), so that after a touch-down the flight's
  difference returns as fast as the stance's contact force f_z (the
  planned CoM's) allows. The contact can supply only the moment that keeps
  the CoP on the sole: the rate is bounded to put the CoP of eq. (6)
  within ``cop_radius`` of the desired CoP (the planned one, as in the
  dense check), so where f_z vanishes (take-off, touch-down) so does the
  contact's rate, and the upper body holds what the legs' swing makes. It
  is a weighted task on that CoP (``cop_weight``, per m^2: a rate task
  weighted by 1 / f_z^2) beside the PD.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import dcm, gait, planner
from jaxcam.rotations import so3_exp, so3_log
from jaxcam.solvers import ik


class UpperBodySettings(NamedTuple):
    """Traced numbers of :func:`momentum_motion` (new values do not recompile)."""

    base_weight: float = 25.0  # W on the base's angular velocity, against 1 on each free joint's rate
    kp: float = 100.0  # 1/s^2, u_ddot's pull back to Section III's base orientation and posture
    kd: float = 20.0  # 1/s, its damping (critical at kp)
    cam_gain: float = 20.0  # 1/s at f_z = m g, the return of the CAM to line 22's reference in contact
    cop_weight: float = 1e6  # 1/m^2, the x-y task's weight on its CoP error in contact, against W per (rad/s^2)^2
    cop_radius: float = 0.03  # m, how far from the desired CoP the x-y CAM rate may put the CoP of eq. (6)


FORCE_FLOOR = 0.01
"""The CoP task's weight w / f_z^2 is capped at w / (FORCE_FLOOR m g)^2, where
f_z vanishes (a touch-down sample): there its rate target is zero anyway."""


POSITIVE = ("base_weight", "kd", "cop_weight")
"""The settings that must be > 0 (the weights, and kd, which the base's return
rate kp / kd divides by); the others must be >= 0."""


def check_settings(s: UpperBodySettings) -> UpperBodySettings:
    """``s`` if every field is a finite number in its range (:data:`POSITIVE`), else
    ValueError naming the field, its value and the range (the API boundary; inside jit the values are traced)."""
    for name in UpperBodySettings._fields:
        v = np.asarray(getattr(s, name), dtype=float)
        strict = name in POSITIVE
        if v.shape != () or not np.isfinite(v) or v < 0.0 or (strict and v == 0.0):
            raise ValueError(f"UpperBodySettings.{name} = {v!r}: must be a finite number {'> 0' if strict else '>= 0'}")
    return s


class UpperBody(NamedTuple):
    """:attr:`jaxcam.planner.PlannerModel.upper`: the full model the upper body moves on, and its settings."""

    model: planner.PlannerModel  # q_f free: nq, nv the full robot's; tasks as the planner's
    settings: UpperBodySettings


def _upper_rows(model: planner.PlannerModel) -> np.ndarray:
    """The task rows of u: base angular (3 to 6) and the free joints (18 on), the planner's row order."""
    return np.concatenate([np.arange(3, 6), 18 + np.arange(len(model.spec.posture_dof))])


def nearest(B, b, x_ref, w_inv):
    """argmin_x (x - x_ref)' W (x - x_ref) subject to B x = b, W = diag(1 / w_inv):
    x_ref + W^-1 B' (B W^-1 B')^-1 (b - B x_ref)."""
    BW = B * w_inv[None]
    return x_ref + BW.T @ jnp.linalg.solve(BW @ B.T, b - B @ x_ref)


def nearest_weighted(D, d, C, c, w_c, x_ref, w_inv):
    """argmin_x (x - x_ref)' W (x - x_ref) + w_c |C x - c|^2 subject to D x = d:
    :func:`nearest` in the metric H = W + w_c C'C from the point that
    minimises the cost alone, H^-1 (W x_ref + w_c C'c)."""
    H = jnp.diag(1.0 / w_inv) + w_c * C.T @ C
    x_free = jnp.linalg.solve(H, x_ref / w_inv + w_c * C.T @ c)
    HD = jnp.linalg.solve(H, D.T)  # H^-1 D'
    return x_free + HD @ jnp.linalg.solve(D @ HD, d - D @ x_free)


def contact_rate(rate_xy, x, f, p_ref, radius):
    """The x-y CAM rate nearest ``rate_xy`` that puts the CoP of eq. (6) within
    ``radius`` of the desired CoP ``p_ref`` (3,), for the CoM x and the contact
    force f (eq. 5) of the plan: the CoP moves by [-l_dot_y, l_dot_x] / f_z
    with the rate (:func:`jaxcam.dcm.cop_from_wrench`), so the bound is a disc
    of radius f_z radius about the rate that puts it on p_ref. Zero where f_z
    is not positive (no contact can supply a moment)."""
    fz = jnp.maximum(f[2], 0.0)
    fz_safe = jnp.where(fz > 0.0, fz, 1.0)
    xr = x.at[2].add(-p_ref[2])
    p0 = dcm.cop_from_wrench(xr, f.at[2].set(fz_safe), jnp.zeros(3, x.dtype))  # the CoP with no CAM rate
    d = p_ref[:2] - p0
    on_p = fz * jnp.stack([d[1], -d[0]])  # the rate that puts the CoP on p_ref
    off = rate_xy - on_p
    n = jnp.sqrt(jnp.sum(off**2) + 1e-300)
    return jnp.where(fz > 0.0, on_p + off * jnp.minimum(1.0, fz * radius / n), 0.0)


class MomentumSample(NamedTuple):
    """One sample of :func:`momentum_motion`."""

    q: jax.Array  # (nq,) the full model's MuJoCo layout
    qd: jax.Array  # (nv,)
    qdd: jax.Array
    cam: jax.Array  # (3,) l_c = A_l q_dot
    cam_rate: jax.Array  # (3,) A_l q_ddot + A_l_dot q_dot
    cam_fixed: jax.Array  # (3,) l_fix: the CAM of the legs' motion with Section III's upper body
    ik_residual: jax.Array
    ik_converged: jax.Array


def momentum_motion(um: planner.PlannerModel, s: UpperBodySettings, p: gait.GaitParams, st: gait.GaitStructure,
                    plan: dcm.DCMPlan, W: jax.Array, times: jax.Array, alive=None) -> MomentumSample:
    """The dense whole-body motion with the upper body holding the momentum
    (module docstring) at ``times`` (sorted, from the plan's start), on the
    full model ``um`` (:attr:`UpperBody.model`), from the nominal posture at
    rest. ``alive`` as :func:`jaxcam.planner.dynamics_along`'s. Returns every
    sample's :class:`MomentumSample`, stacked."""
    c = dcm.evaluate(plan, times)
    cop_ref = dcm.linear_between(plan.t, plan.P, times)  # the desired CoP (the dense check's)
    flight = jnp.asarray(gait.support_of_segments(st))[dcm.segment_index(plan.t, times)] == gait.SUPPORT_FLIGHT
    sc = planner.swing_schedule(p, st)
    rows = _upper_rows(um)
    n_u = rows.size
    fq = np.asarray(um.spec.posture_qpos, dtype=int)
    w_inv = jnp.concatenate([jnp.full(3, 1.0 / s.base_weight), jnp.ones(n_u - 3)]).astype(c.x.dtype)
    cap = ik.IKSettings().max_iter

    def step(carry, i):
        q_prev, qd_prev, qdd_prev, t_prev, jerk, ok, R_b, q_f, ud, udd, L_hold = carry
        dt = times[i] - t_prev
        # the upper-body state one step on (second order), its rate's prediction
        R_b = so3_exp(dt * ud[:3] + 0.5 * dt * dt * udd[:3]) @ R_b
        q_f = q_f + dt * ud[3:] + 0.5 * dt * dt * udd[3:]
        ud_pred = ud + dt * udd
        tp = planner.task_point(um, sc, st, W, c.x[i], c.xd[i], c.xdd[i], times[i])
        ud_nom, udd_nom = tp.xd[rows], tp.xdd[rows]  # Section III's: the base's yaw rate, q_f still
        targets = tp.targets._replace(base_rot=R_b, posture=q_f)
        q0 = planner.predict_configuration(um, q_prev, qd_prev, qdd_prev, dt, jerk)
        settings = None if alive is None else ik.IKSettings(max_iter=jnp.where(ok, cap, 0))
        res = ik.whole_body_ik(um.tree, um.spec, q0, targets, settings, um.blocks)
        at = planner.task_jacobians_at(um, res.q)
        J_inv, A_l = at.J_inv, at.A_l
        M = A_l @ J_inv  # (3, k): the CAM per unit task velocity
        B = M[:, rows]
        xd0, xdd0 = tp.xd.at[rows].set(0.0), tp.xdd.at[rows].set(0.0)
        fl = flight[i]
        # velocity level: in flight l_c = the take-off's (held), in contact l_c,z = 0
        L_0 = M @ xd0
        L_fix = L_0 + B @ ud_nom
        ud = jnp.where(fl, nearest(B, L_hold - L_0, ud_pred, w_inv), nearest(B[2:], -L_0[2:], ud_pred, w_inv))
        qd = J_inv @ xd0.at[rows].set(ud)
        L = L_0 + B @ ud
        # acceleration level; J_dot, A_l_dot are linear in q_dot, so those at the motion's
        # q_dot also differentiate l_fix (of q_dot_fix) along it
        J_dot, A_l_dot = planner.task_jacobian_rates_at(um, at, qd)
        qd_fix = J_inv @ xd0.at[rows].set(ud_nom)
        Ld_fix = M @ (xdd0.at[rows].set(udd_nom) - J_dot @ qd_fix) + A_l_dot @ qd_fix
        Ld_0 = M @ (xdd0 - J_dot @ qd) + A_l_dot @ qd
        e = jnp.concatenate([so3_log(R_b @ tp.targets.base_rot.T), q_f - tp.targets.posture])
        udd_ref = udd_nom - s.kp * e - s.kd * (ud - ud_nom)
        # x, y return to their goal as fast as the contact force allows (none at touch-down)
        f = um.mass * (c.xdd[i] + jnp.array([0.0, 0.0, gait.GRAVITY]))  # eq. (5)
        gain = s.cam_gain * jnp.maximum(f[2], 0.0) / (um.mass * gait.GRAVITY)
        # the CAM goal: the legs' plus the base turning back upright at kp / kd
        L_goal = L_fix[:2] - s.kp / s.kd * (B[:2, :3] @ e[:3])
        Ld_xy = contact_rate(Ld_fix[:2] + gain * (L_goal - L[:2]), c.x[i], f, cop_ref[i], s.cop_radius)
        w_cop = s.cop_weight / jnp.maximum(f[2], FORCE_FLOOR * um.mass * gait.GRAVITY) ** 2
        udd = jnp.where(fl, nearest(B, -Ld_0, udd_ref, w_inv),
                        nearest_weighted(B[2:], -Ld_0[2:], B[:2], Ld_xy - Ld_0[:2], w_cop, udd_ref, w_inv))
        qdd = J_inv @ (xdd0.at[rows].set(udd) - J_dot @ qd)
        ok = ok if alive is None else ok & res.converged
        out = MomentumSample(res.q, qd, qdd, L, A_l @ qdd + A_l_dot @ qd, L_fix, res.residual_norm, res.converged)
        L_hold = jnp.where(fl, L_hold, L)
        carry = (res.q, qd, qdd, times[i], planner.joint_jerk(qdd, qdd_prev, dt), ok, R_b, q_f, ud, udd, L_hold)
        return carry, out

    tp0 = planner.task_point(um, sc, st, W, c.x[0], c.xd[0], c.xdd[0], times[0])
    zero = jnp.zeros(um.tree.nv, c.x.dtype)
    z3 = jnp.zeros(3, c.x.dtype)
    ok0 = jnp.asarray(True if alive is None else alive)
    carry = (um.q_nominal, zero, zero, times[0], zero, ok0, tp0.targets.base_rot, um.q_nominal[fq],
             tp0.xd[rows], jnp.zeros(n_u, c.x.dtype), z3)
    return jax.lax.scan(step, carry, jnp.arange(times.shape[0]))[1]
