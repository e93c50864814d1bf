"""The batched fixed-point driver: convergence flags, history, vmap, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxcam.solvers.fixed_point import FixedPointIteration


def _contraction(x, theta):
    # x = 0.5 cos(x) + theta: a contraction (|T'| <= 0.5) with a unique fixed point
    x_new = 0.5 * jnp.cos(x) + theta
    return x_new, {"residual": x_new - x}


def _reference_fixed_point(theta):
    x = np.zeros_like(theta)
    for _ in range(200):
        x = 0.5 * np.cos(x) + theta
    return x


@pytest.mark.parametrize("diff", ["none", "unroll", "implicit"])
def test_converges_with_flag_count_and_history(diff):
    fp = FixedPointIteration(_contraction, max_iter=60, diff=diff)
    theta = jnp.array([0.3, -0.2, 1.0])
    res = jax.jit(fp.run)(jnp.zeros(3), theta, 1e-12)
    assert bool(res.converged)
    np.testing.assert_allclose(res.x, _reference_fixed_point(np.asarray(theta)), atol=1e-11)
    n = int(res.iterations)
    assert 5 < n < 60
    hist = np.asarray(res.delta)
    assert np.all(np.isfinite(hist[:n])) and np.all(np.isnan(hist[n:]))
    assert hist[n - 1] <= 1e-12 < hist[n - 2]
    assert np.all(np.diff(hist[:n]) < 0)  # a contraction: the change falls every step


def test_divergent_map_is_not_converged():
    fp = FixedPointIteration(lambda x, th: (x + th, ()), max_iter=7)
    res = fp.run(jnp.zeros(()), jnp.asarray(1.0), 1e-6)
    assert not bool(res.converged)
    assert int(res.iterations) == 7
    assert float(res.x) == 7.0


def test_zero_iterations_is_the_initial_point():
    fp = FixedPointIteration(_contraction, max_iter=0)
    res = fp.run(jnp.asarray(0.25), jnp.asarray(0.3), 1e-6)
    assert float(res.x) == 0.25 and int(res.iterations) == 0


def test_vmap_equals_loop_with_per_element_counts():
    fp = FixedPointIteration(_contraction, max_iter=80)
    thetas = jnp.array([0.0, 0.5, 2.0, -1.0])
    tols = jnp.array([1e-3, 1e-8, 1e-12, 1e-6])
    vm = jax.jit(jax.vmap(fp.run))(jnp.zeros(4), thetas, tols)
    one = jax.jit(fp.run)
    counts = []
    for i in range(4):
        r = one(jnp.zeros(()), thetas[i], tols[i])
        np.testing.assert_array_equal(vm.x[i], r.x)
        assert int(vm.iterations[i]) == int(r.iterations)
        counts.append(int(r.iterations))
    assert len(set(counts)) > 1  # elements really stopped at different counts
    n0 = one._cache_size()
    one(jnp.zeros(()), thetas[1] + 0.2, tols[2] * 3.0)  # new numbers, same types
    assert one._cache_size() == n0


def test_inactive_steps_are_discarded_and_inactive_elements_do_nothing():
    """pass_active: the map is told where its step will be discarded (a finished
    element of a vmapped batch); a map that returns garbage there (NaN) gives
    the same results as the unbatched runs. run(active=False): no iteration,
    x0 back, not converged, beside active elements that run as alone."""
    def fun(x, theta, active):
        return jnp.where(active, 0.5 * jnp.cos(x) + theta, jnp.nan), ()

    fp = FixedPointIteration(fun, max_iter=80, pass_active=True)
    thetas = jnp.array([0.0, 0.5, 2.0, -1.0])
    tols = jnp.array([1e-3, 1e-8, 1e-12, 1e-6])
    active = jnp.array([True, False, True, True])
    x0 = jnp.array([0.0, 0.7, 0.0, 0.0])
    vm = jax.jit(jax.vmap(fp.run))(x0, thetas, tols, active)
    one = jax.jit(fp.run)
    for i in (0, 2, 3):
        r = one(x0[i], thetas[i], tols[i])
        np.testing.assert_array_equal(vm.x[i], r.x)
        assert int(vm.iterations[i]) == int(r.iterations) and bool(vm.converged[i])
    assert len({int(vm.iterations[i]) for i in (0, 2, 3)}) == 3  # the batch ran on past two of them
    assert float(vm.x[1]) == 0.7 and int(vm.iterations[1]) == 0 and not bool(vm.converged[1])
    with pytest.raises(ValueError, match="only with diff='none'"):
        FixedPointIteration(fun, diff="unroll", pass_active=True).run(x0[0], thetas[0], 1e-6, jnp.asarray(True))


def test_budget_caps_each_element_and_is_refused_for_differentiated_runs():
    """run(budget=k): element i stops after at most k_i iterations (the static
    max_iter sizes the history), as a run with max_iter = k_i does; under vmap
    each element keeps its own cap, with no recompile for new budgets."""
    fp = FixedPointIteration(_contraction, max_iter=40)
    x0, theta = jnp.zeros(4), jnp.array([0.3, -0.2, 1.0, 0.5])
    budgets = jnp.array([3, 40, 7, 0])
    run = jax.jit(jax.vmap(lambda x, th, b: fp.run(x, th, 1e-12, budget=b)))
    vm = run(x0, theta, budgets)
    for i, b in enumerate(np.asarray(budgets)):
        alone = FixedPointIteration(_contraction, max_iter=int(b)).run(x0[i], theta[i], 1e-12)
        assert int(vm.iterations[i]) == int(alone.iterations) == min(int(b), int(vm.iterations[1]))
        np.testing.assert_allclose(vm.x[i], alone.x, rtol=0, atol=1e-15)
        assert bool(vm.converged[i]) == bool(alone.converged)
    assert vm.delta.shape == (4, 40)
    run(x0, theta, jnp.array([1, 2, 3, 4]))
    assert run._cache_size() == 1
    with pytest.raises(ValueError, match="budget"):
        FixedPointIteration(_contraction, max_iter=5, diff="unroll").run(x0[0], theta[0], 1e-6, budget=jnp.asarray(2))


@pytest.mark.parametrize("diff", ["unroll", "implicit"])
def test_gradient_of_the_fixed_point(diff):
    fp = FixedPointIteration(_contraction, max_iter=80, diff=diff)

    def f(theta):
        return jnp.sum(fp.run(jnp.zeros(3), theta, 1e-14).x ** 2)

    theta = jnp.array([0.3, -0.2, 1.0])
    check_grads(f, (theta,), order=1, modes=("fwd", "rev"), eps=1e-6)
    # closed form: dx/dtheta = 1 / (1 + 0.5 sin x), in both modes
    x = _reference_fixed_point(np.asarray(theta))
    np.testing.assert_allclose(jax.grad(f)(theta), 2 * x / (1 + 0.5 * np.sin(x)), rtol=1e-9)
    np.testing.assert_allclose(jax.jacfwd(f)(theta), 2 * x / (1 + 0.5 * np.sin(x)), rtol=1e-9)


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="diff"):
        FixedPointIteration(_contraction, diff="backprop")
    with pytest.raises(ValueError, match="max_iter"):
        FixedPointIteration(_contraction, max_iter=-1)


def test_history_records_every_iterate():
    fp = FixedPointIteration(_contraction, max_iter=40, keep_history=True)
    theta = jnp.array([0.3, -0.2])
    res = jax.jit(fp.run)(jnp.zeros(2), theta, 1e-9)
    n = int(res.iterations)
    x = np.zeros(2)
    for k in range(n):
        x = 0.5 * np.cos(x) + np.asarray(theta)
        np.testing.assert_allclose(res.history[k], x, atol=1e-14)
    np.testing.assert_array_equal(res.history[n:], np.broadcast_to(res.x, (40 - n, 2)))  # frozen after the last
