"""ADMM QP solver against Clarabel (exact, test-only) and planted optima."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxcam.solvers import ADMM, QP, ADMMSettings, Status
from jaxcam.solvers.admm import active_set_optimality, kkt_residuals
from jaxcam.solvers.random_qp import dual_infeasible_qp, planted_qp, primal_infeasible_qp
from oracles.qp import clarabel_solve, kkt_derivative

TIGHT = ADMMSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=60000)
_run = jax.jit(lambda qp, s, init=None: ADMM().run(qp, s, init))


def _jnp(qp):
    return QP(*map(jnp.asarray, qp))


def _problem(kind, m, seed):
    rng = np.random.default_rng(seed)
    if kind == "well":
        return planted_qp(rng, n=54, m=m, n_active=40, n_weak=8, n_eq=6, cond=2.0)
    return planted_qp(rng, n=54, m=m, n_active=80, n_weak=20, n_eq=6, cond=6.0, row_decades=4.0)


@pytest.mark.parametrize("kind", ["well", "bad"])
@pytest.mark.parametrize("m", [300, 1200])
def test_matches_exact_solver(kind, m):
    for seed in range(2):
        qp, x_planted, _ = _problem(kind, m, seed)
        x_ref, _, status = clarabel_solve(*qp)
        # at 1e-14 Clarabel sometimes says AlmostSolved: check the reference itself
        assert status in ("Solved", "AlmostSolved")
        assert np.max(np.abs(x_ref - x_planted)) <= 1e-6
        sol = _run(_jnp(qp), TIGHT)
        assert int(sol.status) == Status.SOLVED
        x = np.asarray(sol.x)
        assert np.max(np.abs(x - x_ref)) <= 1e-6
        assert np.max(np.abs(x - x_planted)) <= 1e-6
        kkt = kkt_residuals(_jnp(qp), sol.x, sol.y)
        scale = 1.0 + np.max(np.abs(qp.q))
        assert float(kkt["stationarity"]) <= 1e-8 * scale
        assert float(kkt["primal"]) <= 1e-8 * (1.0 + np.max(np.abs(qp.A @ x)))
        # the same optimality function implicit differentiation uses is zero here
        fx, fy = active_set_optimality(sol.x, sol.y, _jnp(qp), sol.active)
        assert float(jnp.max(jnp.abs(fx))) <= 1e-8 * scale
        assert float(jnp.max(jnp.abs(fy))) <= 1e-8 * (1.0 + np.max(np.abs(qp.A @ x)))


def test_loose_tolerance_is_measured_not_assumed():
    """At eps 1e-3 the flag says solved; the error against the optimum is what it is
    (bounded by residual / smallest curvature), and tighter eps shrinks it."""
    qp, x_star, _ = _problem("well", 600, 5)
    errs = []
    for eps in (1e-3, 1e-5, 1e-7):
        sol = _run(_jnp(qp), ADMMSettings(eps_abs=eps, eps_rel=eps, max_iter=60000))
        assert int(sol.status) == Status.SOLVED
        errs.append(np.max(np.abs(np.asarray(sol.x) - x_star)))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-4


_run_polished = jax.jit(lambda qp, s, init=None: ADMM(polish=True).run(qp, s, init))


@pytest.mark.parametrize("kind", ["well", "bad"])
def test_polishing_reaches_the_exact_solution_from_a_loose_tolerance(kind):
    """At eps 1e-3 ADMM's iterate is millimetres off Clarabel's solution; polished
    (the active set it sits on solved exactly and mended), it is
    Clarabel's to 1e-6 and a KKT point to 1e-8, with the same status and count.
    So is a feasible problem stopped at max_iter; an infeasible one is left as
    ADMM had it."""
    loose = ADMMSettings(eps_abs=1e-3, eps_rel=1e-3, max_iter=60000)
    for seed in range(2):
        qp, _, _ = _problem(kind, 600, 10 + seed)
        x_ref, _, _ = clarabel_solve(*qp)
        raw, pol = _run(_jnp(qp), loose), _run_polished(_jnp(qp), loose)
        assert int(pol.status) == int(raw.status) == Status.SOLVED and int(pol.iterations) == int(raw.iterations)
        assert np.max(np.abs(np.asarray(raw.x) - x_ref)) > 1e-4
        assert np.max(np.abs(np.asarray(pol.x) - x_ref)) <= 1e-6
        kkt = kkt_residuals(_jnp(qp), pol.x, pol.y)
        scale = 1.0 + np.max(np.abs(qp.q))
        assert float(kkt["stationarity"]) <= 1e-8 * scale
        assert float(kkt["primal"]) <= 1e-8 * (1.0 + np.max(np.abs(qp.A @ x_ref)))
        assert float(kkt["complementarity"]) <= 1e-8 * scale * (1.0 + np.max(np.abs(qp.A @ x_ref)))
    # stopped at max_iter far from its tolerance, a feasible problem is still
    # polished to its exact solution (SOLVED); an infeasible one has no KKT point
    # and is left as ADMM had it
    qp, _, _ = _problem("bad", 300, 1)
    x_ref, _, _ = clarabel_solve(*qp)
    capped = ADMMSettings(eps_abs=1e-12, eps_rel=1e-12, max_iter=50)
    a, b = _run(_jnp(qp), capped), _run_polished(_jnp(qp), capped)
    assert int(a.status) == Status.MAX_ITER and int(b.status) == Status.SOLVED and bool(b.polished)
    assert int(b.iterations) == 50 and np.max(np.abs(np.asarray(b.x) - x_ref)) <= 1e-6
    bad = _jnp(primal_infeasible_qp(np.random.default_rng(7)))
    a, b = _run(bad, capped), _run_polished(bad, capped)
    assert int(b.status) == int(a.status) and not bool(b.polished)
    assert np.array_equal(np.asarray(a.x), np.asarray(b.x))
    # max_iter 0 asks for no work: not polished either (the planner's QPs of an unreachable motion)
    none = _run_polished(_jnp(qp), capped._replace(max_iter=0))
    assert int(none.status) == Status.MAX_ITER and not bool(none.polished)


@pytest.mark.parametrize("kind", ["well", "bad"])
def test_polished_solution_does_not_depend_on_the_warm_start(kind):
    """A strictly convex QP has one solution; polished, ADMM returns it from any
    start. Warm started from a neighbouring problem's solution and from random
    iterates, ADMM stops at a tolerance 1e-5 in different places (the
    unpolished iterates differ), the polished ones agree with the cold one to
    1e-12 and with Clarabel to 1e-6 ("bad": more active rows than variables,
    some weakly active, the degenerate case)."""
    s = ADMMSettings(eps_abs=1e-5, eps_rel=1e-5, max_iter=60000)
    qp, _, _ = _problem(kind, 600, 20)
    x_ref, _, _ = clarabel_solve(*qp)
    cold = _run_polished(_jnp(qp), s)
    rng = np.random.default_rng(3)
    near = _run(_jnp(qp._replace(q=qp.q + 1e-2 * rng.standard_normal(qp.q.shape))), s)
    noise = near._replace(x=jnp.asarray(rng.standard_normal(qp.q.shape)), z=jnp.asarray(rng.standard_normal(qp.l.shape)),
                          y=jnp.asarray(rng.standard_normal(qp.l.shape)))
    raw = []
    for init in (near, noise):
        raw.append(np.asarray(_run(_jnp(qp), s, init).x))
        pol = _run_polished(_jnp(qp), s, init)
        assert int(pol.status) == Status.SOLVED and bool(pol.polished)
        assert np.max(np.abs(np.asarray(pol.x) - np.asarray(cold.x))) <= 1e-12
    assert bool(cold.polished) and np.max(np.abs(np.asarray(cold.x) - x_ref)) <= 1e-6
    assert np.max(np.abs(raw[0] - raw[1])) > 1e-6  # the iterates alone remember where they started


def test_infeasibility_certificates():
    rng = np.random.default_rng(7)
    s = ADMMSettings(max_iter=60000)
    assert int(_run(_jnp(primal_infeasible_qp(rng)), s).status) == Status.PRIMAL_INFEASIBLE
    assert int(_run(_jnp(dual_infeasible_qp(rng)), s).status) == Status.DUAL_INFEASIBLE
    # a feasible problem is not flagged
    qp, _, _ = _problem("well", 300, 3)
    assert int(_run(_jnp(qp), s).status) == Status.SOLVED


def test_max_iter_status():
    qp, _, _ = _problem("bad", 300, 1)
    sol = _run(_jnp(qp), ADMMSettings(eps_abs=1e-12, eps_rel=1e-12, max_iter=50))
    assert int(sol.status) == Status.MAX_ITER
    assert int(sol.iterations) == 50


def test_warm_start_cuts_iterations():
    qp, _, _ = _problem("bad", 600, 2)
    s = ADMMSettings(eps_abs=1e-6, eps_rel=1e-6, max_iter=60000)
    sol = _run(_jnp(qp), s)
    nearby = _jnp(qp._replace(q=qp.q * (1.0 + 1e-3)))
    cold = _run(nearby, s)
    warm = _run(nearby, s, sol)
    assert int(cold.status) == int(warm.status) == Status.SOLVED
    assert int(warm.iterations) < 0.5 * int(cold.iterations)
    np.testing.assert_allclose(warm.x, cold.x, atol=1e-4)


def _small_problem(seed=3):
    rng = np.random.default_rng(seed)
    qp, _, _ = planted_qp(rng, n=10, m=30, n_active=6, n_weak=0, n_eq=2, cond=1.0)
    d = QP(*(rng.normal(size=np.shape(f)) for f in qp))
    eq = qp.l == qp.u
    d = d._replace(
        P=0.5 * (d.P + d.P.T),
        l=np.where(np.isfinite(qp.l), d.l, 0.0),
        u=np.where(eq, d.l, np.where(np.isfinite(qp.u), d.u, 0.0)),
    )
    return qp, d, rng.normal(size=10)


def _along(qp, d, t):
    return QP(*(jnp.asarray(f) + t * jnp.asarray(df) for f, df in zip(qp, d)))


@pytest.mark.parametrize("diff", ["implicit", "unroll"])
def test_gradients_against_finite_differences_and_kkt(diff):
    qp, d, w = _small_problem()
    solver = ADMM(diff=diff, unroll_iters=3000)
    s = ADMMSettings(eps_abs=1e-12, eps_rel=1e-12, max_iter=100000)

    @jax.jit  # one compile per mode
    def loss_t(t):
        x = solver.run(_along(qp, d, t), s).x
        return jnp.dot(w, x) + 0.1 * jnp.sum(x**2)

    check_grads(loss_t, (0.0,), order=1, modes=("fwd", "rev"), eps=1e-5, atol=1e-6, rtol=1e-6)
    # against the derivative of the exact (Clarabel) solution, in both modes
    x, y, _ = clarabel_solve(*qp)
    dx, _ = kkt_derivative(*qp, x, y, *d)
    ref = float(np.dot(w + 0.2 * x, dx))
    for ours in (float(jax.grad(loss_t)(0.0)), float(jax.jvp(loss_t, (0.0,), (1.0,))[1])):
        assert abs(ours - ref) <= 1e-6 * (1.0 + abs(ref))


def test_implicit_gradient_of_every_field_is_finite_with_infinite_bounds():
    qp, _, w = _small_problem(4)
    g = jax.grad(lambda p: jnp.dot(w, ADMM().run(p, TIGHT).x))(_jnp(qp))
    for name, leaf in zip(QP._fields, g):
        assert np.all(np.isfinite(leaf)), name


def test_vmap_equals_loop_and_settings_do_not_recompile():
    rng = np.random.default_rng(11)
    probs = [planted_qp(rng, n=20, m=80, n_active=15, n_weak=3, n_eq=2)[0] for _ in range(4)]
    batch = QP(*(jnp.stack([getattr(p, f) for p in probs]) for f in QP._fields))
    s = ADMMSettings(eps_abs=1e-8, eps_rel=1e-8)
    solve = jax.jit(ADMM().run)
    vm = jax.jit(jax.vmap(ADMM().run, in_axes=(0, None)))(batch, s)
    for i, p in enumerate(probs):
        one = solve(_jnp(p), s)
        np.testing.assert_allclose(vm.x[i], one.x, rtol=0, atol=1e-12)
        assert int(vm.iterations[i]) == int(one.iterations)
        assert int(vm.status[i]) == int(one.status)
    n0 = solve._cache_size()
    solve(_jnp(probs[0]), ADMMSettings(eps_abs=1e-4, eps_rel=1e-4, rho=0.3, alpha=1.4, max_iter=77))
    assert solve._cache_size() == n0


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="diff"):
        ADMM(diff="adjoint")
    with pytest.raises(ValueError, match="check_every"):
        ADMM(check_every=0)
    with pytest.raises(ValueError, match="polish_passes"):
        ADMM(polish=True, polish_passes=-1)
