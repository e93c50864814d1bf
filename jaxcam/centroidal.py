"""The centroidal momentum matrix A_G and its time derivative (paper eq. 2).

h_G = A_G(q) qvel, with h_G = [m x_dot ; l_c] the linear momentum and the
centroidal angular momentum (CAM) about the CoM, world-aligned. A_G is
(6, nv): linear rows first, then the angular rows ``A_l`` of eq. (2).
Built from composite inertias and motion subspaces (Orin and Goswami, the
paper's [23]): for a dof d whose subtree s has mass m_s, CoM c_s and
rotational inertia I_s (about c_s), a unit rate moves c_s at
v = axis x (c_s - anchor) (rotational dof) or v = axis (translational), and

    A_G[:3, d] = m_s v,
    A_G[3:, d] = I_s axis [rotational only] + m_s (c_s - G) x v.

Time derivatives (A_G_dot, J_dot) are these closed forms differentiated by
hand along q(t) (:func:`task_jacobian_rates`: each body's spatial velocity,
axis_dot = omega x axis, the anchors' and subtree CoMs' velocities, the
composite inertias' rates); the tests check them against finite
differences, MuJoCo's frame accelerations and the forward-mode derivative
(``jax.jvp`` with tangent ``qpos_derivative``), which costs three times as much.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam.kinematics import (
    Composite,
    FrameRates,
    Frames,
    KinTree,
    body_jacobian,
    com_jacobian,
    composite_inertias,
    composite_rates,
    dof_is_rotational,
    forward_kinematics,
    frame_jacobian_rate,
    frame_rates,
    site_jacobian,
)


def cmm_from_frames(tree: KinTree, fr: Frames, comp: Composite | None = None) -> jax.Array:
    """(6, nv) A_G from placed frames; see the module docstring."""
    comp = composite_inertias(tree, fr) if comp is None else comp
    db = np.asarray(tree.dof_body, dtype=int)
    ms = comp.mass[db]
    cs = comp.com[db] - comp.total_com  # subtree CoM relative to G
    Is = comp.inertia[db]
    rot = dof_is_rotational(tree)[:, None]
    anchor = fr.dof_anchor - comp.total_com
    v = jnp.where(rot, jnp.cross(fr.dof_axis, cs - anchor), fr.dof_axis)
    lin = ms[:, None] * v
    ang = ms[:, None] * jnp.cross(cs, v) + jnp.where(rot, jnp.einsum("dij,dj->di", Is, fr.dof_axis), 0.0)
    return jnp.concatenate([lin.T, ang.T], axis=0)


def cmm_rate_from_frames(tree: KinTree, fr: Frames, comp: Composite, rates: FrameRates,
                         comp_rates: Composite) -> jax.Array:
    """(6, nv) A_G_dot, :func:`cmm_from_frames` differentiated column by column
    along the velocity of ``rates`` (``comp_rates`` = :func:`composite_rates`)."""
    db = np.asarray(tree.dof_body, dtype=int)
    ms = comp.mass[db]
    cs = comp.com[db] - comp.total_com
    cs_dot = comp_rates.com[db] - comp_rates.total_com
    rot = dof_is_rotational(tree)[:, None]
    lever = comp.com[db] - fr.dof_anchor  # c_s - anchor
    lever_dot = comp_rates.com[db] - rates.dof_anchor
    v = jnp.where(rot, jnp.cross(fr.dof_axis, lever), fr.dof_axis)
    v_dot = jnp.where(rot, jnp.cross(rates.dof_axis, lever) + jnp.cross(fr.dof_axis, lever_dot), rates.dof_axis)
    lin = ms[:, None] * v_dot
    spin = jnp.einsum("dij,dj->di", comp_rates.inertia[db], fr.dof_axis) + jnp.einsum(
        "dij,dj->di", comp.inertia[db], rates.dof_axis)
    ang = ms[:, None] * (jnp.cross(cs_dot, v) + jnp.cross(cs, v_dot)) + jnp.where(rot, spin, 0.0)
    return jnp.concatenate([lin.T, ang.T], axis=0)


def centroidal_momentum_matrix(tree: KinTree, qpos: jax.Array) -> jax.Array:
    """(6, nv) A_G(qpos): rows [m x_dot; l_c] per unit qvel, about the CoM."""
    return cmm_from_frames(tree, forward_kinematics(tree, qpos))


def centroidal_momentum_matrix_and_rate(
    tree: KinTree, qpos: jax.Array, qvel: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(A_G, A_G_dot), both (6, nv), at state (qpos, qvel)."""
    fr = forward_kinematics(tree, qpos)
    comp = composite_inertias(tree, fr)
    rates = frame_rates(tree, fr, qvel)
    return cmm_from_frames(tree, fr, comp), cmm_rate_from_frames(tree, fr, comp, rates,
                                                                 composite_rates(tree, fr, comp, rates))


class TaskTerms(NamedTuple):
    """Everything the planner needs at one state, with time derivatives.

    Jacobians are (6, nv) [linear; angular] in the world frame, except
    ``J_com`` (3, nv). ``*_dot`` are d/dt along (qpos, qvel); ``J_dot @ qvel``
    is the usual "Jdot v" bias acceleration.
    """

    com: jax.Array  # (3,)
    site_xpos: jax.Array  # (ns, 3) for the requested sites
    site_xmat: jax.Array  # (ns, 3, 3)
    base_xpos: jax.Array  # (3,)
    base_xmat: jax.Array  # (3, 3)
    J_com: jax.Array  # (3, nv)
    J_base: jax.Array  # (6, nv) root body origin
    J_sites: jax.Array  # (ns, 6, nv)
    A_G: jax.Array  # (6, nv)
    J_com_dot: jax.Array
    J_base_dot: jax.Array
    J_sites_dot: jax.Array
    A_G_dot: jax.Array


def task_jacobians(tree: KinTree, qpos: jax.Array, sites: Sequence[int], base_body: int = 1):
    """(poses, Jacobians) of :class:`TaskTerms` without the time derivatives:
    ((com, site_xpos, site_xmat, base_xpos, base_xmat), (J_com, J_base, J_sites, A_G)).
    Linearise it (``jax.linearize``) to get the derivatives along any q_dot,
    or see :func:`task_jacobian_rates`."""
    fr = forward_kinematics(tree, qpos)
    return task_jacobians_from_frames(tree, fr, composite_inertias(tree, fr), sites, base_body)


def task_jacobians_from_frames(tree: KinTree, fr: Frames, comp: Composite, sites: Sequence[int], base_body: int = 1):
    """:func:`task_jacobians` from placed frames and their composite inertias."""
    J_com = com_jacobian(tree, fr, comp)
    J_base = body_jacobian(tree, fr, base_body)
    J_sites = jnp.stack([site_jacobian(tree, fr, s) for s in sites])
    A_G = cmm_from_frames(tree, fr, comp)
    poses = (comp.total_com, fr.site_xpos[np.asarray(sites)], fr.site_xmat[np.asarray(sites)],
             fr.xpos[base_body], fr.xmat[base_body])
    return poses, (J_com, J_base, J_sites, A_G)


def task_jacobian_rates(tree: KinTree, fr: Frames, comp: Composite, qvel: jax.Array, sites: Sequence[int],
                        base_body: int = 1):
    """(J_com_dot, J_base_dot, J_sites_dot, A_G_dot): the time derivatives of
    :func:`task_jacobians` along qvel in closed form (:func:`frame_rates`,
    :func:`composite_rates`), the same numbers as its JVP along
    ``qpos_derivative(qvel)`` (tested) at about a third of the cost."""
    rates = frame_rates(tree, fr, qvel)
    comp_rates = composite_rates(tree, fr, comp, rates)
    A_G_dot = cmm_rate_from_frames(tree, fr, comp, rates, comp_rates)
    J_com_dot = A_G_dot[:3] / comp.mass[0]  # J_com = A_G's linear rows / M
    J_base_dot = frame_jacobian_rate(tree, fr, rates, base_body, fr.xpos[base_body])
    sb = np.asarray(tree.site_body, dtype=int)
    J_sites_dot = jnp.stack([frame_jacobian_rate(tree, fr, rates, int(sb[s]), fr.site_xpos[s]) for s in sites])
    return J_com_dot, J_base_dot, J_sites_dot, A_G_dot


def task_terms(
    tree: KinTree, qpos: jax.Array, qvel: jax.Array, sites: Sequence[int], base_body: int = 1
) -> TaskTerms:
    """Poses, task Jacobians, A_G and all their time derivatives in one pass
    (the derivatives in closed form, :func:`task_jacobian_rates`).

    ``sites`` and ``base_body`` are static indices (tuples of ints).
    """
    fr = forward_kinematics(tree, qpos)
    comp = composite_inertias(tree, fr)
    poses, jacs = task_jacobians_from_frames(tree, fr, comp, tuple(sites), base_body)
    return TaskTerms(*poses, *jacs, *task_jacobian_rates(tree, fr, comp, qvel, tuple(sites), base_body))
