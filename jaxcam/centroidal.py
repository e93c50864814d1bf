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

Time derivatives (A_G_dot, J_dot) are exact forward-mode derivatives of these
closed forms along q(t) (``jax.jvp`` with tangent ``qpos_derivative``), not
finite differences and not autodiff through an integrator.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam.kinematics import (
    Composite,
    Frames,
    KinTree,
    body_jacobian,
    com_jacobian,
    composite_inertias,
    dof_is_rotational,
    forward_kinematics,
    qpos_derivative,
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


def centroidal_momentum_matrix(tree: KinTree, qpos: jax.Array) -> jax.Array:
    """(6, nv) A_G(qpos): rows [m x_dot; l_c] per unit qvel, about the CoM."""
    return cmm_from_frames(tree, forward_kinematics(tree, qpos))


def centroidal_momentum_matrix_and_rate(
    tree: KinTree, qpos: jax.Array, qvel: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(A_G, A_G_dot), both (6, nv), at state (qpos, qvel)."""
    dq = qpos_derivative(tree, qpos, qvel)
    return jax.jvp(lambda q: centroidal_momentum_matrix(tree, q), (qpos,), (dq,))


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
    Linearise it (``jax.linearize``) to get the derivatives along any q_dot."""
    fr = forward_kinematics(tree, qpos)
    comp = composite_inertias(tree, fr)
    J_com = com_jacobian(tree, fr, comp)
    J_base = body_jacobian(tree, fr, base_body)
    J_sites = jnp.stack([site_jacobian(tree, fr, s) for s in sites])
    A_G = cmm_from_frames(tree, fr, comp)
    poses = (comp.total_com, fr.site_xpos[np.asarray(sites)], fr.site_xmat[np.asarray(sites)],
             fr.xpos[base_body], fr.xmat[base_body])
    return poses, (J_com, J_base, J_sites, A_G)


def task_terms(
    tree: KinTree, qpos: jax.Array, qvel: jax.Array, sites: Sequence[int], base_body: int = 1
) -> TaskTerms:
    """Poses, task Jacobians, A_G and all their time derivatives in one pass.

    ``sites`` and ``base_body`` are static indices (tuples of ints).
    """
    dq = qpos_derivative(tree, qpos, qvel)
    (poses, jacs), (_, djacs) = jax.jvp(lambda q: task_jacobians(tree, q, tuple(sites), base_body), (qpos,), (dq,))
    return TaskTerms(*poses, *jacs, *djacs)
