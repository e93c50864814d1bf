"""The box-constrained augmented Lagrangian (jaxcam.solvers.box) on problems
with known optima: a bound-active Rosenbrock, a disc, an infeasible set."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcam.solvers.box import AugmentedLagrangian, BoxSettings, BoxStatus


def _disc(x, theta):
    """Maximise a' x on the disc |x| <= r (theta = (a, r)): x* = r a / |a|."""
    a, r = theta
    return -jnp.dot(a, x), jnp.array([r * r - jnp.dot(x, x)])


def _rosenbrock(x, theta):
    """Rosenbrock's valley, no constraint: on [-2, 0.5] x [-2, 2] the optimum is
    on the bound x0 = 0.5 at x1 = 0.25 (the unconstrained one, (1, 1), is outside)."""
    return (1.0 - x[0]) ** 2 + 100.0 * (x[1] - x[0] ** 2) ** 2, jnp.zeros(0)


def test_bound_active_rosenbrock_is_solved_to_tolerance():
    r = jax.jit(AugmentedLagrangian(_rosenbrock).run)(jnp.array([-1.2, 1.0]), jnp.array([-2.0, -2.0]),
                                                      jnp.array([0.5, 2.0]))
    assert int(r.status) == BoxStatus.SOLVED
    # stationarity: d/dx1 = 200 (x1 - x0^2) = 0 at the bound x0 = 0.5; d/dx0 < 0 pushes onto it
    np.testing.assert_allclose(r.x, [0.5, 0.25], atol=1e-6)
    assert int(r.evaluations) < 100


def test_a_nonlinear_constraint_is_met_with_its_multiplier():
    """The disc: x* = r a / |a| and the KKT multiplier of r^2 - |x|^2 >= 0 is |a| / (2 r)."""
    a, rad = jnp.array([1.0, 2.0]), 0.5
    r = jax.jit(AugmentedLagrangian(_disc).run)(jnp.array([0.1, -0.1]), -jnp.ones(2), jnp.ones(2), (a, rad))
    assert int(r.status) == BoxStatus.SOLVED
    np.testing.assert_allclose(r.x, rad * a / jnp.linalg.norm(a), atol=1e-6)
    np.testing.assert_allclose(r.multipliers, [float(jnp.linalg.norm(a)) / (2 * rad)], rtol=1e-4)
    assert float(r.violation) <= 1e-6 and bool(r.start_feasible)


def test_an_infeasible_start_is_reported_and_left():
    """A start outside the disc is reported (start_feasible False) and the run
    still ends at the optimum."""
    a = jnp.array([1.0, 0.0])
    r = AugmentedLagrangian(_disc).run(jnp.array([-0.9, 0.9]), -jnp.ones(2), jnp.ones(2), (a, 0.3))
    assert not bool(r.start_feasible)
    assert int(r.status) == BoxStatus.SOLVED
    np.testing.assert_allclose(r.x, [0.3, 0.0], atol=1e-6)


def test_a_run_cut_short_keeps_its_best_feasible_point():
    """The disc from inside, stopped after a few evaluations: the last point may
    violate the constraint (the augmented Lagrangian allows it on the way);
    x_feasible meets it, is the least f of the feasible points the run
    evaluated, and the full run's optimum is at least as good. (The full run
    ends within constraint_tol outside the disc: the augmented Lagrangian
    closes in on a constraint from the side that violates it.)"""
    a, rad = jnp.array([1.0, 2.0]), 0.5
    run = jax.jit(AugmentedLagrangian(_disc).run)
    full = run(jnp.array([0.1, -0.1]), -jnp.ones(2), jnp.ones(2), (a, rad))
    for k in (2, 4, 6, 8):
        r = run(jnp.array([0.1, -0.1]), -jnp.ones(2), jnp.ones(2), (a, rad), BoxSettings(max_evals=k))
        assert bool(r.feasible_found) and int(r.evaluations) == k
        f, c = _disc(r.x_feasible, (a, rad))
        assert float(c[0]) >= 0.0 and float(f) == float(r.f_feasible)
        assert float(r.f_feasible) >= float(full.f) - 1e-9
        assert float(r.f_feasible) <= float(_disc(jnp.array([0.1, -0.1]), (a, rad))[0])  # the start is feasible
    assert 0.0 < float(full.violation) <= 1e-6


def test_an_empty_feasible_set_is_infeasible_not_a_crash():
    def fun(x, theta):
        return jnp.sum(x**2), jnp.array([-1.0 - jnp.sum(x**2)])  # c >= 0 nowhere

    r = AugmentedLagrangian(fun).run(jnp.array([0.3]), -jnp.ones(1), jnp.ones(1))
    assert int(r.status) == BoxStatus.INFEASIBLE
    assert np.all(np.isfinite(np.asarray(r.x)))
    assert not bool(r.feasible_found) and float(r.f_feasible) == np.inf


def test_a_start_where_the_functions_are_not_finite_is_a_numerical_error():
    def fun(x, theta):
        return jnp.log(x[0]), jnp.zeros(0)  # -inf at 0

    r = AugmentedLagrangian(fun).run(jnp.array([0.0]), jnp.zeros(1), jnp.ones(1))
    assert int(r.status) == BoxStatus.NUMERICAL_ERROR and int(r.evaluations) == 1


def test_trial_points_that_are_not_finite_are_backtracked():
    """f = (x - 0.9)^2 - 0.01 log(1 - x) is NaN beyond x = 1, inside the box
    [0, 2]: the first full step lands there and the search backs off. The
    optimum is the root of 2 x^2 - 3.8 x + 1.79 = 0 below 1."""
    def fun(x, theta):
        return (x[0] - 0.9) ** 2 - 0.01 * jnp.log(1.0 - x[0]), jnp.zeros(0)

    r = AugmentedLagrangian(fun).run(jnp.array([0.0]), jnp.zeros(1), jnp.full(1, 2.0))
    assert int(r.status) == BoxStatus.SOLVED
    np.testing.assert_allclose(r.x, [(3.8 - np.sqrt(3.8**2 - 8 * 1.79)) / 4], atol=1e-7)


def test_a_search_bounded_by_a_region_of_no_values_stalls_at_its_edge():
    """f = -x, finite only for x <= 0.3 (beyond, the 'plan' does not exist): the
    search closes in on x = 0.3 and stops there, STALLED, within step_tol of
    the box."""
    def fun(x, theta):
        return jnp.where(x[0] <= 0.3, -x[0], jnp.nan), jnp.zeros(0)

    s = BoxSettings(step_tol=1e-6)
    r = AugmentedLagrangian(fun).run(jnp.array([0.0]), jnp.zeros(1), jnp.ones(1), None, s)
    assert int(r.status) == BoxStatus.STALLED
    assert 0.3 - 1e-5 <= float(r.x[0]) <= 0.3
    assert int(r.evaluations) < 60


def _kinked_disc(x, theta):
    """The disc of _disc with a kink in its constraint just outside it: beyond
    |x|^2 = r^2 + delta the constraint falls four times as fast (as a smooth
    margin does where the swing QP's limit becomes active). The optimum and
    its multiplier are the disc's; the kink is where the augmented
    Lagrangian's first inner minimum lies (for delta < |a| / (2 r rho))."""
    a, rad, delta = theta
    q = jnp.dot(x, x)
    return -jnp.dot(a, x), jnp.array([rad * rad - q - 3.0 * jnp.maximum(0.0, q - rad * rad - delta)])


@pytest.mark.parametrize("delta", [0.01, 0.05, 0.1])
@pytest.mark.parametrize("x0", [[0.1, -0.1], [0.0, 0.5], [-0.5, -0.5]])
def test_a_kink_beside_the_constraint_does_not_hold_the_search(delta, x0):
    """A search that collapses at a kink (no decrease along its direction down
    to step_tol) takes the outer step there instead of creeping until
    max_evals: session 25's solver spent all 200 evaluations at the kink from
    7 of these 9 starts, never updating the multipliers that move the inner
    minimum off it."""
    a, rad = jnp.array([1.0, 2.0]), 0.5
    r = jax.jit(AugmentedLagrangian(_kinked_disc).run)(jnp.array(x0), -jnp.ones(2), jnp.ones(2), (a, rad, delta),
                                                       BoxSettings(max_evals=200))
    assert int(r.status) == BoxStatus.SOLVED
    np.testing.assert_allclose(r.x, rad * a / jnp.linalg.norm(a), atol=2e-6)
    np.testing.assert_allclose(r.multipliers, [float(jnp.linalg.norm(a)) / (2 * rad)], rtol=1e-3)
    assert int(r.evaluations) < 150


def _kinked_corner(x, theta):
    """Maximise 2 x0 + x1 on the unit disc less k max(0, x0 - x1): the optimum
    (1, 1) / sqrt(2) is a corner of the feasible set, where the constraint's
    gradient jumps (no smooth KKT point: SOLVED cannot be certified there)."""
    return -(2.0 * x[0] + x[1]), jnp.array([1.0 - jnp.dot(x, x) - theta * jnp.maximum(0.0, x[0] - x[1])])


@pytest.mark.parametrize("k", [5.0, 50.0])
@pytest.mark.parametrize("x0", [[0.1, -0.1], [0.0, 0.5], [-0.5, -0.5]])
def test_a_kinked_optimum_is_reached_by_the_best_feasible_point(k, x0):
    """At a corner the quasi-Newton direction of one side leads across the kink;
    the two-gradient direction leads along it. The best feasible point comes
    within 1e-5 of the corner (session 25's solver crept at the kink outside
    the disc, |x|^2 = 1.10, until max_evals from all 6 starts, its best
    feasible point 0.5 or more from the corner)."""
    r = jax.jit(AugmentedLagrangian(_kinked_corner).run)(jnp.array(x0), -jnp.ones(2), jnp.ones(2), k,
                                                         BoxSettings(max_evals=200))
    assert int(r.status) in (BoxStatus.STALLED, BoxStatus.MAX_ITER)
    assert bool(r.feasible_found)
    np.testing.assert_allclose(r.x_feasible, [2**-0.5, 2**-0.5], atol=1e-5)
    assert float(r.f_feasible) <= -3.0 * 2**-0.5 + 2e-5


def test_vmapped_run_is_the_loop_and_settings_do_not_recompile():
    solver = AugmentedLagrangian(_disc)
    traces = []

    def run(x0, a, s):
        traces.append(1)
        return solver.run(x0, -jnp.ones(2), jnp.ones(2), (a, 0.5), s)

    rng = np.random.default_rng(0)
    X0, A = jnp.asarray(rng.uniform(-0.5, 0.5, (4, 2))), jnp.asarray(rng.normal(size=(4, 2)))
    s = BoxSettings()
    batched = jax.jit(jax.vmap(run, in_axes=(0, 0, None)))(X0, A, s)
    one = jax.jit(run)
    for i in range(4):
        ri = one(X0[i], A[i], s)
        for a, b in zip(batched, ri):
            np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-12)
    n = len(traces)
    one(X0[0], A[0], s._replace(tol=1e-8, rho=3.0, max_evals=50))
    assert len(traces) == n


def test_bad_boxes_are_refused_with_the_entry():
    solver = AugmentedLagrangian(_disc)
    with pytest.raises(ValueError, match=r"bounds\[1\]"):
        solver.run(jnp.zeros(2), jnp.array([-1.0, 1.0]), jnp.array([1.0, 1.0]), (jnp.ones(2), 1.0))
    with pytest.raises(ValueError, match=r"bounds\[0\]"):
        solver.run(jnp.zeros(2), jnp.array([-jnp.inf, 0.0]), jnp.array([1.0, 1.0]), (jnp.ones(2), 1.0))
    with pytest.raises(ValueError, match="three"):
        solver.run(jnp.zeros(3), jnp.zeros(2), jnp.ones(2), (jnp.ones(2), 1.0))
