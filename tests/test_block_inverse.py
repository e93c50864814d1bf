"""The task Jacobian's block inverse and the dogleg IK, checked against LAPACK (NumPy) and the LM."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcam import kinematics as kin
from jaxcam import planner
from jaxcam.rotations import axis_angle_to_mat
from jaxcam.solvers import ik
from jaxcam.solvers.block_inverse import BlockPattern, block_inverse, block_solve, check_pattern, small_inverse, take


def _random_q(robot_q, nq, rng, spread=0.3):
    q = np.asarray(robot_q, dtype=float).copy()
    q[:3] += rng.normal(0.0, 0.1, 3)
    quat = q[3:7] + rng.normal(0.0, 0.2, 4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] += rng.normal(0.0, spread, nq - 7)
    return jnp.asarray(q)


def _targets(tree, spec, q):
    fr = kin.forward_kinematics(tree, q)
    sites = np.asarray(spec.sole_sites)
    return ik.PoseTargets(com=kin.center_of_mass(tree, fr), base_rot=fr.xmat[spec.base_body],
                          sole_pos=fr.site_xpos[sites], sole_rot=fr.site_xmat[sites],
                          posture=q[np.asarray(spec.posture_qpos, dtype=int)])


@pytest.fixture(scope="module")
def full_talos(talos):
    """The full Talos (free joints held by posture rows: a 26 x 26 Schur block, LAPACK)."""
    spec = ik.task_spec(talos)
    return talos.kin, spec, ik.task_block_pattern(talos.kin, spec, talos.leg_dof_idx), talos.q_nominal


@pytest.fixture(scope="module")
def reduced_talos(talos):
    """The planner's reduced Talos (a 6 x 6 Schur block, no LAPACK)."""
    m = planner.planner_model(talos)
    return m.tree, m.spec, m.blocks, m.q_nominal


@pytest.mark.parametrize("which", ["full_talos", "reduced_talos"])
def test_block_inverse_and_solve_equal_lapack_on_task_jacobians(which, request):
    tree, spec, pattern, q0 = request.getfixturevalue(which)
    assert pattern is not None
    rng = np.random.default_rng(1)
    inv = jax.jit(lambda J: block_inverse(pattern, J))
    solve = jax.jit(lambda J, b: block_solve(pattern, J, b))
    for _ in range(4):
        q = _random_q(q0, tree.nq, rng)
        other = _targets(tree, spec, _random_q(q0, tree.nq, rng))
        _, J = ik.whole_body_residual(tree, spec, q, other)  # orientation rows with J_l^-1 too
        J_np = np.asarray(J)
        ref = np.linalg.inv(J_np)  # NumPy's LAPACK: the oracle
        scale = np.max(np.abs(ref))
        np.testing.assert_allclose(np.asarray(inv(J)), ref, rtol=0, atol=1e-11 * scale * np.linalg.cond(J_np))
        b = rng.normal(size=J.shape[0])
        x = np.asarray(solve(J, jnp.asarray(b)))
        np.testing.assert_allclose(J_np @ x, b, rtol=0, atol=1e-10 * np.linalg.cond(J_np))


def test_small_inverse_pivots_and_flags_singular_matrices():
    rng = np.random.default_rng(2)
    f = jax.jit(small_inverse)
    for n in (1, 3, 6, 8):
        M = rng.normal(size=(n, n)) + n * np.eye(n)
        P = np.eye(n)[rng.permutation(n)]  # zero diagonal entries: needs the row swaps
        for A in (M, P @ M, P):
            np.testing.assert_allclose(np.asarray(f(jnp.asarray(A))), np.linalg.inv(A), rtol=0,
                                       atol=1e-12 * np.linalg.cond(A) * np.max(np.abs(np.linalg.inv(A))))
    # singular: a zero row gives non-finite entries; a row dependent up to rounding huge ones (as LAPACK)
    zero_row = rng.normal(size=(6, 6))
    zero_row[4] = 0.0
    assert not np.all(np.isfinite(np.asarray(f(jnp.asarray(zero_row)))))
    dep = rng.normal(size=(6, 6))
    dep[3] = dep[0] + 2.0 * dep[1]
    assert np.max(np.abs(np.asarray(f(jnp.asarray(dep))))) > 1e12


def test_take_by_slices_equals_indexing():
    """take(x, idx, axis) is x[idx] along the axis for any static index array
    (contiguous runs, single entries, reversals, repeats)."""
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.normal(size=(7, 9)))
    for idx in (np.arange(7), np.array([3, 4, 5, 0, 1, 2, 6]), rng.permutation(7), np.array([6, 5, 4]),
                np.array([2, 2, 3]), np.array([4])):
        assert np.array_equal(np.asarray(take(x, idx, 0)), np.asarray(x)[idx])
    for idx in (rng.permutation(9), np.array([8, 0, 1, 2])):
        assert np.array_equal(np.asarray(take(x, idx, 1)), np.asarray(x)[:, idx])


def test_pattern_is_found_from_the_chains_and_refused_when_it_does_not_fit(reduced_talos, talos):
    tree, spec, pattern, _ = reduced_talos
    legs = np.asarray(talos.leg_dof_idx)  # full layout; the reduced model keeps the leg dofs at 6..17
    assert pattern.diag_cols == (tuple(range(6, 12)), tuple(range(12, 18)))
    # the legs swapped: each sole's chain then holds the other "leg": D is not block diagonal
    m = planner.planner_model(talos)
    assert ik.task_block_pattern(tree, spec, m.leg_dofs.reshape(2, 6)[::-1]) is None
    assert ik.task_block_pattern(talos.kin, ik.task_spec(talos), legs) is not None
    with pytest.raises(ValueError, match="permutation of range"):
        check_pattern(pattern._replace(rest_rows=(0, 1, 2)), 18)
    with pytest.raises(ValueError, match="must be square"):
        check_pattern(BlockPattern(((0, 1),), ((0,),), (2,), (1, 2)), 3)


def test_vmap_equals_loop_and_new_numbers_do_not_recompile(reduced_talos):
    tree, spec, pattern, q0 = reduced_talos
    rng = np.random.default_rng(3)
    tg = _targets(tree, spec, q0)
    Js = jnp.stack([ik.whole_body_residual(tree, spec, _random_q(q0, tree.nq, rng), tg)[1] for _ in range(5)])
    f = jax.jit(lambda J: block_inverse(pattern, J))
    vm = jax.jit(jax.vmap(lambda J: block_inverse(pattern, J)))(Js)
    for i in range(Js.shape[0]):
        np.testing.assert_array_equal(np.asarray(vm[i]), np.asarray(f(Js[i])))
    f(Js[0] * 1.1)
    assert f._cache_size() == 1


def test_dogleg_ik_reaches_the_lm_solution_and_reports_unreachable_targets(reduced_talos):
    tree, spec, pattern, q0 = reduced_talos
    fr = kin.forward_kinematics(tree, q0)
    sites = np.asarray(spec.sole_sites)
    base = _targets(tree, spec, q0)
    targets = base._replace(com=base.com + jnp.array([0.04, 0.03, -0.04]),
                            base_rot=axis_angle_to_mat(jnp.array([0.0, 0.0, 1.0]), 0.1) @ fr.xmat[1],
                            sole_pos=fr.site_xpos[sites] + jnp.array([[0.12, 0.0, 0.06], [0.0, 0.0, 0.0]]))
    dog = jax.jit(lambda q, t: ik.whole_body_ik(tree, spec, q, t, blocks=pattern))
    lm = jax.jit(lambda q, t: ik.whole_body_ik(tree, spec, q, t))
    rng = np.random.default_rng(4)
    for _ in range(3):
        start = q0.at[7:].add(jnp.asarray(rng.normal(0.0, 0.05, tree.nq - 7)))  # near nominal: one IK branch
        a, b = dog(start, targets), lm(start, targets)
        assert bool(a.converged) and bool(b.converged)
        assert float(a.residual_norm) <= 1e-10
        np.testing.assert_allclose(np.asarray(a.q), np.asarray(b.q), atol=1e-8)
    # a foot 1.5 m from the other: no configuration reaches it; reported, finite, no exception
    far = targets._replace(sole_pos=targets.sole_pos.at[0, 0].add(1.5))
    res = dog(q0, far)
    assert not bool(res.converged)
    assert np.all(np.isfinite(np.asarray(res.q))) and np.isfinite(float(res.residual_norm))
    assert float(res.residual_norm) > 0.1


def test_structured_and_dense_planner_paths_give_the_same_dynamics(talos):
    """computeIKwithCMM along a gait's samples: dogleg + block inverse against LM + LAPACK."""
    from jaxcam import dcm, gait

    st, p, _ = gait.load_gait("configs/gaits/paper_timing_case.yaml")
    plan = dcm.plan_dcm(p, st)
    out = []
    for structured in (True, False):
        m = planner.planner_model(talos, structured)
        W = planner.default_swing_waypoints(p, st)
        f = jax.jit(lambda X, Xd, Xdd, t, m=m, W=W: planner.dynamics_along(m, p, st, W, X, Xd, Xdd, t, m.q_nominal))
        out.append(f(*planner.dynamics_samples(st, plan)))
    a, b = out
    assert bool(jnp.all(a.ik_converged)) and bool(jnp.all(b.ik_converged))
    # both solve to |r| <= 1e-10: q differs by ~5e-10, amplified by J^-1 (entries ~6) and its derivatives
    for name, atol in (("q", 2e-9), ("qd", 5e-9), ("qdd", 5e-8), ("cam_rate", 5e-8), ("J_inv", 2e-8)):
        np.testing.assert_allclose(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), rtol=0, atol=atol,
                                   err_msg=name)
