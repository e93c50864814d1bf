"""jaxcam.kinematics and jaxcam.centroidal against MuJoCo C (the oracle)."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from conftest import random_state
from jaxcam import centroidal as C
from jaxcam import kinematics as K

TOL = 1e-9
N_STATES = 5


def _mj(robot, q, v):
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    d.qvel[:] = v
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_comVel(m, d)
    mujoco.mj_subtreeVel(m, d)
    return m, d


fk_jit = jax.jit(K.forward_kinematics)


def test_poses_and_com_match_mujoco(robot):
    rng = np.random.default_rng(1)
    for _ in range(N_STATES):
        q, v = random_state(robot, rng)
        m, d = _mj(robot, q, v)
        fr = fk_jit(robot.kin, jnp.asarray(q))
        np.testing.assert_allclose(fr.xpos, d.xpos, atol=TOL, rtol=0)
        np.testing.assert_allclose(fr.xmat.reshape(-1, 9), d.xmat, atol=TOL, rtol=0)
        np.testing.assert_allclose(fr.xipos, d.xipos, atol=TOL, rtol=0)
        np.testing.assert_allclose(fr.ximat.reshape(-1, 9), d.ximat, atol=TOL, rtol=0)
        np.testing.assert_allclose(fr.site_xpos, d.site_xpos, atol=TOL, rtol=0)
        np.testing.assert_allclose(fr.site_xmat.reshape(-1, 9), d.site_xmat, atol=TOL, rtol=0)
        np.testing.assert_allclose(K.center_of_mass(robot.kin, fr), d.subtree_com[1], atol=TOL, rtol=0)
        comp = K.composite_inertias(robot.kin, fr)
        np.testing.assert_allclose(comp.com[1:], d.subtree_com[1:], atol=TOL, rtol=0)
        np.testing.assert_allclose(comp.mass, robot.mj_model.body_subtreemass, atol=TOL, rtol=0)


def test_jacobians_match_mujoco(robot):
    rng = np.random.default_rng(2)
    m = robot.mj_model
    for _ in range(N_STATES):
        q, v = random_state(robot, rng)
        _, d = _mj(robot, q, v)
        fr = fk_jit(robot.kin, jnp.asarray(q))
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for b in range(1, m.nbody):
            point = d.xipos[b] + rng.normal(0, 0.1, 3)  # any point fixed on body b
            mujoco.mj_jac(m, d, jp, jr, point, b)
            J = K.frame_jacobian(robot.kin, fr, b, jnp.asarray(point))
            np.testing.assert_allclose(J[:3], jp, atol=TOL, rtol=0)
            np.testing.assert_allclose(J[3:], jr, atol=TOL, rtol=0)
            mujoco.mj_jacBody(m, d, jp, jr, b)
            np.testing.assert_allclose(K.body_jacobian(robot.kin, fr, b), np.vstack([jp, jr]), atol=TOL, rtol=0)
        for s in range(m.nsite):
            mujoco.mj_jacSite(m, d, jp, jr, s)
            np.testing.assert_allclose(K.site_jacobian(robot.kin, fr, s), np.vstack([jp, jr]), atol=TOL, rtol=0)
        mujoco.mj_jacSubtreeCom(m, d, jp, 1)
        np.testing.assert_allclose(K.com_jacobian(robot.kin, fr), jp, atol=TOL, rtol=0)


def test_centroidal_momentum_matches_subtree_velocities(robot):
    """A_G qvel == [M subtree_linvel, subtree_angmom] of the root (mj_subtreeVel)."""
    rng = np.random.default_rng(3)
    cmm = jax.jit(C.centroidal_momentum_matrix)
    for _ in range(N_STATES):
        q, v = random_state(robot, rng)
        _, d = _mj(robot, q, v)
        A = np.asarray(cmm(robot.kin, jnp.asarray(q)))
        assert A.shape == (6, robot.nv)
        h = A @ v
        np.testing.assert_allclose(h[:3], robot.mass * d.subtree_linvel[1], atol=TOL, rtol=0)
        np.testing.assert_allclose(h[3:], d.subtree_angmom[1], atol=TOL, rtol=0)


def test_public_api_cmm(talos):
    import jaxcam

    A = jaxcam.centroidal_momentum_matrix(talos, jnp.asarray(talos.q_nominal))
    assert A.shape == (6, talos.nv) and A.dtype == jnp.float64
    # Linear rows are M * J_com; at rest the base translation columns are M * I.
    np.testing.assert_allclose(A[:3, :3], talos.mass * np.eye(3), atol=1e-12)


def _trajectory(robot, t, q0, w, amp, freq, phase):
    """A smooth qpos(t), qvel(t): constant body-frame base rotation rate w,
    sinusoidal base translation and joints."""
    q = np.array(q0, dtype=float)
    dq = np.zeros(robot.nv)
    q[:3] = q0[:3] + amp[:3] * np.sin(freq[:3] * t + phase[:3])
    dq[:3] = amp[:3] * freq[:3] * np.cos(freq[:3] * t + phase[:3])
    rotvec = w * t
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, rotvec / max(np.linalg.norm(rotvec), 1e-300), np.linalg.norm(rotvec))
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, q0[3:7], quat)
    q[3:7] = out
    dq[3:6] = w
    q[7:] = q0[7:] + amp[3:] * np.sin(freq[3:] * t + phase[3:])
    dq[6:] = amp[3:] * freq[3:] * np.cos(freq[3:] * t + phase[3:])
    return q, dq


def test_time_derivatives_match_finite_differences(robot):
    """A_G_dot and every J_dot against central differences along q(t)."""
    rng = np.random.default_rng(4)
    q0, _ = random_state(robot, rng)
    nj = robot.nq - 7
    w = rng.normal(0, 1.0, 3)
    amp = rng.uniform(0.05, 0.3, 3 + nj)
    freq = rng.uniform(1.0, 4.0, 3 + nj)
    phase = rng.uniform(0, 2 * np.pi, 3 + nj)
    sites = (robot.site_id("left_sole"), robot.site_id("right_sole"))
    terms = jax.jit(lambda q, v: C.task_terms(robot.kin, q, v, sites))
    # qvel from the trajectory must be the true rate: check d qpos/dt too.
    h = 1e-5
    for t in (0.1, 0.7):
        q, v = _trajectory(robot, t, q0, w, amp, freq, phase)
        qp, _ = _trajectory(robot, t + h, q0, w, amp, freq, phase)
        qm, _ = _trajectory(robot, t - h, q0, w, amp, freq, phase)
        np.testing.assert_allclose(K.qpos_derivative(robot.kin, q, v), (qp - qm) / (2 * h), atol=1e-7)
        T = terms(jnp.asarray(q), jnp.asarray(v))
        Tp = terms(jnp.asarray(qp), jnp.asarray(v))
        Tm = terms(jnp.asarray(qm), jnp.asarray(v))
        for name in ("J_com", "J_base", "J_sites", "A_G"):
            fd = (np.asarray(getattr(Tp, name)) - np.asarray(getattr(Tm, name))) / (2 * h)
            an = np.asarray(getattr(T, name + "_dot"))
            scale = max(1.0, np.abs(an).max())
            np.testing.assert_allclose(an, fd, atol=1e-6 * scale, rtol=0, err_msg=name)


def test_task_terms_match_mujoco(robot):
    """Poses, Jacobians and the bias accelerations Jdot v against MuJoCo C.

    MuJoCo's oracle for Jdot v: with qacc = 0 and gravity off,
    mj_rnePostConstraint + mj_objectAcc give each frame's classical
    acceleration, which is then exactly Jdot v.
    """
    rng = np.random.default_rng(5)
    m = robot.mj_model
    sites = (robot.site_id("left_sole"), robot.site_id("right_sole"))
    terms = jax.jit(lambda q, v: C.task_terms(robot.kin, q, v, sites))
    gravity = m.opt.gravity.copy()
    try:
        m.opt.gravity[:] = 0.0
        for _ in range(3):
            q, v = random_state(robot, rng)
            _, d = _mj(robot, q, v)
            d.qacc[:] = 0.0
            mujoco.mj_rnePostConstraint(m, d)
            T = terms(jnp.asarray(q), jnp.asarray(v))
            np.testing.assert_allclose(T.com, d.subtree_com[1], atol=TOL)
            np.testing.assert_allclose(T.site_xpos, d.site_xpos[list(sites)], atol=TOL)
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            acc = np.zeros(6)
            for k, s in enumerate(sites):
                mujoco.mj_jacSite(m, d, jp, jr, s)
                np.testing.assert_allclose(T.J_sites[k], np.vstack([jp, jr]), atol=TOL)
                mujoco.mj_objectAcceleration(m, d, mujoco.mjtObj.mjOBJ_SITE, s, acc, 0)  # [rot; lin]
                bias = np.asarray(T.J_sites_dot[k]) @ v
                np.testing.assert_allclose(bias[:3], acc[3:], atol=TOL)
                np.testing.assert_allclose(bias[3:], acc[:3], atol=TOL)
            mujoco.mj_objectAcceleration(m, d, mujoco.mjtObj.mjOBJ_XBODY, 1, acc, 0)  # body origin
            bias = np.asarray(T.J_base_dot) @ v
            np.testing.assert_allclose(bias[:3], acc[3:], atol=TOL)
            np.testing.assert_allclose(bias[3:], acc[:3], atol=TOL)
    finally:
        m.opt.gravity[:] = gravity


def test_vmap_equals_loop_and_no_recompile(talos):
    rng = np.random.default_rng(6)
    states = [random_state(talos, rng) for _ in range(4)]
    Q = jnp.asarray(np.stack([s[0] for s in states]))
    V = jnp.asarray(np.stack([s[1] for s in states]))
    sites = (talos.site_id("left_sole"), talos.site_id("right_sole"))
    traces = []

    def f(tree, q, v):
        traces.append(1)
        return C.task_terms(tree, q, v, sites)

    batched = jax.jit(jax.vmap(f, in_axes=(None, 0, 0)))
    out = batched(talos.kin, Q, V)
    for i in range(4):
        single = C.task_terms(talos.kin, Q[i], V[i], sites)
        for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(single)):
            np.testing.assert_allclose(a[i], b, rtol=0, atol=1e-12)
    n = len(traces)
    # New numbers: new states and a new (heavier) tree with the same structure.
    heavier = dataclasses.replace(talos.kin, body_mass=talos.kin.body_mass * 1.1)
    batched(heavier, Q + 0.01, V * 2.0)
    batched(talos.kin, Q * 1.0 - 0.02, V)
    assert len(traces) == n, "new numeric inputs recompiled"


def test_translated_robot_keeps_precision(talos):
    """Float64 cancellation: 1 km from the origin the CAM still matches MuJoCo."""
    rng = np.random.default_rng(7)
    q, v = random_state(talos, rng)
    q[:3] += 1000.0
    _, d = _mj(talos, q, v)
    A = np.asarray(C.centroidal_momentum_matrix(talos.kin, jnp.asarray(q)))
    np.testing.assert_allclose(A[3:] @ v, d.subtree_angmom[1], atol=1e-8)


def test_closed_form_rates_equal_the_forward_mode_derivative(robot):
    """task_terms' hand-derived J_dot and A_G_dot against jax.jvp of the
    Jacobians along qpos_derivative(qvel), at random states (free base tilted)."""
    rng = np.random.default_rng(11)
    sites = (robot.site_id("left_sole"), robot.site_id("right_sole"))

    def by_jvp(q, v):
        dq = K.qpos_derivative(robot.kin, q, v)
        return jax.jvp(lambda x: C.task_jacobians(robot.kin, x, sites), (q,), (dq,))[1][1]

    closed = jax.jit(lambda q, v: C.task_terms(robot.kin, q, v, sites))
    ref = jax.jit(by_jvp)
    for _ in range(3):
        q, v = (jnp.asarray(a) for a in random_state(robot, rng))
        T = closed(q, v)
        for name, want in zip(("J_com_dot", "J_base_dot", "J_sites_dot", "A_G_dot"), ref(q, v)):
            got = np.asarray(getattr(T, name))
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * max(1.0, np.abs(want).max()), err_msg=name)
        A, A_dot = C.centroidal_momentum_matrix_and_rate(robot.kin, q, v)
        np.testing.assert_allclose(A_dot, T.A_G_dot, rtol=0, atol=1e-12)


def test_euler_of_inverts_euler_rotation_and_rebuilds_the_matrix_at_the_singular_pitch():
    """rotations.euler_of gives back (roll, pitch, yaw) of R = Rz Ry Rx for
    |pitch| < pi / 2, and at pitch = +-pi / 2 (roll and yaw on one axis)
    angles whose rotation is R."""
    from jaxcam.rotations import euler_of, euler_rotation

    rng = np.random.default_rng(5)
    rpy = np.column_stack([rng.uniform(-np.pi, np.pi, 200), rng.uniform(-1.5, 1.5, 200), rng.uniform(-np.pi, np.pi, 200)])
    R = jax.vmap(euler_rotation)(jnp.asarray(rpy))
    np.testing.assert_allclose(euler_of(R), rpy, atol=1e-12)
    for pitch in (np.pi / 2, -np.pi / 2):
        R = euler_rotation(jnp.array([0.3, pitch, -1.1]))
        np.testing.assert_allclose(euler_rotation(euler_of(R)), R, atol=1e-12)


def test_so3_exp_is_mujocos_rotation_and_inverts_so3_log_near_the_identity_too():
    """rotations.so3_exp(phi) is MuJoCo C's rotation by |phi| about phi / |phi|
    (mju_axisAngle2Quat, mju_quat2Mat) to 1e-14, orthonormal, inverts
    so3_log, and is smooth at phi = 0 (its series branch, angles down to
    1e-12 rad): its derivative there is skew(dphi), checked against central
    differences."""
    from jax.test_util import check_grads

    from jaxcam.rotations import skew, so3_exp, so3_log

    rng = np.random.default_rng(11)
    for scale in (2.5, 1e-3, 1e-5, 1e-12):
        for _ in range(20):
            phi = rng.normal(size=3)
            phi *= scale * rng.uniform(0.2, 1.0) / np.linalg.norm(phi)
            R = np.asarray(so3_exp(jnp.asarray(phi)))
            quat, mat = np.zeros(4), np.zeros(9)
            mujoco.mju_axisAngle2Quat(quat, phi / np.linalg.norm(phi), np.linalg.norm(phi))
            mujoco.mju_quat2Mat(mat, quat)
            np.testing.assert_allclose(R, mat.reshape(3, 3), atol=1e-14)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
            np.testing.assert_allclose(so3_log(jnp.asarray(R)), phi, atol=1e-14, rtol=1e-12)
    d = jnp.array([0.3, -0.2, 0.5])
    _, tangent = jax.jvp(so3_exp, (jnp.zeros(3),), (d,))
    np.testing.assert_allclose(tangent, skew(d), atol=1e-15)
    exp = jax.jit(so3_exp)
    check_grads(exp, (jnp.array([0.4, -0.7, 0.2]),), order=2, modes=("fwd", "rev"))
    check_grads(exp, (jnp.array([1e-5, 2e-5, -1e-5]),), order=1, modes=("fwd", "rev"))
