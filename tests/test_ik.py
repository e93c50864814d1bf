"""Levenberg-Marquardt whole-body IK on Talos, checked with MuJoCo C."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxcam import kinematics as kin
from jaxcam.rotations import axis_angle_to_mat, so3_left_jacobian_inv, so3_log
from jaxcam.solvers import ik


@pytest.fixture(scope="module")
def setup(talos):
    spec = ik.task_spec(talos)
    q_nom = jnp.asarray(talos.q_nominal)
    fr = kin.forward_kinematics(talos.kin, q_nom)
    sites = np.asarray(spec.sole_sites)
    step = jnp.array([[0.12, 0.0, 0.06], [0.0, 0.0, 0.0]])  # left foot swung forward and up
    targets = ik.PoseTargets(
        com=kin.center_of_mass(talos.kin, fr) + jnp.array([0.04, 0.03, -0.04]),
        base_rot=axis_angle_to_mat(jnp.array([0.0, 0.0, 1.0]), 0.1) @ fr.xmat[1],
        sole_pos=fr.site_xpos[sites] + step,
        sole_rot=fr.site_xmat[sites],
        posture=q_nom[np.asarray(spec.posture_qpos)],
    )
    solve = jax.jit(lambda q0, t: ik.whole_body_ik(talos.kin, spec, q0, t))
    return spec, q_nom, targets, solve


def _perturbed(talos, rng):
    q0 = talos.q_nominal.copy()
    q0[:3] += rng.normal(0.0, 0.03, 3)
    q0[7:] += rng.normal(0.0, 0.15, talos.nq - 7)
    return jnp.asarray(q0)


def test_task_jacobian_is_square(talos, setup):
    spec, q_nom, targets, _ = setup
    r, J = ik.whole_body_residual(talos.kin, spec, q_nom, targets)
    assert J.shape == (talos.nv, talos.nv) == (r.shape[0], talos.nv)


def test_converges_from_perturbed_starts_and_mujoco_agrees(talos, setup):
    spec, _, targets, solve = setup
    rng = np.random.default_rng(0)
    d = mujoco.MjData(talos.mj_model)
    for _ in range(3):
        res = solve(_perturbed(talos, rng), targets)
        assert bool(res.converged)
        assert float(res.residual_norm) <= 1e-8
        assert int(res.iterations) <= 20
        # independent check of the tasks with MuJoCo C at the solution
        d.qpos[:] = np.asarray(res.q)
        mujoco.mj_kinematics(talos.mj_model, d)
        mujoco.mj_comPos(talos.mj_model, d)
        np.testing.assert_allclose(d.subtree_com[0], targets.com, atol=1e-8)
        for k, site in enumerate(spec.sole_sites):
            np.testing.assert_allclose(d.site_xpos[site], targets.sole_pos[k], atol=1e-8)
            R = d.site_xmat[site].reshape(3, 3)
            assert np.linalg.norm(np.asarray(so3_log(jnp.asarray(R @ np.asarray(targets.sole_rot[k]).T)))) <= 1e-8
        assert abs(np.linalg.norm(res.q[3:7]) - 1.0) < 1e-12


def test_unreachable_target_is_reported(talos, setup):
    _, q_nom, targets, solve = setup
    far = targets._replace(sole_pos=targets.sole_pos.at[0, 0].add(0.9))
    res = solve(q_nom, far)
    assert not bool(res.converged)
    assert float(res.residual_norm) > 0.05
    assert np.all(np.isfinite(res.q))
    assert int(res.iterations) <= 50


def test_warm_start_from_the_solution_needs_no_iterations(talos, setup):
    _, q_nom, targets, solve = setup
    res = solve(q_nom, targets)
    again = solve(res.q, targets)
    assert bool(again.converged) and int(again.iterations) == 0


def test_vmap_equals_loop(talos, setup):
    spec, q_nom, targets, solve = setup
    rng = np.random.default_rng(1)
    q0 = jnp.stack([_perturbed(talos, rng) for _ in range(3)])
    shifts = jnp.array([[0.0, 0.0, 0.0], [0.02, -0.01, 0.0], [0.9, 0.0, 0.0]])  # the last unreachable
    tb = jax.tree_util.tree_map(lambda a: jnp.stack([a] * 3), targets)
    tb = tb._replace(sole_pos=tb.sole_pos.at[:, 0].add(shifts))
    vm = jax.jit(jax.vmap(lambda q, t: ik.whole_body_ik(talos.kin, spec, q, t)))(q0, tb)
    for i in range(3):
        one = solve(q0[i], jax.tree_util.tree_map(lambda a: a[i], tb))
        np.testing.assert_allclose(vm.q[i], one.q, atol=1e-12)
        assert bool(vm.converged[i]) == bool(one.converged)
        assert int(vm.iterations[i]) == int(one.iterations)
    assert [bool(c) for c in vm.converged] == [True, True, False]


def test_left_jacobian_inverse_against_finite_differences():
    rng = np.random.default_rng(2)
    for phi in [rng.normal(size=3) * 0.7, np.array([1e-6, -2e-6, 0.5e-6]), np.zeros(3)]:
        R = np.asarray(axis_angle_to_mat(jnp.asarray(phi / max(np.linalg.norm(phi), 1e-300)), np.linalg.norm(phi)))
        h = 1e-6
        num = np.zeros((3, 3))
        for k in range(3):
            w = np.zeros(3)
            w[k] = h
            Rp = np.asarray(axis_angle_to_mat(jnp.asarray(np.eye(3)[k]), h)) @ R
            Rm = np.asarray(axis_angle_to_mat(jnp.asarray(np.eye(3)[k]), -h)) @ R
            num[:, k] = (np.asarray(so3_log(jnp.asarray(Rp))) - np.asarray(so3_log(jnp.asarray(Rm)))) / (2 * h)
        np.testing.assert_allclose(so3_left_jacobian_inv(jnp.asarray(phi)), num, atol=1e-7)


def test_so3_log_is_differentiable_at_the_identity():
    """d log(exp(w^)) / dw = I at w = 0 in forward and reverse mode (IK residuals
    sit exactly at the identity once converged)."""
    f = lambda w: so3_log(axis_angle_to_mat(jnp.array([0.0, 0.0, 1.0]), w[2]) @ axis_angle_to_mat(  # noqa: E731
        jnp.array([1.0, 0.0, 0.0]), w[0]) @ axis_angle_to_mat(jnp.array([0.0, 1.0, 0.0]), w[1]))
    for jac in (jax.jacfwd(f), jax.jacrev(f)):
        np.testing.assert_allclose(jac(jnp.zeros(3)), np.eye(3), atol=1e-12)


def test_ik_solution_derivatives_forward_and_reverse(talos, setup):
    """Implicit differentiation of q* with respect to the targets: forward and
    reverse mode against central differences of the solver itself."""
    spec, q_nom, targets, _ = setup
    w = jnp.asarray(np.random.default_rng(5).normal(size=talos.nq))

    @jax.jit  # one compile per mode; run op by op, check_grads' evaluations each traced the solve anew
    def f(com, sole):
        t = targets._replace(com=com, sole_pos=targets.sole_pos.at[0].set(sole))
        return jnp.dot(w, ik.whole_body_ik(talos.kin, spec, q_nom, t, ik.IKSettings(tol=1e-13)).q)

    check_grads(f, (targets.com, targets.sole_pos[0]), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-6, rtol=1e-6)
