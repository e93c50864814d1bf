"""Structured constraint operators against their dense matrices, and the ADMM
on an operator against the same QP in dense form (and Clarabel)."""

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from jaxcam.solvers import ADMM, QP, ADMMSettings, Status
from jaxcam.solvers.operators import DenseOperator, SplineJointOperator
from oracles.qp import clarabel_solve

S, N_K, N_L = 7, 9, 6
TIGHT = ADMMSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=60000)


def _operator(seed, scaled=True):
    rng = np.random.default_rng(seed)
    r = lambda *shape: jnp.asarray(rng.normal(size=shape))  # noqa: E731
    m, n = S * (6 + 2 * N_L), 6 * N_K
    row = jnp.asarray(rng.uniform(0.2, 3.0, m)) if scaled else jnp.ones(m)
    col = jnp.asarray(rng.uniform(0.2, 3.0, n)) if scaled else jnp.ones(n)
    return SplineJointOperator.from_rows(r(S, N_K), r(S, N_K), r(S, N_K), r(S, N_L, 6), r(S, N_L, 6), row, col)


def _dense_oracle(op):
    """The matrix of the operator's docstring, entry by entry (kron of spline
    rows with I_6, per-sample joint maps), then the row and column scales."""
    Pr, Vr, Ar, G, H = (np.asarray(a) for a in (op.Pr, op.Vr, op.Ar, op.G, op.H))
    eye = np.eye(6)
    cart = np.concatenate([np.kron(Pr[s][None], eye) for s in range(S)])
    vel = np.concatenate([G[s] @ np.kron(Vr[s][None], eye) for s in range(S)])
    acc = np.concatenate([G[s] @ np.kron(Ar[s][None], eye) + H[s] @ np.kron(Vr[s][None], eye) for s in range(S)])
    A = np.concatenate([cart, vel, acc])
    return np.asarray(op.row)[:, None] * A * np.asarray(op.col)[None, :]


def test_spline_joint_operator_is_its_dense_matrix():
    rng = np.random.default_rng(3)
    for seed in range(3):
        op = _operator(seed)
        A = _dense_oracle(op)
        m, n = A.shape
        assert op.shape == (m, n)
        np.testing.assert_allclose(op.dense(), A, rtol=1e-12, atol=1e-12)
        x, y = rng.normal(size=n), rng.normal(size=m)
        np.testing.assert_allclose(op.mv(jnp.asarray(x)), A @ x, rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(op.rmv(jnp.asarray(y)), A.T @ y, rtol=1e-12, atol=1e-11)
        w = rng.uniform(0.0, 2.0, m)
        np.testing.assert_allclose(op.gram(jnp.asarray(w)), A.T @ (w[:, None] * A), rtol=1e-11, atol=1e-10)
        e, d = rng.uniform(0.1, 5.0, m), rng.uniform(0.1, 5.0, n)
        Ae = e[:, None] * np.abs(A) * d[None, :]
        rows, cols = op.abs_max(jnp.asarray(e), jnp.asarray(d))
        np.testing.assert_allclose(rows, Ae.max(axis=1), rtol=1e-12)
        np.testing.assert_allclose(cols, Ae.max(axis=0), rtol=1e-12)
        np.testing.assert_allclose(op.scale(jnp.asarray(e), jnp.asarray(d)).dense(), e[:, None] * A * d[None, :],
                                   rtol=1e-12, atol=1e-11)
        # the dense operator obeys the same laws
        D = DenseOperator(jnp.asarray(A))
        np.testing.assert_allclose(D.gram(jnp.asarray(w)), op.gram(jnp.asarray(w)), rtol=1e-11, atol=1e-10)
        for a, b in zip(D.abs_max(jnp.asarray(e), jnp.asarray(d)), (rows, cols)):
            np.testing.assert_allclose(a, b, rtol=1e-12)


def _qp(op, seed):
    """A QP on the operator's rows with a strictly feasible interior point and
    some rows tight (bounds through a random point, half of them active)."""
    rng = np.random.default_rng(seed)
    A = _dense_oracle(op)
    m, n = A.shape
    L = rng.normal(size=(n, n)) / np.sqrt(n)
    P = L @ L.T + 0.1 * np.eye(n)
    q = rng.normal(size=n) * 5.0
    z0 = A @ rng.normal(size=n) * 0.1
    half = rng.uniform(0.05, 1.0, m)
    return P, q, A, z0 - half, z0 + half


def test_admm_on_the_operator_solves_the_dense_qp():
    run = jax.jit(lambda qp: ADMM().run(qp, TIGHT))
    for seed in range(2):
        op = _operator(seed, scaled=False)
        P, q, A, lo, up = _qp(op, seed)
        x_ref, _, status = clarabel_solve(P, q, A, lo, up)
        assert status in ("Solved", "AlmostSolved")
        sol_op = run(QP(jnp.asarray(P), jnp.asarray(q), op, jnp.asarray(lo), jnp.asarray(up)))
        sol_dense = run(QP(*map(jnp.asarray, (P, q, A, lo, up))))
        assert int(sol_op.status) == Status.SOLVED
        assert np.max(np.abs(np.asarray(sol_op.x) - x_ref)) <= 1e-6
        # the same iteration on the same numbers: equal up to rounding
        assert np.max(np.abs(np.asarray(sol_op.x) - np.asarray(sol_dense.x))) <= 1e-8
        assert int(sol_op.iterations) == int(sol_dense.iterations)
        assert 0 < int(np.sum(np.asarray(sol_op.active) != 0)) < A.shape[0]


def test_implicit_gradient_through_the_operator_matches_finite_differences():
    op = _operator(5, scaled=False)
    P, q, _, lo, up = _qp(op, 5)
    P, q, lo, up = map(jnp.asarray, (P, q, lo, up))
    c = jnp.asarray(np.random.default_rng(1).normal(size=q.shape))

    def f(G, H, Vr):
        sol = ADMM().run(QP(P, q, SplineJointOperator.from_rows(op.Pr, Vr, op.Ar, G, H, op.row, op.col), lo, up), TIGHT)
        return c @ sol.x + 0.1 * jnp.sum(sol.z**2)

    check_grads(f, (op.G, op.H, op.Vr), order=1, modes=["rev"], eps=1e-6, atol=1e-4, rtol=1e-4)
