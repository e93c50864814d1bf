"""The planner's reduced model: the free joints q_f locked at the nominal posture.

Section III holds every joint outside the legs (torso, arms, head: the
paper's q_f) at the nominal posture, so in the planner they never move.
:func:`reduced_model` removes them at parse time, as Pinocchio's
``buildReducedModel`` does: each free hinge's nominal angle is baked into its
child body's frame, the joint and its motor are deleted, and MuJoCo's
``fusestatic`` merges the now rigid bodies into their parents (masses,
inertias and sites carried over by the compiler). For Talos that leaves the
floating base plus two 6-joint legs: nq 19, nv 18, 13 bodies instead of 39
and 34, a square 18 x 18 task Jacobian instead of 38 x 38.

The kinematics, CoM, CAM and their Jacobians of the reduced model equal the
full model's at any leg configuration with q_f at nominal and q_f_dot = 0
(tests check it against MuJoCo C on the full model). The index maps
``qpos_idx`` / ``dof_idx`` put reduced arrays into the full model's MuJoCo
layout (q_f at nominal, its rates zero): :meth:`jaxcam.planner.PlannerModel.full_qpos`.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from jaxcam.kinematics import kin_tree_from_mj_model
from jaxcam.robot import Robot, RobotConfigError


@dataclasses.dataclass(frozen=True)
class ReducedModel:
    """A :class:`Robot` with q_f locked (``robot``), the full one, and the index maps."""

    robot: Robot  # free_joints == (); the planner runs on this one
    full: Robot
    qpos_idx: np.ndarray  # (nq_r,) full qpos index of each reduced qpos entry
    dof_idx: np.ndarray  # (nv_r,) full dof index of each reduced dof


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _quat_rot(q, v):
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, float), np.asarray(q, float))
    return out


def reduced_model(robot: Robot) -> ReducedModel:
    """Lock ``robot.free_joints`` at ``robot.q_nominal`` (parse time, NumPy and MjSpec)."""
    m = robot.mj_model
    spec = mujoco.MjSpec.from_string(robot.to_xml())
    spec.compiler.fusestatic = True
    free = set(robot.free_joints)
    for b in spec.bodies:
        names = [j.name for j in b.joints]
        locked = [n for n in names if n in free]
        if locked and len(locked) != len(names):
            raise RobotConfigError(f"body {b.name!r} mixes free joints {locked} with leg or root joints")
        if not locked:
            continue
        # MuJoCo applies a body's joints in order, each about its anchor in the
        # frame left by the previous one (mj_kinematics): bake them in that order
        for j in b.joints:
            if j.type != mujoco.mjtJoint.mjJNT_HINGE:
                raise RobotConfigError(f"free joint {j.name!r}: only hinge joints can be locked")
            jid = m.joint(j.name).id
            adr = m.jnt_qposadr[jid]
            theta = float(robot.q_nominal[adr] - m.qpos0[adr])  # MuJoCo rotates by qpos - qpos0
            axis = np.asarray(j.axis, float) / np.linalg.norm(j.axis)
            qloc = np.zeros(4)
            mujoco.mju_axisAngle2Quat(qloc, axis, theta)
            quat = np.asarray(b.quat, float) / np.linalg.norm(b.quat)
            new = _quat_mul(quat, qloc)
            p = np.asarray(j.pos, float)
            b.pos = np.asarray(b.pos, float) + _quat_rot(quat, p) - _quat_rot(new, p)
            b.quat = new
        for j in list(b.joints):
            spec.delete(j)
    for a in list(spec.actuators):
        if a.target in free:
            spec.delete(a)
    model = spec.compile()  # not through XML: the writer rounds the fused inertias

    qpos_idx, dof_idx = [], []
    for j in range(model.njnt):
        fj = m.joint(model.joint(j).name).id
        n_q = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4}.get(int(model.jnt_type[j]), 1)
        n_v = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3}.get(int(model.jnt_type[j]), 1)
        qpos_idx += list(range(m.jnt_qposadr[fj], m.jnt_qposadr[fj] + n_q))
        dof_idx += list(range(m.jnt_dofadr[fj], m.jnt_dofadr[fj] + n_v))
    qpos_idx, dof_idx = np.asarray(qpos_idx), np.asarray(dof_idx)
    names = {model.joint(j).name: j for j in range(model.njnt)}
    leg_q = np.array([[model.jnt_qposadr[names[n]] for n in leg] for leg in robot.leg_joints])
    leg_v = np.array([[model.jnt_dofadr[names[n]] for n in leg] for leg in robot.leg_joints])
    reduced = dataclasses.replace(
        robot, mj_model=model, kin=kin_tree_from_mj_model(model), leg_qpos_idx=leg_q, leg_dof_idx=leg_v,
        free_joints=(), q_nominal=np.asarray(robot.q_nominal)[qpos_idx].copy(),
        qvel_max=np.asarray(robot.qvel_max)[dof_idx].copy(), qacc_max=np.asarray(robot.qacc_max)[dof_idx].copy(),
        effort_max=np.asarray(robot.effort_max)[dof_idx].copy(),
        name=robot.name + " (q_f locked)", _spec_xml="",  # internal model, never saved (plan.npz holds the full one)
    )
    return ReducedModel(reduced, robot, qpos_idx, dof_idx)
