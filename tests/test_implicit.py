"""The implicit-differentiation entry point (jaxcam.solvers.implicit): laws of
its derivatives in both modes, against closed forms and central differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxcam.solvers import implicit


def _newton(F, x0, theta, iters=60):
    """A solver whose iterations JAX must not differentiate: Newton on F(x, theta) = 0."""
    def step(x, _):
        return x - jnp.linalg.solve(jax.jacfwd(F)(x, theta), F(x, theta)), None
    x, _ = jax.lax.scan(step, x0, None, iters)
    return x


def _cubic(x, theta):
    # x_i^3 + a x_i + B x = c: a unique root for a > 0 (the Jacobian 3 x^2 + a + B is positive definite)
    a, c = theta
    B = jnp.array([[0.3, 0.1], [0.1, 0.2]])
    return x**3 + a * x + B @ x - c


def _dense_solve(F):
    """The LinearSolve pair of dF/dx, from its matrix (test problems only)."""
    def make(x, theta, aux):
        J = jax.jacfwd(F)(x, theta)
        return (lambda mv, b: jnp.linalg.solve(J, b)), (lambda mv, b: jnp.linalg.solve(J.T, b))
    return make


def _solve_cubic():
    def solver(init, theta):
        x = jax.lax.stop_gradient(_newton(_cubic, init, theta))
        return x, {"iterations": jnp.int32(60), "residual": jnp.max(jnp.abs(_cubic(x, theta)))}
    return implicit.root(solver, lambda x, th, aux: _cubic(x, th), _dense_solve(_cubic))


def _closed_form_dx(x, a):
    """dx/da and dx/dc from the implicit function theorem, written out: J dx = -dF/dtheta,
    J = diag(3 x^2 + a) + B, dF/da = x, dF/dc = -I."""
    J = np.diag(3 * x**2 + a) + np.array([[0.3, 0.1], [0.1, 0.2]])
    return -np.linalg.solve(J, x), np.linalg.inv(J)


def test_root_derivatives_in_both_modes_are_the_implicit_function_theorem():
    run = _solve_cubic()
    theta = (jnp.asarray(0.7), jnp.array([0.4, -1.1]))
    x, aux = run(jnp.zeros(2), theta)
    np.testing.assert_allclose(_cubic(x, theta), 0.0, atol=1e-14)
    dx_da, dx_dc = _closed_form_dx(np.asarray(x), 0.7)
    f = lambda a, c: run(jnp.zeros(2), (a, c))[0]  # noqa: E731
    for jac in (jax.jacfwd, jax.jacrev):
        np.testing.assert_allclose(jac(f, argnums=0)(*theta), dx_da, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(jac(f, argnums=1)(*theta), dx_dc, rtol=1e-12, atol=1e-14)
    # central differences at two steps, both modes
    for eps in (1e-4, 1e-6):
        check_grads(lambda a, c: jnp.sum(f(a, c) ** 2), theta, order=1, modes=("fwd", "rev"), eps=eps,
                    atol=1e-6, rtol=1e-6)
    # what the solver reports beside the solution carries no derivative, integers included
    g = jax.jacfwd(lambda a: run(jnp.zeros(2), (a, theta[1]))[1]["residual"])(theta[0])
    assert float(g) == 0.0


def test_the_warm_start_carries_no_derivative():
    run = _solve_cubic()
    theta = (jnp.asarray(0.7), jnp.array([0.4, -1.1]))
    g = jax.grad(lambda x0: jnp.sum(run(x0, theta)[0]))(jnp.array([0.2, 0.1]))
    np.testing.assert_array_equal(g, 0.0)


def test_a_root_inside_another_roots_optimality_differentiates_in_both_modes():
    """Nesting: the outer fixed point x = 0.5 cos(y(x, theta)) + theta, y the cubic's root
    at (a = 1 + x^2, c = x): the inner rule is crossed by the outer one's linearisation
    (forward) and by its transpose (reverse)."""
    inner = _solve_cubic()

    def y_of(x):
        return inner(jnp.zeros(2), (1.0 + x[0] ** 2, x))[0]

    def T(x, theta, aux):
        return 0.5 * jnp.cos(y_of(x)) + theta

    def solver(init, theta):
        def step(x, _):
            return T(x, theta, None), None
        x, _ = jax.lax.scan(step, init, None, 200)
        return jax.lax.stop_gradient(x), ()

    run = implicit.fixed_point(solver, T, implicit.richardson(1e-14, 500))
    theta = jnp.array([0.3, -0.2])
    f = lambda th: jnp.sum(jnp.sin(run(jnp.zeros(2), th)[0]))  # noqa: E731
    for eps in (1e-4, 1e-6):
        check_grads(f, (theta,), order=1, modes=("fwd", "rev"), eps=eps, atol=1e-7, rtol=1e-7)
    np.testing.assert_allclose(jax.jacfwd(f)(theta), jax.grad(f)(theta), rtol=1e-11)


def test_vmap_of_grad_is_a_loop_of_grad_and_new_values_do_not_recompile():
    run = _solve_cubic()
    loss = lambda a, c: jnp.sum(run(jnp.zeros(2), (a, c))[0] ** 2)  # noqa: E731
    a = jnp.array([0.5, 0.9, 2.0])
    c = jnp.array([[0.4, -1.1], [1.0, 0.2], [-0.3, 0.0]])
    grad = jax.jit(jax.grad(loss, argnums=(0, 1)))
    batched = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1))))
    ga, gc = batched(a, c)
    for i in range(3):
        one = grad(a[i], c[i])
        np.testing.assert_allclose(ga[i], one[0], rtol=0, atol=1e-14)
        np.testing.assert_allclose(gc[i], one[1], rtol=0, atol=1e-14)
    batched(a + 0.1, c)
    assert batched._cache_size() == 1


@pytest.mark.parametrize("rho", [0.5, 0.95])
def test_richardson_solves_the_fixed_points_linear_system_and_its_transpose(rho):
    """(T - I) v = b with T of spectral radius rho < 1, and (T' - I) v = b."""
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    M = jnp.asarray(Q @ np.diag(rho * np.linspace(-1.0, 1.0, 5)) @ Q.T + 0.02 * np.triu(np.ones((5, 5)), 1))
    assert float(jnp.max(jnp.abs(jnp.linalg.eigvals(M)))) < 1.0
    b = jnp.asarray(rng.normal(size=5))
    solve = implicit.richardson(1e-15, 10_000)
    v = solve(lambda v: M @ v - v, b)
    np.testing.assert_allclose(M @ v - v, b, atol=1e-12)
    vt = solve(lambda v: M.T @ v - v, b)
    np.testing.assert_allclose(M.T @ vt - vt, b, atol=1e-12)


def test_gmres_solves_a_slow_fixed_points_system_in_few_products_and_pytrees():
    """(M - I) v = b where M has eigenvalues at 0.99, 0.98 and the rest within
    0.3 (a fixed point that contracts slowly along two directions): GMRES
    restarted every 20 products solves it to 1e-12 of |b| in at most three
    cycles, where Richardson's Neumann series would need log(1e-12) /
    log(0.99), about 2,750 products; the same for the transpose and for b a pytree (the solve of
    Algorithm 1's (offsets, swing waypoints))."""
    rng = np.random.default_rng(5)
    n = 40
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    eig = np.concatenate([[0.99, 0.98], 0.3 * rng.uniform(-1.0, 1.0, n - 2)])
    M = jnp.asarray(Q @ np.diag(eig) @ Q.T + 0.05 * np.triu(rng.normal(size=(n, n)), 1) * (np.abs(eig) < 0.5))
    b = jnp.asarray(rng.normal(size=n))
    solve = implicit.gmres(1e-12, 20, 3)  # at most 60 products
    for op in (lambda v: M @ v - v, lambda v: M.T @ v - v):
        v = solve(op, b)
        assert np.linalg.norm(op(v) - b) <= 1e-12 * np.linalg.norm(b)
    tree = {"a": b[:10], "w": b[10:].reshape(5, 6)}
    flat = lambda t: jnp.concatenate([t["a"], t["w"].ravel()])  # noqa: E731
    unflat = lambda x: {"a": x[:10], "w": x[10:].reshape(5, 6)}  # noqa: E731
    vt = solve(lambda t: unflat(M @ flat(t) - flat(t)), tree)
    np.testing.assert_allclose(M @ flat(vt) - flat(vt), b, atol=1e-11)
    # the same operator by Richardson: far from solved after as many products
    v60 = implicit.richardson(0.0, 60)(lambda v: M @ v - v, b)
    assert np.linalg.norm(M @ v60 - v60 - b) > 1e-2 * np.linalg.norm(b)


def test_gmres_in_a_fixed_points_implicit_derivative_matches_finite_differences():
    """The fixed point of x = 0.5 cos(y(x)) + theta, differentiated with the
    GMRES solve in both modes, as with Richardson's above."""
    inner = _solve_cubic()

    def T(x, theta, aux):
        return 0.5 * jnp.cos(inner(jnp.zeros(2), (1.0 + x[0] ** 2, x))[0]) + theta

    def solver(init, theta):
        x, _ = jax.lax.scan(lambda x, _: (T(x, theta, None), None), init, None, 200)
        return jax.lax.stop_gradient(x), ()

    run_g = implicit.fixed_point(solver, T, implicit.gmres(1e-13, 4, 5))
    run_r = implicit.fixed_point(solver, T, implicit.richardson(1e-14, 500))
    theta = jnp.array([0.3, -0.2])
    f = lambda run: lambda th: jnp.sum(jnp.sin(run(jnp.zeros(2), th)[0]))  # noqa: E731
    for eps in (1e-4, 1e-6):
        check_grads(f(run_g), (theta,), order=1, modes=("fwd", "rev"), eps=eps, atol=1e-7, rtol=1e-7)
    np.testing.assert_allclose(jax.grad(f(run_g))(theta), jax.grad(f(run_r))(theta), rtol=1e-11)
    np.testing.assert_allclose(jax.jacfwd(f(run_g))(theta), jax.grad(f(run_g))(theta), rtol=1e-11)
