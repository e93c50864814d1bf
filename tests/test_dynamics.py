"""Inverse dynamics against MuJoCo C, the contact split's laws, limits from the robot's own data."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import random_state
from jaxcam import dynamics, gait


def _oracle(robot, q, v, a, bodies, points, forces, moments):
    """mj_inverse (constraints off) less the external wrenches' J' w (mj_jac at each point)."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    flags = m.opt.disableflags
    m.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    try:
        d.qpos[:], d.qvel[:], d.qacc[:] = q, v, a
        mujoco.mj_inverse(m, d)
    finally:
        m.opt.disableflags = flags
    out = d.qfrc_inverse.copy()
    for b, p, f, n in zip(bodies, points, forces, moments):
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jp, jr, p, b)
        out -= jp.T @ f + jr.T @ n
    return out


def test_inverse_dynamics_matches_mj_inverse_with_contact_wrenches(robot):
    """Random states, accelerations and a wrench on each sole body: to 1e-9 relative
    (armature and joint damping included, as mj_inverse has them)."""
    rng = np.random.default_rng(7)
    sites = [robot.site_id(f.site) for f in robot.feet]
    bodies = tuple(int(robot.mj_model.site_bodyid[s]) for s in sites)
    fn = jax.jit(lambda q, v, a, P, F, N: dynamics.inverse_dynamics(
        robot.kin, q, v, a, dynamics.ExternalWrenches(bodies, P, F, N)))
    for _ in range(4):
        q, v = random_state(robot, rng)
        a = rng.normal(0.0, 5.0, robot.nv)
        P = rng.normal(0.0, 1.0, (2, 3))
        F, N = rng.normal(0.0, 300.0, (2, 3)), rng.normal(0.0, 20.0, (2, 3))
        ref = _oracle(robot, q, v, a, bodies, P, F, N)
        out = np.asarray(fn(q, v, a, P, F, N))
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))


def _soles(rng, side_by_side=False):
    """Two soles of Talos' size: centres (2, 3), yaws (2,), half sizes (2, 2)."""
    half = np.array([[0.1104, 0.0672]] * 2)
    if side_by_side:
        c = np.array([[0.0, 0.1, 0.0], [0.0, -0.1, 0.0]])
    else:  # a stride, the feet turned a little against each other
        c = np.array([[0.0, 0.09, 0.0], [rng.uniform(-0.45, 0.45), rng.uniform(-0.25, -0.12), 0.0]])
    return c, rng.uniform(-0.3, 0.3, 2) * (not side_by_side), half


def _inside(p, c, yaw, half):
    cs, sn = np.cos(yaw), np.sin(yaw)
    d = p[:2] - c[:2]
    local = np.array([cs * d[0] + sn * d[1], -sn * d[0] + cs * d[1]])
    return np.all(np.abs(local) <= half + 1e-12)


def _wrench_about(w, point):
    """Total force and moment about ``point`` of the soles' wrenches."""
    f = np.asarray(w.force).sum(0)
    n = sum(np.asarray(w.moment[i]) + np.cross(np.asarray(w.cop[i]) - point, np.asarray(w.force[i])) for i in range(2))
    return f, n


@pytest.mark.parametrize("support", [gait.SUPPORT_LEFT, gait.SUPPORT_RIGHT, gait.SUPPORT_DOUBLE])
def test_sole_wrenches_sum_to_the_centroidal_wrench(support):
    """In single support the stance sole carries the whole centroidal wrench; in
    double support the split sums to it too (force and moment about the CoM)."""
    rng = np.random.default_rng(support)
    fn = jax.jit(dynamics.contact_wrenches)
    for _ in range(20):
        c, yaw, half = _soles(rng)
        com = np.array([0.1, 0.0, 0.85]) + rng.normal(0, 0.05, 3)
        f = np.array([0.0, 0.0, 880.0]) + rng.normal(0, 80.0, 3)
        l_dot = rng.normal(0.0, 10.0, 3)
        cop = np.array([*com[:2] + rng.normal(0, 0.05, 2), 0.0])  # any point on the floor
        w = fn(support, com, f, l_dot, cop, c, yaw, half)
        ftot, n_com = _wrench_about(w, com)
        np.testing.assert_allclose(ftot, f, rtol=1e-12)
        np.testing.assert_allclose(n_com, l_dot, atol=1e-9)
        if support != gait.SUPPORT_DOUBLE:
            stance = 0 if support == gait.SUPPORT_LEFT else 1
            assert float(w.share[stance]) == 1.0 and float(w.share[1 - stance]) == 0.0
            np.testing.assert_allclose(w.cop[stance], cop, atol=1e-15)


@pytest.mark.parametrize("side_by_side", [False, True])
def test_each_sole_cop_is_inside_its_sole_when_the_total_cop_is(side_by_side):
    """Double support: for CoPs drawn in the support polygon of the two soles (the
    convex hull of their corners), each sole's CoP lies inside that sole."""
    rng = np.random.default_rng(3 + side_by_side)
    fn = jax.jit(dynamics.contact_wrenches)
    checked = 0
    for _ in range(40):
        c, yaw, half = _soles(rng, side_by_side)
        yaw = np.zeros(2)  # equal orientations: the polygon is the Minkowski sum the split is exact on
        corners = [c[i, :2] + s * half[i] for i in range(2) for s in ([1, 1], [1, -1], [-1, 1], [-1, -1])]
        lam = rng.dirichlet(np.ones(8), 5)
        for p_xy in lam @ np.asarray(corners):
            cop = np.array([*p_xy, 0.0])
            w = fn(gait.SUPPORT_DOUBLE, np.array([0.0, 0.0, 0.85]), np.array([20.0, -5.0, 880.0]),
                   np.zeros(3), cop, c, yaw, half)
            for i in range(2):
                assert _inside(np.asarray(w.cop[i]), c[i], yaw[i], half[i]), (p_xy, c, np.asarray(w.cop))
            checked += 1
    assert checked == 200


def test_contact_split_batched_equals_looped_without_recompiling():
    rng = np.random.default_rng(0)
    c, yaw, half = _soles(rng)
    n = 6
    args = (np.array([0, 1, 2, 0, 3, 0]), rng.normal(0, 0.1, (n, 3)) + [0, 0, 0.85],
            rng.normal(0, 50, (n, 3)) + [0, 0, 880], rng.normal(0, 5, (n, 3)), rng.normal(0, 0.1, (n, 3)) * [1, 1, 0],
            np.tile(c, (n, 1, 1)), np.tile(yaw, (n, 1)), np.tile(half, (n, 1, 1)))
    batched = jax.jit(jax.vmap(dynamics.contact_wrenches))
    out = batched(*args)
    for i in range(n):
        one = dynamics.contact_wrenches(*(a[i] for a in args))
        for x, y in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(one)):
            np.testing.assert_allclose(np.asarray(x)[i], np.asarray(y), rtol=1e-14, atol=1e-14)
    assert float(jnp.max(out.share[4])) == 0.0  # flight: no sole loaded
    n_compiles = batched._cache_size()
    batched(*(a * 1.01 if a.dtype.kind == "f" else a for a in args))  # new numbers, same shapes
    assert batched._cache_size() == n_compiles


def test_friction_ratio_and_unilateral_contact():
    w = dynamics.ContactWrenches(force=jnp.array([[30.0, 40.0, 100.0], [3.0, 4.0, -1.0]]),
                                 moment=jnp.zeros((2, 3)), cop=jnp.zeros((2, 3)), share=jnp.array([0.7, 0.3]))
    r = np.asarray(dynamics.friction_ratio(w, 0.5))
    assert r[0] == pytest.approx(1.0) and np.isinf(r[1])  # |f_xy| = 50 = 0.5 x 100; a pulling sole
    unloaded = w._replace(share=jnp.array([1.0, 0.0]))
    assert np.asarray(dynamics.friction_ratio(unloaded, 0.5))[1] == 0.0


def test_acceleration_limits_derived_from_efforts(robot):
    """Where a robot publishes none (from_effort): effort / M_jj at the nominal
    posture, M from MuJoCo's mj_fullM (armature included); the effort limits are
    the URDF's, on the motors."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.q_nominal
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    legs = robot.leg_dof_idx.reshape(-1)
    efforts = np.array([m.actuator_ctrlrange[m.actuator(n).id, 1] for leg in robot.leg_joints for n in leg])
    np.testing.assert_array_equal(robot.effort_max[legs], efforts)
    np.testing.assert_allclose(robot.qacc_max[legs], efforts / np.diag(M)[legs], rtol=1e-12)
    assert np.all(np.isinf(robot.effort_max[:6]))
    assert robot.friction == 0.7 and np.all(m.geom_friction[:, 0] == 0.7)  # the soles and the floor


def test_inverse_dynamics_batched_equals_looped_without_recompiling(talos):
    rng = np.random.default_rng(11)
    states = [random_state(talos, rng) for _ in range(3)]
    Q = np.stack([q for q, _ in states])
    V = np.stack([v for _, v in states])
    A = rng.normal(0.0, 3.0, V.shape)
    fn = jax.jit(jax.vmap(lambda q, v, a: dynamics.inverse_dynamics(talos.kin, q, v, a)))
    out = np.asarray(fn(Q, V, A))
    for i in range(3):
        np.testing.assert_allclose(out[i], dynamics.inverse_dynamics(talos.kin, Q[i], V[i], A[i]), rtol=1e-13,
                                   atol=1e-10)
    n = fn._cache_size()
    fn(Q, 2.0 * V, A)
    assert fn._cache_size() == n
