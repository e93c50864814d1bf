"""Forward kinematics and Jacobians of a kinematic tree, in JAX (jit, vmap).

Single-instance functions: one ``qpos`` (nq,) in, one result out; batch them
with ``jax.vmap``. The tree is a :class:`KinTree` pytree read from an MjModel
(:func:`kin_tree_from_mj_model`): counts and index maps are static (a change
recompiles), every number is traced (a new mass, offset or axis does not).

Velocity convention (MuJoCo's, used everywhere in jaxcam): for a free joint,
qvel = [v_origin (world frame), omega (body frame)]; each hinge contributes
its rate. Each velocity dof d is a *motion subspace*: a world-frame axis
``dof_axis[d]`` through ``dof_anchor[d]``, rotational (hinges, the free joint's
last three) or translational (the free joint's first three, slides). A point
p on a body moved by dof d moves at ``axis x (p - anchor)`` (rotational) or
``axis`` (translational) per unit rate; the Jacobians below are these columns,
masked by the body's chain of ancestors. This is the same column MuJoCo's
``mj_jac`` writes.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxcam.rotations import quat_integrate, quat_mul, quat_to_mat, skew

FREE, BALL, SLIDE, HINGE = (
    int(mujoco.mjtJoint.mjJNT_FREE),
    int(mujoco.mjtJoint.mjJNT_BALL),
    int(mujoco.mjtJoint.mjJNT_SLIDE),
    int(mujoco.mjtJoint.mjJNT_HINGE),
)


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "body_pos",
        "body_rot",
        "body_ipos",
        "body_irot",
        "body_mass",
        "body_inertia",
        "jnt_pos",
        "jnt_axis",
        "qpos0",
        "site_pos",
        "site_rot",
        "dof_armature",
        "dof_damping",
    ],
    meta_fields=[
        "nq",
        "nv",
        "body_parent",
        "body_jnt",
        "jnt_type",
        "jnt_qposadr",
        "jnt_dofadr",
        "dof_body",
        "site_body",
        "body_names",
        "site_names",
    ],
)
@dataclasses.dataclass(frozen=True)
class KinTree:
    """Static structure (meta fields) and traced numbers (data fields) of a tree.

    Shapes: nbody bodies (body 0 is the world), njnt joints, nsite sites.
    ``body_rot[b]`` is the rotation of body b's frame in its parent's frame
    (MuJoCo ``body_quat`` as a matrix); ``body_irot`` that of its inertial
    frame (``body_iquat``) in the body frame; ``body_inertia`` the principal
    moments (kg m^2).
    """

    # traced (jnp arrays)
    body_pos: jax.Array  # (nbody, 3)
    body_rot: jax.Array  # (nbody, 3, 3)
    body_ipos: jax.Array  # (nbody, 3)
    body_irot: jax.Array  # (nbody, 3, 3)
    body_mass: jax.Array  # (nbody,)
    body_inertia: jax.Array  # (nbody, 3)
    jnt_pos: jax.Array  # (njnt, 3)
    jnt_axis: jax.Array  # (njnt, 3)
    qpos0: jax.Array  # (nq,)
    site_pos: jax.Array  # (nsite, 3)
    site_rot: jax.Array  # (nsite, 3, 3)
    dof_armature: jax.Array  # (nv,) rotor inertia reflected to each dof (kg m^2), added to M's diagonal
    dof_damping: jax.Array  # (nv,) viscous joint damping (N m s/rad)
    # static (hashable tuples)
    nq: int
    nv: int
    body_parent: tuple[int, ...]
    body_jnt: tuple[tuple[int, ...], ...]
    jnt_type: tuple[int, ...]
    jnt_qposadr: tuple[int, ...]
    jnt_dofadr: tuple[int, ...]
    dof_body: tuple[int, ...]
    site_body: tuple[int, ...]
    body_names: tuple[str, ...]
    site_names: tuple[str, ...]

    @property
    def nbody(self) -> int:
        return len(self.body_parent)

    def body_id(self, name: str) -> int:
        return self.body_names.index(name)

    def site_id(self, name: str) -> int:
        return self.site_names.index(name)


def _quat_to_mat_np(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)


def kin_tree_from_mj_model(m: mujoco.MjModel) -> KinTree:
    """Parse-time preprocessing: read the static tree out of an MjModel."""
    for j in range(m.njnt):
        if m.jnt_type[j] == BALL:
            raise ValueError(f"joint {m.joint(j).name!r}: ball joints are not supported by jaxcam.kinematics")
        if m.jnt_type[j] == FREE and m.body_parentid[m.jnt_bodyid[j]] != 0:
            raise ValueError(f"joint {m.joint(j).name!r}: a free joint must belong to a child of the world")
    body_jnt = tuple(
        tuple(range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])) if m.body_jntnum[b] else ()
        for b in range(m.nbody)
    )
    f = lambda a: jnp.asarray(np.array(a, dtype=np.float64))  # noqa: E731
    return KinTree(
        body_pos=f(m.body_pos),
        body_rot=f([_quat_to_mat_np(q) for q in m.body_quat]),
        body_ipos=f(m.body_ipos),
        body_irot=f([_quat_to_mat_np(q) for q in m.body_iquat]),
        body_mass=f(m.body_mass),
        body_inertia=f(m.body_inertia),
        jnt_pos=f(m.jnt_pos),
        jnt_axis=f(m.jnt_axis),
        qpos0=f(m.qpos0),
        site_pos=f(m.site_pos.reshape(-1, 3)),
        site_rot=f([_quat_to_mat_np(q) for q in m.site_quat] or np.zeros((0, 3, 3))),
        dof_armature=f(m.dof_armature),
        dof_damping=f(m.dof_damping),
        nq=int(m.nq),
        nv=int(m.nv),
        body_parent=tuple(int(p) if b else -1 for b, p in enumerate(m.body_parentid)),
        body_jnt=body_jnt,
        jnt_type=tuple(int(t) for t in m.jnt_type),
        jnt_qposadr=tuple(int(a) for a in m.jnt_qposadr),
        jnt_dofadr=tuple(int(a) for a in m.jnt_dofadr),
        dof_body=tuple(int(b) for b in m.dof_bodyid),
        site_body=tuple(int(b) for b in m.site_bodyid),
        body_names=tuple(m.body(b).name for b in range(m.nbody)),
        site_names=tuple(m.site(s).name for s in range(m.nsite)),
    )


# ----------------------------------------------------------------------------
# Static index helpers (NumPy, cached on the static structure)
# ----------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _chain_mask(body_parent: tuple[int, ...], dof_body: tuple[int, ...]) -> np.ndarray:
    """(nbody, nv): 1 where dof d moves body b (d's body is b or an ancestor)."""
    nb, nv = len(body_parent), len(dof_body)
    anc = np.zeros((nb, nb), dtype=bool)
    for b in range(nb):
        a = b
        while a >= 0:
            anc[b, a] = True
            a = body_parent[a]
    return anc[:, np.asarray(dof_body, dtype=int)].astype(np.float64).reshape(nb, nv)


@functools.lru_cache(maxsize=64)
def _subtree_mask(body_parent: tuple[int, ...]) -> np.ndarray:
    """(nbody, nbody): S[i, j] = 1 where body j is in the subtree of body i."""
    nb = len(body_parent)
    S = np.zeros((nb, nb))
    for j in range(nb):
        a = j
        while a >= 0:
            S[a, j] = 1.0
            a = body_parent[a]
    return S


def dof_is_rotational(tree: KinTree) -> np.ndarray:
    """(nv,) bool, static: rotational (True) or translational motion subspace."""
    rot = np.zeros(tree.nv, dtype=bool)
    for j, t in enumerate(tree.jnt_type):
        d = tree.jnt_dofadr[j]
        if t == FREE:
            rot[d + 3 : d + 6] = True
        elif t == HINGE:
            rot[d] = True
    return rot


def chain_mask(tree: KinTree) -> np.ndarray:
    return _chain_mask(tree.body_parent, tree.dof_body)


def subtree_mask(tree: KinTree) -> np.ndarray:
    return _subtree_mask(tree.body_parent)


# ----------------------------------------------------------------------------
# Forward kinematics
# ----------------------------------------------------------------------------


class Frames(NamedTuple):
    """World-frame placement of every body, inertial frame, site and dof."""

    xpos: jax.Array  # (nbody, 3) body frame origins
    xmat: jax.Array  # (nbody, 3, 3) body frame orientations
    xipos: jax.Array  # (nbody, 3) body centres of mass
    ximat: jax.Array  # (nbody, 3, 3) principal inertia frames
    site_xpos: jax.Array  # (nsite, 3)
    site_xmat: jax.Array  # (nsite, 3, 3)
    dof_axis: jax.Array  # (nv, 3) motion-subspace axes, world frame
    dof_anchor: jax.Array  # (nv, 3) points on those axes, world frame


@functools.lru_cache(maxsize=64)
def _fk_plan(body_parent, body_jnt, jnt_type, jnt_qposadr):
    """Static plan of the level-by-level tree walk (parse-time NumPy).

    Bodies are grouped by depth; each level is one batched composition with
    its parents, so the walk is ``depth`` vector steps, not ``nbody`` scalar
    ones. Returns index arrays into the level-ordered body list.
    """
    nb = len(body_parent)
    depth = np.zeros(nb, dtype=int)
    for b in range(1, nb):
        depth[b] = depth[body_parent[b]] + 1
    order = [0] + [b for d in range(1, depth.max() + 1) for b in range(nb) if depth[b] == d]
    pos_in_order = np.empty(nb, dtype=int)
    pos_in_order[order] = np.arange(nb)
    levels = []
    for d in range(1, depth.max() + 1):
        bodies = np.array([b for b in order if depth[b] == d], dtype=int)
        levels.append((bodies, pos_in_order[np.array([body_parent[b] for b in bodies])]))
    # per body: which joint (-1 none), its type and qpos address
    bj = np.full(nb, -1, dtype=int)
    for b, js in enumerate(body_jnt):
        if len(js) > 1:
            raise ValueError(f"body {b}: more than one joint per body is not supported")
        if js:
            bj[b] = js[0]
    jt = np.array([jnt_type[j] if j >= 0 else -1 for j in bj])
    qadr = np.array([jnt_qposadr[j] if j >= 0 else 0 for j in bj])
    free_bodies = tuple(int(b) for b in np.nonzero(jt == FREE)[0])
    return pos_in_order, levels, bj, jt, qadr, free_bodies


def mat_vec(A: jax.Array, x: jax.Array) -> jax.Array:
    """(..., n, k) @ (..., k) -> (..., n) as an elementwise product and a sum.

    The small products of forward kinematics (the tree levels, the dof
    subspaces, the sites) are written this way rather than as einsums (the
    composite inertias keep theirs: as broadcast sums they were slower):
    under vmap, a dot_general of a batched operand with a model constant gets
    a layout with the batch inside, which XLA:CPU builds with a transposing
    copy (with the barrier in :func:`forward_kinematics`, FK of the planner's
    Talos at batch 32: 59 -> 30 us, one core)."""
    return jnp.sum(A * x[..., None, :], axis=-1)


def mat_mat(A: jax.Array, B: jax.Array) -> jax.Array:
    """(..., n, k) @ (..., k, m) -> (..., n, m), elementwise (see :func:`mat_vec`)."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def forward_kinematics(tree: KinTree, qpos: jax.Array) -> Frames:
    """mj_kinematics in JAX.

    Local transform of body b with hinge angle theta (MuJoCo's recursion):
    R_loc = body_rot Rot(axis, theta - qpos0), x_loc = body_pos +
    body_rot jnt_pos - R_loc jnt_pos (the joint anchor stays put). A free
    joint sets x = qpos[0:3], R = R(qpos[3:7] / |qpos[3:7]|). World poses then
    compose level by level: R = R_parent R_loc, x = x_parent + R_parent x_loc.
    """
    pos_in_order, levels, bj, jt, qadr, free_bodies = _fk_plan(
        tree.body_parent, tree.body_jnt, tree.jnt_type, tree.jnt_qposadr
    )
    dt = qpos.dtype
    safe_j = np.where(bj >= 0, bj, 0)
    hinge = jnp.asarray(jt == HINGE)
    slide = jnp.asarray(jt == SLIDE)
    theta = jnp.where(hinge | slide, qpos[qadr] - tree.qpos0[qadr], 0.0)  # (nb,)
    axis_l = tree.jnt_axis[safe_j]  # (nb, 3) local joint axes
    jpos_l = jnp.where((jt >= 0)[:, None], tree.jnt_pos[safe_j], 0.0)
    # Rodrigues, vectorised over bodies: Rj = I + s K + (1 - c) K^2
    k = axis_l
    zero = jnp.zeros_like(k[:, 0])
    K = jnp.stack(
        [
            jnp.stack([zero, -k[:, 2], k[:, 1]], -1),
            jnp.stack([k[:, 2], zero, -k[:, 0]], -1),
            jnp.stack([-k[:, 1], k[:, 0], zero], -1),
        ],
        axis=-2,
    )
    K2 = mat_mat(K, K)
    # R_loc = body_rot Rj = body_rot + s (body_rot K) + c1 (body_rot K^2): the
    # products with the model's constants are formed once, so the q-dependent
    # part is elementwise (a vmapped product of a constant with a batched
    # matrix costs XLA:CPU a transposed layout and a copy)
    BK, BK2 = mat_mat(tree.body_rot, K), mat_mat(tree.body_rot, K2)
    s = jnp.where(hinge, jnp.sin(theta), 0.0)
    c1 = jnp.where(hinge, 1.0 - jnp.cos(theta), 0.0)
    R_loc = tree.body_rot + s[:, None, None] * BK + c1[:, None, None] * BK2
    # x_loc = body_pos + body_rot (jpos + slide axis theta) - R_loc jpos
    slide_t = jnp.where(slide, theta, 0.0)[:, None]
    x_loc = (tree.body_pos + slide_t * mat_vec(tree.body_rot, axis_l)
             - s[:, None] * mat_vec(BK, jpos_l) - c1[:, None] * mat_vec(BK2, jpos_l))
    for b in free_bodies:  # children of the world: the local pose is the world pose
        qa = tree.jnt_qposadr[bj[b]]
        quat = qpos[qa + 3 : qa + 7]
        R_loc = R_loc.at[b].set(quat_to_mat(quat / jnp.linalg.norm(quat)))
        x_loc = x_loc.at[b].set(qpos[qa : qa + 3])
    # compose, level by level, in level order
    Rw = [jnp.eye(3, dtype=dt)[None]]
    xw = [jnp.zeros((1, 3), dt)]
    for bodies, parents in levels:
        Rall, xall = jnp.concatenate(Rw), jnp.concatenate(xw)
        Rp, xp = Rall[parents], xall[parents]
        # each level materialised (a barrier): otherwise XLA:CPU fuses the
        # chain of levels into its consumers and recomputes every parent
        # product per output element
        R_new, x_new = jax.lax.optimization_barrier((mat_mat(Rp, R_loc[bodies]), xp + mat_vec(Rp, x_loc[bodies])))
        Rw.append(R_new)
        xw.append(x_new)
    xmat = jnp.concatenate(Rw)[pos_in_order]
    xpos = jnp.concatenate(xw)[pos_in_order]
    # motion subspaces of each dof
    dof_axis, dof_anchor = _dof_subspaces(tree, xpos, xmat)
    xipos = xpos + mat_vec(xmat, tree.body_ipos)
    ximat = mat_mat(xmat, tree.body_irot)
    sb = np.asarray(tree.site_body, dtype=int)
    if len(sb):
        site_xpos = xpos[sb] + mat_vec(xmat[sb], tree.site_pos)
        site_xmat = mat_mat(xmat[sb], tree.site_rot)
    else:
        site_xpos = jnp.zeros((0, 3), dt)
        site_xmat = jnp.zeros((0, 3, 3), dt)
    return Frames(xpos, xmat, xipos, ximat, site_xpos, site_xmat, dof_axis, dof_anchor)


@functools.lru_cache(maxsize=64)
def _dof_plan(body_jnt, jnt_type, jnt_dofadr, nv):
    """Per dof: its body, its joint and (free joint) which of the six axes."""
    dof_jnt = np.zeros(nv, dtype=int)
    dof_k = np.zeros(nv, dtype=int)
    for j, t in enumerate(jnt_type):
        n = 6 if t == FREE else 1
        dof_jnt[jnt_dofadr[j] : jnt_dofadr[j] + n] = j
        dof_k[jnt_dofadr[j] : jnt_dofadr[j] + n] = np.arange(n)
    return dof_jnt, dof_k


def _dof_subspaces(tree: KinTree, xpos, xmat):
    """World axis and anchor of every dof (MuJoCo's cdof, as axis + point).

    Hinge/slide: axis = R_b jnt_axis, anchor = x_b + R_b jnt_pos (the joint
    does not move its own axis). Free: world x, y, z for the translations,
    the body's frame axes (qvel's omega is in the body frame) for rotations.
    """
    dof_jnt, dof_k = _dof_plan(tree.body_jnt, tree.jnt_type, tree.jnt_dofadr, tree.nv)
    db = np.asarray(tree.dof_body, dtype=int)
    jt = np.asarray(tree.jnt_type)[dof_jnt]
    R = xmat[db]
    hinge_axis = mat_vec(R, tree.jnt_axis[dof_jnt])
    anchor = xpos[db] + mat_vec(R, tree.jnt_pos[dof_jnt])
    eye = jnp.eye(3, dtype=xpos.dtype)
    free_lin = eye[np.minimum(dof_k, 2)]
    free_rot = jnp.swapaxes(R, -1, -2)[np.arange(tree.nv), np.clip(dof_k - 3, 0, 2)]
    is_free = (jt == FREE)[:, None]
    axis = jnp.where(is_free, jnp.where((dof_k < 3)[:, None], free_lin, free_rot), hinge_axis)
    anchor = jnp.where(is_free, xpos[db], anchor)
    return axis, anchor


# ----------------------------------------------------------------------------
# Jacobians (mj_jac, mj_jacSite, mj_jacSubtreeCom)
# ----------------------------------------------------------------------------


def _motion_columns(tree: KinTree, fr: Frames, point: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Linear and angular velocity of ``point`` per unit rate of each dof (nv, 3)."""
    rot = dof_is_rotational(tree)[:, None]
    lin = jnp.where(rot, jnp.cross(fr.dof_axis, point[None, :] - fr.dof_anchor), fr.dof_axis)
    ang = jnp.where(rot, fr.dof_axis, 0.0)
    return lin, ang


def frame_jacobian(tree: KinTree, fr: Frames, body: int, point: jax.Array) -> jax.Array:
    """(6, nv) [linear; angular] world-frame Jacobian of a point fixed on ``body``.

    Rows 0-2 give the point's velocity, rows 3-5 the body's angular velocity,
    both in the world frame, as MuJoCo's ``mj_jac(jacp, jacr)``.
    """
    lin, ang = _motion_columns(tree, fr, point)
    mask = jnp.asarray(chain_mask(tree)[body])[:, None]
    return jnp.concatenate([(lin * mask).T, (ang * mask).T], axis=0)


def site_jacobian(tree: KinTree, fr: Frames, site: int) -> jax.Array:
    """(6, nv) Jacobian of site ``site`` (``mj_jacSite``)."""
    return frame_jacobian(tree, fr, tree.site_body[site], fr.site_xpos[site])


def body_jacobian(tree: KinTree, fr: Frames, body: int) -> jax.Array:
    """(6, nv) Jacobian of the origin of ``body`` (``mj_jacBody``)."""
    return frame_jacobian(tree, fr, body, fr.xpos[body])


class FrameRates(NamedTuple):
    """Time derivatives of :class:`Frames` along qvel (closed form).

    omega (nbody, 3): world angular velocity of each body; v0 (nbody, 3): world
    velocity of the point of body b at the world origin, so a point p fixed on
    b moves at v0_b + omega_b x p (the body's spatial velocity, as MuJoCo's
    cvel but at the world origin instead of the subtree CoM); dof_axis,
    dof_anchor (nv, 3): d/dt of the motion subspaces.
    """

    omega: jax.Array
    v0: jax.Array
    dof_axis: jax.Array
    dof_anchor: jax.Array


def _free_translation_dofs(tree: KinTree) -> np.ndarray:
    """(nv,) bool, static: the three translational dofs of a free joint (world axes, fixed)."""
    out = np.zeros(tree.nv, dtype=bool)
    for j, t in enumerate(tree.jnt_type):
        if t == FREE:
            out[tree.jnt_dofadr[j] : tree.jnt_dofadr[j] + 3] = True
    return out


def frame_rates(tree: KinTree, fr: Frames, qvel: jax.Array) -> FrameRates:
    """:class:`FrameRates` at frames ``fr`` and velocity ``qvel``.

    Each dof's unit rate gives its subtree the twist (axis, anchor x axis)
    (rotational) or (0, axis) (translational) at the world origin; a body's
    twist sums those of its chain. An axis turns with its body (a hinge's
    axis with either side: omega_child - omega_parent is along it), so
    axis_dot = omega_b x axis, except a free joint's world translations; an
    anchor moves with its body: anchor_dot = v0_b + omega_b x anchor.
    """
    rot = dof_is_rotational(tree)[:, None]
    w_cols = jnp.where(rot, fr.dof_axis, 0.0)
    v_cols = jnp.where(rot, jnp.cross(fr.dof_anchor, fr.dof_axis), fr.dof_axis)
    C = jnp.asarray(chain_mask(tree), qvel.dtype)
    omega = C @ (w_cols * qvel[:, None])
    v0 = C @ (v_cols * qvel[:, None])
    db = np.asarray(tree.dof_body, dtype=int)
    axis_dot = jnp.where(_free_translation_dofs(tree)[:, None], 0.0, jnp.cross(omega[db], fr.dof_axis))
    anchor_dot = v0[db] + jnp.cross(omega[db], fr.dof_anchor)
    return FrameRates(omega, v0, axis_dot, anchor_dot)


def point_velocity(rates: FrameRates, body: int, point: jax.Array) -> jax.Array:
    """(3,) world velocity of ``point`` (world coordinates) fixed on ``body``."""
    return rates.v0[body] + jnp.cross(rates.omega[body], point)


def frame_jacobian_rate(tree: KinTree, fr: Frames, rates: FrameRates, body: int, point: jax.Array) -> jax.Array:
    """(6, nv) d/dt of :func:`frame_jacobian` (``point`` fixed on ``body``) along
    the velocity of ``rates``: the derivative of lin = axis x (p - anchor)
    and ang = axis column by column."""
    rot = dof_is_rotational(tree)[:, None]
    p_dot = point_velocity(rates, body, point)
    lin = jnp.where(rot, jnp.cross(rates.dof_axis, point[None, :] - fr.dof_anchor)
                    + jnp.cross(fr.dof_axis, p_dot[None, :] - rates.dof_anchor), rates.dof_axis)
    ang = jnp.where(rot, rates.dof_axis, 0.0)
    mask = jnp.asarray(chain_mask(tree)[body])[:, None]
    return jnp.concatenate([(lin * mask).T, (ang * mask).T], axis=0)


class Composite(NamedTuple):
    """Subtree (composite-body) mass, CoM and rotational inertia of every body."""

    mass: jax.Array  # (nbody,)    subtree mass
    com: jax.Array  # (nbody, 3)  subtree CoM, world frame
    inertia: jax.Array  # (nbody, 3, 3) subtree inertia about its CoM, world-aligned
    total_com: jax.Array  # (3,) CoM of the whole tree (== com[0])


def _body_inertias(tree: KinTree, fr: Frames) -> jax.Array:
    """(nbody, 3, 3) each body's inertia about its own CoM in world axes: R diag(I) R'."""
    return jnp.einsum("bij,bj,bkj->bik", fr.ximat, tree.body_inertia, fr.ximat)


def composite_inertias(tree: KinTree, fr: Frames) -> Composite:
    """Composite rigid-body inertias by a subtree sum (the CRBA's backward pass).

    Second moments are taken about the whole-body CoM G to keep float64
    cancellation away when the robot stands far from the world origin.
    """
    S = jnp.asarray(subtree_mask(tree))
    m = tree.body_mass
    msub = S @ m
    G = (m @ fr.xipos) / msub[0]
    r = fr.xipos - G
    first = S @ (m[:, None] * r)
    msafe = jnp.where(msub > 0, msub, 1.0)
    c_rel = first / msafe[:, None]
    Ib = _body_inertias(tree, fr)
    eye = jnp.eye(3, dtype=r.dtype)
    rr = jnp.einsum("bi,bi->b", r, r)
    J2 = Ib + m[:, None, None] * (rr[:, None, None] * eye - jnp.einsum("bi,bj->bij", r, r))
    Jsub = jnp.einsum("ij,jkl->ikl", S, J2)
    cc = jnp.einsum("bi,bi->b", c_rel, c_rel)
    Isub = Jsub - msub[:, None, None] * (cc[:, None, None] * eye - jnp.einsum("bi,bj->bij", c_rel, c_rel))
    return Composite(msub, c_rel + G, Isub, G)


def composite_rates(tree: KinTree, fr: Frames, comp: Composite, rates: FrameRates) -> Composite:
    """d/dt of :func:`composite_inertias` along the velocity of ``rates``
    (mass field: zeros). Term by term: r_b = x_b - G moves at the body CoM's
    velocity less G's; R I R' at omega x (R I R') - (R I R') omega x; the
    parallel-axis terms m (|r|^2 1 - r r') by the product rule."""
    S = jnp.asarray(subtree_mask(tree), fr.xipos.dtype)
    m = tree.body_mass
    msub = comp.mass
    v_i = rates.v0 + jnp.cross(rates.omega, fr.xipos)  # body CoM velocities
    G_dot = (m @ v_i) / msub[0]
    r = fr.xipos - comp.total_com
    r_dot = v_i - G_dot
    msafe = jnp.where(msub > 0, msub, 1.0)
    c_rel = comp.com - comp.total_com
    c_dot = (S @ (m[:, None] * r_dot)) / msafe[:, None]
    Ib = _body_inertias(tree, fr)
    KI = jnp.einsum("bij,bjk->bik", jax.vmap(skew)(rates.omega), Ib)
    eye = jnp.eye(3, dtype=r.dtype)

    def parallel_axis_rate(x, x_dot):
        xx = jnp.einsum("bi,bj->bij", x_dot, x)
        return 2.0 * jnp.einsum("bi,bi->b", x, x_dot)[:, None, None] * eye - xx - jnp.swapaxes(xx, 1, 2)

    J2_dot = KI + jnp.swapaxes(KI, 1, 2) + m[:, None, None] * parallel_axis_rate(r, r_dot)
    I_dot = jnp.einsum("ij,jkl->ikl", S, J2_dot) - msub[:, None, None] * parallel_axis_rate(c_rel, c_dot)
    return Composite(jnp.zeros_like(msub), c_dot + G_dot, I_dot, G_dot)


def center_of_mass(tree: KinTree, fr: Frames) -> jax.Array:
    """(3,) whole-body CoM (MuJoCo ``subtree_com`` of the root)."""
    m = tree.body_mass
    return (m @ fr.xipos) / m.sum()


def com_jacobian(tree: KinTree, fr: Frames, comp: Composite | None = None) -> jax.Array:
    """(3, nv) CoM Jacobian (``mj_jacSubtreeCom`` of the root body).

    Column d is m_s / M times the velocity of the CoM of dof d's subtree s.
    """
    comp = composite_inertias(tree, fr) if comp is None else comp
    db = np.asarray(tree.dof_body, dtype=int)
    ms, cs = comp.mass[db], comp.com[db]
    rot = dof_is_rotational(tree)[:, None]
    v = jnp.where(rot, jnp.cross(fr.dof_axis, cs - fr.dof_anchor), fr.dof_axis)
    return (ms[:, None] * v).T / comp.mass[0]


# ----------------------------------------------------------------------------
# qpos calculus (free-joint quaternion)
# ----------------------------------------------------------------------------


def qpos_derivative(tree: KinTree, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
    """d qpos / dt for velocity qvel: the tangent that time derivatives push.

    Free joint: d pos/dt = v (world), d quat/dt = 1/2 quat * (0, omega_body).
    """
    out = []
    cursor = 0
    for j, t in enumerate(tree.jnt_type):
        qa, da = tree.jnt_qposadr[j], tree.jnt_dofadr[j]
        assert qa == cursor
        if t == FREE:
            quat = qpos[qa + 3 : qa + 7]
            w = jnp.concatenate([jnp.zeros(1, qvel.dtype), qvel[da + 3 : da + 6]])
            out += [qvel[da : da + 3], 0.5 * quat_mul(quat, w)]
            cursor += 7
        else:
            out.append(qvel[da : da + 1])
            cursor += 1
    return jnp.concatenate(out)


def integrate_qpos(tree: KinTree, qpos: jax.Array, qvel: jax.Array, dt) -> jax.Array:
    """mj_integratePos: qpos advanced by qvel over dt (quaternion on the manifold)."""
    out = []
    for j, t in enumerate(tree.jnt_type):
        qa, da = tree.jnt_qposadr[j], tree.jnt_dofadr[j]
        if t == FREE:
            quat = quat_integrate(qpos[qa + 3 : qa + 7], qvel[da + 3 : da + 6], dt)
            out += [qpos[qa : qa + 3] + dt * qvel[da : da + 3], quat / jnp.linalg.norm(quat)]
        else:
            out.append(qpos[qa : qa + 1] + dt * qvel[da : da + 1])
    return jnp.concatenate(out)
