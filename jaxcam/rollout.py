"""MJX rollouts: a planned gait walked closed-loop in MuJoCo's JAX physics.

The controller is the tracking controller of a torque-controlled humanoid:

  tau = tau_ff(t) + K_p (q_ref(t) - q) + K_d (q_dot_ref(t) - q_dot),  clipped to the motors' ranges,

on every actuated joint (stiffer and better damped on the legs). ``tau_ff`` is
the contact-consistent inverse dynamics of the planned whole-body motion (:func:`feedforward`, MuJoCo C's
``mj_inverse`` on the reference): the generalized force ``M q_ddot + c`` of the
plan, minus what the stance soles' contact wrenches supply. The wrenches
make up the six unactuated base rows exactly; in double support the
minimum-norm split is taken with the moments scaled by ``moment_scale``
(0.05 m, ``shared/notes/modelling-facts.md``: an unscaled split rolls the feet
onto their edges). ``tau_ff`` is a function of the plan, not of the state, so it
is computed once per plan on the host; the per-step controller is jittable.
No DCM feedback is added: on Talos, at a 2 ms physics step, the plans of
both methods (paper flat and rapid walks, the sweep's gaits) stay up with
this controller, so the measured CoP is the plan's physics, not a
stabiliser's correction (a feedback would move the CoP and hide the
difference the paper measures).

Measured quantities per physics step, from MJX's contact solution: each
contact's force (pyramidal cone decoded as MuJoCo does: normal = sum of the
pyramid forces, tangent_j = mu_j (f_2j - f_2j+1)); the measured CoP
p = sum(f_z,i p_i) / sum(f_z,i) over the sole contacts on the floor plane
z = 0; per-foot vertical load; the stance soles' slip; tracking errors;
torque saturation.

Conventions are MuJoCo's (qpos quaternion wxyz, free-joint qvel: world linear
velocity of the root origin, body-frame angular velocity). The physics
step is ``dt`` (2 ms by default, :class:`RolloutModel`), the reference is
sampled on the same grid.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxcam.gait import SUPPORT_DOUBLE, SUPPORT_FLIGHT, SUPPORT_LEFT, SUPPORT_RIGHT
from jaxcam.rotations import euler_of



def _import_mjx():
    """``mujoco.mjx``, without the two lines its optional Warp backend prints on
    import when Warp is absent (jaxcam runs MJX's JAX backend);
    ``JAXCAM_VERBOSE_BACKENDS=1`` lets them through. Anything else it prints passes."""
    import contextlib
    import io
    import os
    import sys

    if os.environ.get("JAXCAM_VERBOSE_BACKENDS"):
        from mujoco import mjx as m
        return m
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        from mujoco import mjx as m
    rest = [ln for ln in buf.getvalue().splitlines() if not ln.startswith(("Failed to import warp",
                                                                         "Failed to import mujoco_warp"))]
    if rest:
        print("\n".join(rest), file=sys.stdout)
    return m


mjx = _import_mjx()

SIDES = ("left", "right")
# the soles (0 left, 1 right) in contact in each support phase of the plan
SUPPORT_FEET = {SUPPORT_DOUBLE: (0, 1), SUPPORT_LEFT: (0,), SUPPORT_RIGHT: (1,), SUPPORT_FLIGHT: ()}


class RolloutSettings(NamedTuple):
    """Numeric controller gains and fall thresholds (traced: changing them does not recompile)."""

    kp_leg: float = 1500.0  # N m / rad, the 12 leg joints
    kd_leg: float = 80.0  # N m s / rad
    kp: float = 1000.0  # every other actuated joint (torso, arms, head, grippers)
    kd: float = 20.0  # (at dt = 2 ms, armature 0.1: kd dt / I < 2 keeps the light joints stable)
    fall_height: float = 0.15  # m: fell when the base is this far below its reference
    fall_tilt: float = 0.5  # rad: fell when the base z axis tilts this far from vertical
    body_clearance: float = 0.05  # m: fell when any body above the ankles comes this close to the floor
    load_share: float = 0.05  # a foot carrying more than this share of m g counts as in contact (slip)


class Reference(NamedTuple):
    """One plan's whole-body reference on the physics grid (N steps of dt)."""

    qpos: jax.Array  # (N, nq)
    qvel: jax.Array  # (N, nv)
    tau_ff: jax.Array  # (N, nu) contact-consistent inverse dynamics (actuator order)
    support: jax.Array  # (N,) int gait.SUPPORT_*: 0 double, 1 left, 2 right, 3 flight
    cop_ref: jax.Array  # (N, 3) the planned (desired) CoP
    com_ref: jax.Array  # (N, 3)
    sole_ref: jax.Array  # (N, 2, 2) planned sole-centre xy, left first
    valid: jax.Array  # (N,) bool: inside the plan (False on the standing hold that pads it)


class RolloutLog(NamedTuple):
    """Per-step measurements of one rollout. Row k is time k dt: MuJoCo's step
    evaluates positions and contact forces at the state it starts from (the
    forces that act over [k dt, (k + 1) dt]) and then integrates."""

    cop: jax.Array  # (N, 3) measured CoP on the floor
    force: jax.Array  # (N, 3) total contact force on the robot, world frame
    foot_fz: jax.Array  # (N, 2) vertical load per sole, left first
    com: jax.Array  # (N, 3)
    base_z: jax.Array  # (N,)
    tilt: jax.Array  # (N,) rad
    base_rpy: jax.Array  # (N, 3) rad, the base's roll, pitch, yaw (R = Rz Ry Rx, rotations.euler_of)
    min_body_z: jax.Array  # (N,) lowest origin of the bodies above the ankles
    q_err: jax.Array  # (N,) max |q - q_ref| over the leg joints
    slip: jax.Array  # (N, 2) accumulated horizontal sole travel while loaded, per foot
    sole: jax.Array  # (N, 2, 2) sole-centre xy, left first
    saturated: jax.Array  # (N,) bool: some motor command was clipped
    saturated_run: jax.Array  # (N,) int: the longest run of steps, up to step k, any one motor stayed clipped


@dataclasses.dataclass(frozen=True, eq=False)
class RolloutModel:
    """The MJX model and the static index maps of one robot (NumPy fields are static)."""

    mj_model: mujoco.MjModel  # the C model (physics options set for the rollout)
    mx: mjx.Model
    dt: float
    act_qpos: np.ndarray  # (nu,) qpos address of each actuator's joint
    act_dof: np.ndarray  # (nu,) dof address
    ctrl_lo: np.ndarray
    ctrl_hi: np.ndarray
    leg_qpos: np.ndarray  # (12,)
    act_is_leg: np.ndarray  # (nu,) bool: the actuator drives a leg joint
    sole_sites: np.ndarray  # (2,) site ids, left first
    sole_geoms: np.ndarray  # (2,) geom ids
    upper_bodies: np.ndarray  # bodies whose floor contact means a fall
    root_body: int
    mass: float
    gravity: float  # m / s^2, |opt.gravity|
    efc_rows: np.ndarray  # (ncon, 4) the pyramid rows of each contact (condim 3)


def rollout_model(mj_model: mujoco.MjModel, leg_dofs: np.ndarray, dt: float = 0.002, solver_iterations: int = 4,
                  ls_iterations: int = 8) -> RolloutModel:
    """Prepare a robot model (jaxcam's: box soles ``{side}_sole_box``, sites
    ``{side}_sole``, one motor per hinge) for MJX rollouts at step ``dt``."""
    if not 0.0 < dt <= 0.005:
        raise ValueError(f"dt: {dt} s outside (0, 0.005]")
    m = copy.deepcopy(mj_model)
    m.opt.timestep = dt
    m.opt.iterations = int(solver_iterations)
    m.opt.ls_iterations = int(ls_iterations)
    if m.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL:
        raise ValueError("the rollout decodes pyramidal contact forces; the model's cone is elliptic")
    mx = mjx.put_model(m, impl="jax")
    trn = m.actuator_trnid[:, 0]
    if m.njnt == 0 or m.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE or m.jnt_bodyid[0] != 1:
        raise ValueError("the robot's root (body 1) must have the model's first joint, a free joint")
    if np.any(m.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT) or np.any(m.actuator_gear[:, 0] != 1.0):
        raise ValueError("every actuator must be a joint motor with gear 1 (jaxcam's robot models)")
    sites = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{s}_sole") for s in SIDES])
    geoms = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}_sole_box") for s in SIDES])
    if np.any(sites < 0) or np.any(geoms < 0):
        raise ValueError("the model needs sites left_sole/right_sole and geoms left_sole_box/right_sole_box")
    leg_dofs = np.asarray(leg_dofs).reshape(2, 6)
    dof_jnt = m.dof_jntid[leg_dofs]
    leg_qpos = m.jnt_qposadr[dof_jnt].reshape(-1)
    # bodies allowed near the floor: the feet and the two ankle links of each leg
    low = set(m.jnt_bodyid[dof_jnt[:, 4:]].reshape(-1).tolist()) | set(m.site_bodyid[sites].tolist())
    upper = np.array([b for b in range(1, m.nbody) if b not in low])
    # only the soles may touch the floor: then every potential contact is a sole on
    # the floor plane (the floor is geom 0, MuJoCo's geom1, so the force is on geom2)
    colliding = np.flatnonzero((m.geom_contype != 0) | (m.geom_conaffinity != 0))
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    if floor != 0 or set(colliding.tolist()) != {floor, *geoms.tolist()}:
        raise ValueError("only the floor (geom 0) and the two sole boxes may collide in a rollout model")
    con = mjx.make_data(m, impl="jax")._impl.contact  # the static contact layout
    if np.any(np.asarray(con.dim) != 3):
        raise ValueError("the rollout decodes condim-3 contacts")
    rows = np.asarray(con.efc_address)[:, None] + np.arange(4)[None]  # 4 pyramid rows each
    return RolloutModel(
        mj_model=m, mx=mx, dt=float(dt), act_qpos=m.jnt_qposadr[trn], act_dof=m.jnt_dofadr[trn],
        ctrl_lo=m.actuator_ctrlrange[:, 0].copy(), ctrl_hi=m.actuator_ctrlrange[:, 1].copy(), leg_qpos=leg_qpos,
        act_is_leg=np.isin(m.jnt_qposadr[trn], leg_qpos),
        sole_sites=sites, sole_geoms=geoms, upper_bodies=upper, root_body=1, mass=float(m.body_subtreemass[1]),
        gravity=float(np.linalg.norm(m.opt.gravity)),
        efc_rows=rows,
    )


# --- the contact-consistent feed-forward (host side, MuJoCo C) ------------------


def feedforward(rm: RolloutModel, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray, support: np.ndarray,
                moment_scale: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Inverse dynamics of a planned motion with its contact wrenches.

    For each sample: b = M q_ddot + c - (passive damping) from ``mj_inverse``
    with contact, joint limits and friction loss switched off. The stance
    soles' wrenches w (force, moment at the sole site, world frame) solve the
    base rows  J_c[:, :6]^T w = b[:6]  (single support: 6 x 6; double: the
    minimum-norm solution in (f, tau / moment_scale)); the actuated joints get
    tau = b - J_c^T w.

    Returns tau_ff (N, nu) in actuator order, wrench (N, 2, 6) per sole, the
    base-row residual (N,) of that solve (0 unless in flight) and the sole
    centres (N, 2, 3) of the motion.
    """
    if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel)) and np.all(np.isfinite(qacc))):
        raise ValueError("feedforward: the planned motion has non-finite samples")
    m = copy.deepcopy(rm.mj_model)
    m.opt.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
                           | mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
    d = mujoco.MjData(m)
    n = qpos.shape[0]
    tau = np.zeros((n, m.nu))
    wrench = np.zeros((n, 2, 6))
    resid = np.zeros(n)
    soles = np.zeros((n, 2, 3))
    scale = np.r_[1.0, 1.0, 1.0, moment_scale, moment_scale, moment_scale]
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for k in range(n):
        d.qpos[:], d.qvel[:], d.qacc[:] = qpos[k], qvel[k], qacc[k]
        mujoco.mj_inverse(m, d)
        b = d.qfrc_inverse.copy()
        soles[k] = d.site_xpos[rm.sole_sites]
        feet = SUPPORT_FEET[int(support[k])]
        if feet:
            Js = []
            for i in feet:
                mujoco.mj_jacSite(m, d, jp, jr, int(rm.sole_sites[i]))
                Js.append(np.vstack([jp, jr]) * scale[:, None])  # rows for (f, tau / s)
            J = np.vstack(Js)
            w = np.linalg.lstsq(J[:, :6].T, b[:6], rcond=None)[0]
            b = b - J.T @ w
            for j, i in enumerate(feet):
                wrench[k, i] = w[6 * j: 6 * j + 6] * scale
        resid[k] = np.max(np.abs(b[:6]))
        tau[k] = b[rm.act_dof]
    return tau, wrench, resid, soles


MOTION_KEYS = ("qpos", "qvel", "qacc", "support", "cop_ref", "com_ref")  # the plan arrays a Reference needs


def reference_from_motion(rm: RolloutModel, t: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray,
                          support: np.ndarray, cop_ref: np.ndarray, com_ref: np.ndarray, n_steps: int) -> Reference:
    """A plan's samples (on the grid t = k dt, k = 0..) as a :class:`Reference` of
    ``n_steps`` physics steps: a plan shorter than that is padded by standing
    still in its last posture (q_dot = q_ddot = 0), so that rollouts of
    different gaits batch and each ends with a stand."""
    t = np.asarray(t)
    k = np.rint(t / rm.dt)
    if t.shape[0] < 2 or np.max(np.abs(k * rm.dt - t)) > 1e-9 or np.any(np.diff(k) != 1) or k[0] != 0:
        raise ValueError(f"the plan's samples must lie on the physics grid 0, dt, 2 dt, ... (dt = {rm.dt} s)")
    n = t.shape[0]
    if n > n_steps:
        raise ValueError(f"n_steps: {n_steps} shorter than the plan ({n} samples)")
    pad = n_steps - n

    def ext(a, hold=None):
        a = np.asarray(a, dtype=float)
        last = a[-1:] if hold is None else hold
        return np.concatenate([a, np.repeat(last, pad, axis=0)])

    zero_v = np.zeros((1, qvel.shape[1]))
    Q, V, A = ext(qpos), ext(qvel, zero_v), ext(qacc, zero_v)
    S = np.concatenate([np.asarray(support, dtype=np.int32), np.full(pad, int(support[-1]), dtype=np.int32)])
    tau, _, _, soles = feedforward(rm, Q, V, A, S)
    valid = np.arange(n_steps) < n
    return Reference(jnp.asarray(Q), jnp.asarray(V), jnp.asarray(tau), jnp.asarray(S), jnp.asarray(ext(cop_ref)),
                     jnp.asarray(ext(com_ref)), jnp.asarray(soles[:, :, :2]), jnp.asarray(valid))


def grid_samples(rm: RolloutModel, t: np.ndarray) -> np.ndarray:
    """Indices of the samples of ``t`` that lie on the physics grid k dt."""
    t = np.asarray(t, dtype=float)
    return np.flatnonzero(np.abs(np.rint(t / rm.dt) * rm.dt - t) < 1e-9)


def reference_from_plan(rm: RolloutModel, plan: dict, n_steps: int | None = None) -> Reference:
    """A :class:`Reference` from a plan.npz (``jaxcam plan --out``): its samples
    on the physics grid (1 kHz plans at dt = 2 ms: every other one)."""
    t = np.asarray(plan["t"], dtype=float)
    idx = grid_samples(rm, t)
    n = idx.shape[0] if n_steps is None else n_steps
    return reference_from_motion(rm, t[idx], *(np.asarray(plan[k])[idx] for k in MOTION_KEYS), n_steps=n)


def standing_reference(rm: RolloutModel, qpos: np.ndarray, n_steps: int) -> Reference:
    """Standing still in ``qpos`` on both feet for ``n_steps`` (the desired CoP is
    the CoM's ground projection)."""
    m = rm.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    com = d.subtree_com[rm.root_body].copy()
    t = np.arange(n_steps) * rm.dt
    Q = np.repeat(np.asarray(qpos, float)[None], n_steps, axis=0)
    Z = np.zeros((n_steps, m.nv))
    cop = np.repeat(np.r_[com[:2], 0.0][None], n_steps, axis=0)
    return reference_from_motion(rm, t, Q, Z, Z, np.zeros(n_steps, np.int32), cop,
                                 np.repeat(com[None], n_steps, axis=0), n_steps)


# --- one rollout (jittable; vmap it over plans) --------------------------------


def initial_data(rm: RolloutModel, qpos: jax.Array, qvel: jax.Array) -> mjx.Data:
    """MJX data at the reference's first state (forward-evaluated)."""
    d = mjx.make_data(rm.mx)
    d = d.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel))
    return mjx.forward(rm.mx, d)


def control(rm: RolloutModel, s: RolloutSettings, ref_k: Reference, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """Joint PD around the reference plus the feed-forward, clipped to the motor ranges;
    returns the commands and which motors were clipped (nu,)."""
    leg = jnp.asarray(rm.act_is_leg)
    kp, kd = jnp.where(leg, s.kp_leg, s.kp), jnp.where(leg, s.kd_leg, s.kd)
    u = (ref_k.tau_ff + kp * (ref_k.qpos[rm.act_qpos] - d.qpos[rm.act_qpos])
         + kd * (ref_k.qvel[rm.act_dof] - d.qvel[rm.act_dof]))
    lo, hi = jnp.asarray(rm.ctrl_lo), jnp.asarray(rm.ctrl_hi)
    return jnp.clip(u, lo, hi), (u < lo) | (u > hi)


def contact_forces(rm: RolloutModel, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """World-frame force on the robot (ncon, 3) and position (ncon, 3) of every
    potential sole contact (zero force when inactive)."""
    con = d._impl.contact
    pyr = d._impl.efc_force[jnp.asarray(rm.efc_rows)]  # (ncon, 4) pyramid forces
    mu = con.friction[:, :2]
    local = jnp.stack([pyr.sum(axis=1), mu[:, 0] * (pyr[:, 0] - pyr[:, 1]), mu[:, 1] * (pyr[:, 2] - pyr[:, 3])],
                      axis=1)
    active = con.efc_address >= 0  # inactive rows carry zero force already
    f = jnp.einsum("ci,cij->cj", local, con.frame) * active[:, None]  # frame rows: normal, tangent 1, tangent 2
    return f, con.pos


def measured_cop(rm: RolloutModel, d: mjx.Data):
    """(CoP on z = 0 (3,), total force (3,), vertical load per sole (2,))."""
    f, pos = contact_forces(rm, d)
    fz = f[:, 2]
    tot = jnp.sum(fz)
    safe = jnp.where(tot > 1e-6, tot, 1.0)
    cop = jnp.concatenate([jnp.sum(fz[:, None] * pos[:, :2], axis=0) / safe, jnp.zeros(1)])
    cop = jnp.where(tot > 1e-6, cop, jnp.nan)
    geom = d._impl.contact.geom2  # the sole of each contact (the floor is geom1)
    per_foot = jnp.stack([jnp.sum(jnp.where(geom == g, fz, 0.0)) for g in rm.sole_geoms])
    return cop, jnp.sum(f, axis=0), per_foot


def rollout(rm: RolloutModel, s: RolloutSettings, ref: Reference) -> RolloutLog:
    """Walk one reference from its first state for its N steps (a ``lax.scan``)."""
    d0 = initial_data(rm, ref.qpos[0], ref.qvel[0])
    sites = jnp.asarray(rm.sole_sites)
    weight = rm.mass * rm.gravity

    def step(carry, k):
        d, slip, prev, run, longest = carry
        ref_k = jax.tree_util.tree_map(lambda a: a[k], ref)
        u, sat = control(rm, s, ref_k, d)
        run = jnp.where(sat, run + 1, 0)  # steps each motor has stayed clipped
        longest = jnp.maximum(longest, jnp.max(run))
        dn = mjx.step(rm.mx, d.replace(ctrl=u))
        dn = jax.tree_util.tree_map(lambda a, b: b.astype(a.dtype), d, dn)  # keep the carry's dtypes (x64)
        # dn's positions and contact forces are those of d's state (a step evaluates, then integrates)
        cop, force, fz = measured_cop(rm, dn)
        xy = dn.site_xpos[sites, :2]
        loaded = fz > s.load_share * weight
        slip = slip + jnp.where(loaded, jnp.linalg.norm(xy - prev, axis=1), 0.0)
        z_axis = dn.xmat[rm.root_body, 2, 2]
        rec = RolloutLog(
            cop=cop, force=force, foot_fz=fz, com=dn.subtree_com[rm.root_body], base_z=dn.xpos[rm.root_body, 2],
            tilt=jnp.arccos(jnp.clip(z_axis, -1.0, 1.0)), base_rpy=euler_of(dn.xmat[rm.root_body]),
            min_body_z=jnp.min(dn.xpos[jnp.asarray(rm.upper_bodies), 2]),
            q_err=jnp.max(jnp.abs(d.qpos[rm.leg_qpos] - ref_k.qpos[rm.leg_qpos])),
            slip=slip, saturated=jnp.any(sat), saturated_run=longest, sole=xy,
        )
        return (dn, slip, xy, run, longest), rec

    carry0 = (d0, jnp.zeros(2), d0.site_xpos[sites, :2], jnp.zeros(len(rm.ctrl_lo), jnp.int32), jnp.int32(0))
    _, log = jax.lax.scan(step, carry0, jnp.arange(ref.qpos.shape[0]))
    return log


def cop_error(ref: Reference, log: RolloutLog) -> jax.Array:
    """(N, 2) measured minus desired CoP, each relative to its stance sole (the
    actual sole for the measured CoP, the planned one for the desired): what a
    foot's force-torque sensor sees, so that a sole that slipped does not count
    as CoP error. Outside single support the plain world-frame difference."""
    support = ref.support
    stance = jnp.where(support == SUPPORT_RIGHT, 1, 0)
    ss = (support == SUPPORT_LEFT) | (support == SUPPORT_RIGHT)
    rows = jnp.arange(support.shape[0])
    offset = jnp.where(ss[:, None], log.sole[rows, stance] - ref.sole_ref[rows, stance], 0.0)
    return log.cop[:, :2] - offset - ref.cop_ref[:, :2]


def rollout_metrics(rm: RolloutModel, s: RolloutSettings, ref: Reference, log: RolloutLog) -> dict[str, jax.Array]:
    """The per-rollout numbers of the validation (jittable): fell and when,
    measured-against-desired CoP over single support (:func:`cop_error`: mean
    |error| and max, x and y), slip, tracking and saturation, all over the plan
    (the standing hold after it counts only for falling)."""
    base_ref = ref.qpos[:, 2]
    fell_k = ((log.base_z < base_ref - s.fall_height) | (log.tilt > s.fall_tilt)
              | (log.min_body_z < s.body_clearance) | ~jnp.isfinite(log.base_z))  # a blown-up state is a fall
    fell = jnp.any(fell_k)
    n = ref.qpos.shape[0]
    k_fall = jnp.where(fell, jnp.argmax(fell_k), n)
    alive = jnp.arange(n) < k_fall
    valid = ref.valid & alive
    support = ref.support
    ss = valid & ((support == SUPPORT_LEFT) | (support == SUPPORT_RIGHT))
    e = cop_error(ref, log)
    ss = ss & jnp.all(jnp.isfinite(e), axis=1)  # no CoP without contact (a stance foot in the air)
    err = jnp.where(ss[:, None], jnp.abs(e), 0.0)
    n_ss = jnp.maximum(jnp.sum(ss), 1)
    com_err = jnp.linalg.norm(log.com - ref.com_ref, axis=1)
    # where each planned stance sole actually is (world frame; a short landing or slip shows here)
    placement = jnp.linalg.norm(log.sole - ref.sole_ref, axis=2)
    stance = jnp.stack([(support == SUPPORT_DOUBLE) | (support == SUPPORT_LEFT),
                        (support == SUPPORT_DOUBLE) | (support == SUPPORT_RIGHT)], axis=1)
    vf = valid.astype(log.base_z.dtype)
    weight = rm.mass * rm.gravity
    return {
        "mjx_ok": ~fell,
        "mjx_fell": fell,
        "mjx_t_fall": jnp.where(fell, k_fall * rm.dt, jnp.nan),
        "mjx_cop_err_mean_x": jnp.sum(err[:, 0]) / n_ss,
        "mjx_cop_err_mean_y": jnp.sum(err[:, 1]) / n_ss,
        "mjx_cop_err_max_x": jnp.max(err[:, 0]),
        "mjx_cop_err_max_y": jnp.max(err[:, 1]),
        "mjx_slip_max": jnp.max(jnp.where(valid[:, None], log.slip, 0.0)),
        "mjx_foothold_err_max": jnp.max(jnp.where(stance & valid[:, None], placement, 0.0)),
        "mjx_q_err_max": jnp.max(jnp.where(valid, log.q_err, 0.0)),
        "mjx_com_err_max": jnp.max(jnp.where(valid, com_err, 0.0)),
        "mjx_torque_sat_share": jnp.sum(vf * log.saturated) / jnp.maximum(jnp.sum(vf), 1.0),
        # the longest time one motor stayed at its torque limit (s)
        "mjx_torque_sat_longest": jnp.max(jnp.where(valid, log.saturated_run, 0)) * rm.dt,
        "mjx_fz_mean_over_mg": jnp.sum(vf * log.force[:, 2]) / jnp.maximum(jnp.sum(vf), 1.0) / weight,
    }


METRIC_KEYS = ("mjx_ok", "mjx_fell", "mjx_t_fall", "mjx_cop_err_mean_x", "mjx_cop_err_mean_y", "mjx_cop_err_max_x",
               "mjx_cop_err_max_y", "mjx_slip_max", "mjx_foothold_err_max", "mjx_q_err_max", "mjx_com_err_max",
               "mjx_torque_sat_share", "mjx_torque_sat_longest", "mjx_fz_mean_over_mg")


def batch_rollout_fn(rm: RolloutModel):
    """``jit(vmap)`` of rollout + metrics over a batch of references (one settings)."""

    def one(s, ref):
        log = rollout(rm, s, ref)
        return log, rollout_metrics(rm, s, ref, log)

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


def stack_references(refs: list[Reference]) -> Reference:
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *refs)
