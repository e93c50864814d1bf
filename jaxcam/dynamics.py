"""Whole-body inverse dynamics and the contact wrenches a plan implies.

The joint torques of a planned motion are what decides whether the robot
can execute it (issue: feasibility from the robot's own limits). Two pieces,
both single-instance and jittable (``jax.vmap`` them over samples or gaits):

* :func:`inverse_dynamics`: the generalised force ``M(q) q_ddot + c(q, q_dot)
  + D q_dot - sum_i J_i' w_i`` that produces ``q_ddot`` under gravity and the
  external wrenches ``w_i`` (MuJoCo's ``mj_inverse`` minus the wrenches'
  generalised forces, with ``M`` including the armature and ``D`` the joint
  damping). Newton-Euler in the world frame (Featherstone's spatial form at
  the world origin): each body's spatial acceleration sums its chain's motion
  subspaces, ``a = sum_d S_d q_ddot_d + S_d_dot q_dot_d``; the body's wrench is
  ``F = m (a_c - g)``, ``N = I omega_dot + omega x I omega`` about its CoM; the
  backward pass is a subtree sum of wrenches about the world origin, and each
  dof takes its subspace's share, ``tau_d = S_d . W_subtree``. On a floating
  base with consistent contact wrenches the six base rows vanish: that is the
  Newton-Euler equation of the whole body (the centroidal dynamics).
* :func:`contact_wrenches`: the soles' wrenches from the centroidal wrench
  the plan demands: force ``f = m (x_ddot - g)`` (eq. 5) at the multi-body
  CoP ``p`` (eq. 6) with the moment ``tau_p = l_c_dot - (p - x) x f`` about it
  (only its z part is non-zero where ``p`` is the CoP of eq. 6). In single
  support all of it acts on the stance sole. In double support each sole
  carries the share ``s_i`` of the whole wrench (force and free moment), and
  its CoP ``p_i`` is its centre shifted by the same offset ``d``:
  ``p_i = c_i + d``, ``d = p - (s_L c_L + s_R c_R)``; then ``sum_i s_i p_i = p``,
  so the two wrenches sum to the centroidal one exactly. The share of the
  right sole ``alpha = s_R`` follows the CoP along the line between the sole
  centres (its projection there, as the desired CoP moves from the rear to the
  front foot) and is clipped into the interval of shares for which both
  soles' CoPs lie inside their soles, which is non-empty whenever ``p`` lies
  in the support polygon of two equal rectangles: so each foot's CoP is
  inside its sole when the total CoP is. Equal shares of every force
  component give both soles the friction ratio of the total force, the
  least any split can give the more loaded one.

Friction (:func:`friction_ratio`): a loaded sole needs ``f_z > 0`` and
``|f_xy| <= mu f_z`` (Coulomb, ``mu`` from the robot YAML).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import gait
from jaxcam.kinematics import (
    FrameRates,
    Frames,
    KinTree,
    chain_mask,
    dof_is_rotational,
    forward_kinematics,
    frame_rates,
    subtree_mask,
    _body_inertias,
)

GRAVITY_VEC = (0.0, 0.0, -gait.GRAVITY)  # m/s^2, world frame z up (MuJoCo's default opt.gravity)


class ExternalWrenches(NamedTuple):
    """Wrenches the environment applies to bodies: ``force`` (k, 3) and ``moment``
    (k, 3) about ``point`` (k, 3), world frame, on ``body`` (k,) (static ints)."""

    body: tuple[int, ...]
    point: jax.Array
    force: jax.Array
    moment: jax.Array


def _subspaces(tree: KinTree, fr: Frames, rates: FrameRates):
    """Motion subspaces S_d = (omega; v at the world origin) per unit rate, and S_d_dot."""
    rot = dof_is_rotational(tree)[:, None]
    w = jnp.where(rot, fr.dof_axis, 0.0)
    v = jnp.where(rot, jnp.cross(fr.dof_anchor, fr.dof_axis), fr.dof_axis)
    w_dot = jnp.where(rot, rates.dof_axis, 0.0)
    v_dot = jnp.where(rot, jnp.cross(rates.dof_anchor, fr.dof_axis) + jnp.cross(fr.dof_anchor, rates.dof_axis),
                      rates.dof_axis)
    return w, v, w_dot, v_dot


def body_accelerations(tree: KinTree, fr: Frames, rates: FrameRates, qvel: jax.Array, qacc: jax.Array):
    """(omega_dot, a0), each (nbody, 3): every body's angular acceleration and the
    derivative of its spatial velocity at the world origin (``v0`` of
    :class:`jaxcam.kinematics.FrameRates`); a point p fixed on body b then
    accelerates at ``a0 + omega_dot x p + omega x p_dot``."""
    w, v, w_dot, v_dot = _subspaces(tree, fr, rates)
    C = jnp.asarray(chain_mask(tree), qacc.dtype)
    omega_dot = C @ (w * qacc[:, None] + w_dot * qvel[:, None])
    a0 = C @ (v * qacc[:, None] + v_dot * qvel[:, None])
    return omega_dot, a0


def inverse_dynamics(tree: KinTree, qpos: jax.Array, qvel: jax.Array, qacc: jax.Array,
                     external: ExternalWrenches | None = None, gravity=GRAVITY_VEC) -> jax.Array:
    """(nv,) generalised force ``M q_ddot + c + D q_dot - sum J' w`` (see the module docstring).

    Equals MuJoCo's ``mj_inverse`` ``qfrc_inverse`` (constraints disabled)
    minus ``J(point)' [force; moment]`` of each external wrench."""
    return inverse_dynamics_from_frames(tree, forward_kinematics(tree, qpos), qvel, qacc, external, gravity)


def inverse_dynamics_from_frames(tree: KinTree, fr: Frames, qvel: jax.Array, qacc: jax.Array,
                                 external: ExternalWrenches | None = None, gravity=GRAVITY_VEC) -> jax.Array:
    """:func:`inverse_dynamics` at placed frames ``fr`` (forward kinematics of qpos)."""
    rates = frame_rates(tree, fr, qvel)
    omega_dot, a0 = body_accelerations(tree, fr, rates, qvel, qacc)
    m = tree.body_mass
    c = fr.xipos
    c_dot = rates.v0 + jnp.cross(rates.omega, c)
    a_c = a0 + jnp.cross(omega_dot, c) + jnp.cross(rates.omega, c_dot)
    g = jnp.asarray(gravity, qacc.dtype)
    F = m[:, None] * (a_c - g)  # (nbody, 3) force each body needs
    I = _body_inertias(tree, fr)  # about each body's CoM, world axes
    Iw = jnp.einsum("bij,bj->bi", I, rates.omega)
    N = jnp.einsum("bij,bj->bi", I, omega_dot) + jnp.cross(rates.omega, Iw)
    M = N + jnp.cross(c, F)  # about the world origin
    if external is not None:
        idx = np.asarray(external.body, dtype=int)
        F = F.at[idx].add(-external.force)
        M = M.at[idx].add(-(external.moment + jnp.cross(external.point, external.force)))
    S = jnp.asarray(subtree_mask(tree), qacc.dtype)
    F_sub, M_sub = S @ F, S @ M
    w, v, _, _ = _subspaces(tree, fr, rates)
    db = np.asarray(tree.dof_body, dtype=int)
    tau = jnp.sum(w * M_sub[db], axis=1) + jnp.sum(v * F_sub[db], axis=1)
    return tau + tree.dof_armature * qacc + tree.dof_damping * qvel


# --- contact wrenches of a plan ---------------------------------------------------


class ContactWrenches(NamedTuple):
    """The two soles' wrenches at one time (left first)."""

    force: jax.Array  # (2, 3) world frame
    moment: jax.Array  # (2, 3) about each sole's CoP
    cop: jax.Array  # (2, 3) each sole's CoP (on its contact plane)
    share: jax.Array  # (2,) share of the centroidal wrench each sole carries (0 off the ground)


def _share_interval(a, b, yaw, half):
    """Shares alpha in [0, 1] for which d = a - alpha b lies in the rectangle
    ``half`` (2,) turned by ``yaw``: (lo, hi), lo > hi when there is none."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    u = jnp.stack([c * a[0] + s * a[1], -s * a[0] + c * a[1]])  # R' a
    v = jnp.stack([c * b[0] + s * b[1], -s * b[0] + c * b[1]])
    small = jnp.abs(v) < 1e-12
    vs = jnp.where(small, 1.0, v)
    e1, e2 = (u - half) / vs, (u + half) / vs
    inside = jnp.abs(u) <= half  # v = 0: every alpha or none
    lo = jnp.where(small, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(e1, e2))
    hi = jnp.where(small, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(e1, e2))
    return jnp.max(lo), jnp.min(hi)


def right_share(cop_xy, centre_xy, yaw, half) -> jax.Array:
    """Double support: the right sole's share alpha of the centroidal wrench (module docstring).

    ``centre_xy`` (2, 2), ``yaw`` (2,), ``half`` (2, 2): the soles, left first."""
    a = cop_xy - centre_xy[0]
    b = centre_xy[1] - centre_xy[0]
    ref = jnp.clip(jnp.dot(a, b) / jnp.maximum(jnp.dot(b, b), 1e-12), 0.0, 1.0)
    lo_l, hi_l = _share_interval(a, b, yaw[0], half[0])
    lo_r, hi_r = _share_interval(a, b, yaw[1], half[1])
    lo = jnp.maximum(jnp.maximum(lo_l, lo_r), 0.0)
    hi = jnp.minimum(jnp.minimum(hi_l, hi_r), 1.0)
    return jnp.where(lo <= hi, jnp.clip(ref, lo, hi), ref)


def contact_wrenches(support, com, force, cam_rate, cop, sole_centre, sole_yaw, half) -> ContactWrenches:
    """The soles' wrenches at one sample (module docstring).

    ``support``: gait support code; ``com`` (3,); ``force`` (3,) = m (x_ddot - g);
    ``cam_rate`` (3,); ``cop`` (3,) the multi-body CoP on the contact plane;
    ``sole_centre`` (2, 3), ``sole_yaw`` (2,), ``half`` (2, 2): the soles, left first."""
    tau_p = cam_rate - jnp.cross(cop - com, force)  # moment about the CoP
    alpha = right_share(cop[:2], sole_centre[:, :2], sole_yaw, half)
    alpha = jnp.where(support == gait.SUPPORT_LEFT, 0.0, jnp.where(support == gait.SUPPORT_RIGHT, 1.0, alpha))
    share = jnp.stack([1.0 - alpha, alpha])
    free = (support == gait.SUPPORT_FLIGHT) | gait.no_contact_force(force)  # no sole carries no force
    share = jnp.where(free, 0.0, share)
    d = cop - (share[0] * sole_centre[0] + share[1] * sole_centre[1])
    d = jnp.where(free, 0.0, d)
    foot_cop = sole_centre + d[None]  # sum_i share_i foot_cop_i = cop (on flat ground, z = the soles')
    return ContactWrenches(share[:, None] * force[None], share[:, None] * tau_p[None], foot_cop, share)


def friction_ratio(w: ContactWrenches, mu) -> jax.Array:
    """(2,) |f_xy| / (mu f_z) of each loaded sole (0 unloaded, inf where a loaded
    sole would have to pull: f_z <= 0)."""
    fz = w.force[:, 2]
    ft = jnp.sqrt(jnp.sum(w.force[:, :2] ** 2, axis=1) + 1e-30)  # smooth at zero
    ratio = jnp.where(fz > 0.0, ft / (mu * jnp.where(fz > 0.0, fz, 1.0)), jnp.inf)
    return jnp.where(w.share > 0.0, ratio, 0.0)
