"""Derivatives of converged CAM-aware plans end to end (jaxcam.objectives):
forward and reverse mode against central differences, vmap(grad) against a
loop, the implicit derivative against the unrolled loop, and flagged, finite
derivatives where the plan did not converge or a QP was not solved.

The outputs of the 2-step gait of tests/test_planner.py (0.2 m in 0.7 s,
CAM-aware, tol 1e-10) as functions of theta = (step length, t_ss, CoM
height, a factor on the swing QP's CAM weight Q1): the eCMP offsets, the
swing waypoints, the smooth margins, the RMS CoP error and the dense CAM.
The slow tests compile the plan's derivative programs (about 3 min each):
`pytest -m slow`. The laws of the soft maximum run in the default suite.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxcam import gait, objectives, planner

ST = gait.GaitStructure(n_steps=2, n_ss=12, n_ds=4, n_settle=6)
THETA = np.array([0.2, 0.7, 0.82, 1.0])
NAMES = ("step_length", "t_ss", "com_height", "Q1 factor")
TOL = 1e-7
"""Derivatives against central differences at h = 1e-5 and 1e-6 (STEPS): max
error at most TOL x the largest central difference of the output block (in
any parameter: a derivative near zero, such as the margins' in the QP
weight, 1e-3, is compared at the block's scale, which its central
differences' round-off, 2e-10 at h = 1e-5, allows). Measured on the offsets and swing waypoints: at most 1.1e-8 (h =
1e-5, CoM height); central differences at h = 1e-4 carry a truncation error
of 1e-6 of the offsets' derivative in the CoM height (it falls as h^2: 1e-4
at h = 1e-3), so the steps are smaller."""
STEPS = (1e-5, 1e-6)


# --- the soft maximum's laws (fast) ------------------------------------------------


@pytest.mark.parametrize("T", [1e-3, 0.1, 1.0])
def test_soft_max_bounds_the_max_from_above_by_at_most_T_log_n(T):
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = jnp.asarray(rng.normal(size=rng.integers(1, 50)))
        sm, hard = float(objectives.soft_max(x, T)), float(jnp.max(x))
        assert hard <= sm <= hard + T * np.log(x.size) + 1e-12
        assert float(objectives.soft_min(x, T)) <= float(jnp.min(x)) + 1e-15


def test_soft_max_of_equal_entries_is_the_gap_T_log_n_and_its_gradient_the_mean():
    x = jnp.full(8, 0.3)
    np.testing.assert_allclose(objectives.soft_max(x, 0.01), 0.3 + 0.01 * np.log(8), rtol=1e-14)
    np.testing.assert_allclose(jax.grad(objectives.soft_max)(x, 0.01), np.full(8, 1 / 8), rtol=1e-14)


def test_masked_entries_take_no_part_in_value_or_derivative():
    x = jnp.array([0.1, jnp.inf, 0.4, jnp.nan, -0.2])
    w = jnp.array([True, False, True, False, True])
    v, g = jax.value_and_grad(objectives.soft_max)(x, 0.05, w)
    np.testing.assert_allclose(v, objectives.soft_max(x[w], 0.05), rtol=1e-14)
    assert np.all(np.isfinite(np.asarray(g))) and float(g[1]) == 0.0 and float(g[3]) == 0.0
    np.testing.assert_allclose(float(jnp.sum(g)), 1.0, rtol=1e-14)  # a weighted mean's derivative
    assert float(objectives.soft_max(x, 0.05, jnp.zeros(5, bool))) == -np.inf


def test_soft_max_derivatives_are_its_finite_differences():
    x = jnp.asarray(np.random.default_rng(2).normal(size=12))
    check_grads(lambda x: objectives.soft_max(x, 0.3), (x,), order=2, modes=("fwd", "rev"))
    check_grads(lambda x: objectives.soft_min(x, 0.3), (x,), order=2, modes=("fwd", "rev"))


# --- the converged plan's derivatives (slow) ---------------------------------------


def _outputs(model, theta, s, diff="implicit"):
    """The plan's outputs (objectives.plan_outputs, or with diff "none" the
    loop differentiated through its iterations) as one flat vector with its
    blocks' slices, and the derivative flag."""
    p = gait.make_params(ST, step_length=0.2, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)
    p = dataclasses.replace(p, step_length=jnp.full((ST.n_steps,), theta[0]), t_ss=theta[1], com_height=theta[2])
    w = s.weights
    s = s._replace(weights=w._replace(Q1=theta[3] * jnp.asarray(w.Q1)))
    if diff == "implicit":
        o = objectives.plan_outputs(model, p, ST, settings=s, max_iter=30, per_interval=4)
        blocks = [o.delta_e_xy, o.W, jnp.stack(list(o.margins)), o.cop_error_rms, o.cam]
        flag = o.derivative_ok
    else:
        cp = planner.plan_cam(model, p, ST, method="cam", settings=s, max_iter=30, diff="none")
        blocks, flag = [cp.delta_e_xy, cp.W], cp.converged
    return jnp.concatenate([jnp.ravel(b) for b in blocks]), flag


def _slices(model):
    n_w, n_sw = ST.n_waypoints, 5
    sizes = {"offsets": 2 * n_w, "W": ST.n_steps * 3 * n_sw * 6, "margins": 5, "cop_error_rms": 1}
    out, i = {}, 0
    for k, n in sizes.items():
        out[k] = slice(i, i + n)
        i += n
    out["cam"] = slice(i, None)
    return out


@pytest.fixture(scope="module")
def case(talos):
    """The programs of this file, each compiled once: the plan's outputs, their
    forward Jacobian (vmapped over a batch), the reverse-mode gradient of a
    random contraction (vmapped and single), the unrolled forward Jacobian,
    and central differences at both STEPS."""
    model = planner.planner_model(talos)
    s = planner.PlannerSettings(tol=1e-10)
    f = lambda th, s: _outputs(model, th, s)[0]  # noqa: E731
    y0 = jax.eval_shape(f, jnp.asarray(THETA), s)
    c = jnp.asarray(np.random.default_rng(0).normal(size=y0.shape))
    loss = lambda th, s: jnp.dot(c, f(th, s))  # noqa: E731
    # a batch: the converged gait, one that does not converge (tol 1e-300 within
    # 30 iterations), one whose swing QPs have no solution (joint velocity bounds of
    # a thousandth of the robot's: the swing cannot move its foot; the polish finds
    # the exact solution of any feasible swing QP, whatever ADMM's tolerances)
    nonconv = s._replace(tol=1e-300)
    unsolved = s._replace(qd_scale=1e-3)
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]), s, nonconv, unsolved)
    thetas = jnp.tile(jnp.asarray(THETA), (3, 1))
    J, flags = jax.jit(jax.vmap(jax.jacfwd(lambda th, s: _outputs(model, th, s), has_aux=True)))(thetas, batch)
    G = jax.jit(jax.vmap(jax.grad(loss)))(thetas, batch)
    g_one = jax.jit(jax.grad(loss))
    G_loop = jnp.stack([g_one(thetas[i], jax.tree_util.tree_map(lambda a: a[i], batch)) for i in range(3)])
    J_unrolled = jax.jit(jax.jacfwd(lambda th: _outputs(model, th, s, "none")[0]))(jnp.asarray(THETA))
    fd_plans = jax.jit(jax.vmap(lambda th: _outputs(model, th, s)))
    fd = {}
    for h in STEPS:
        steps = jnp.concatenate([h * jnp.eye(4), -h * jnp.eye(4)])
        y, ok = fd_plans(jnp.asarray(THETA) + steps)
        assert bool(jnp.all(ok))
        fd[h] = ((y[:4] - y[4:]) / (2 * h)).T  # (outputs, 4)
    return dict(model=model, c=c, flags=flags, J=J, G=G, G_loop=G_loop, J_unrolled=J_unrolled, fd=fd)


@pytest.mark.slow
def test_forward_derivatives_of_the_converged_plan_are_its_central_differences(case):
    """Offsets, swing waypoints, smooth margins, CoP error and CAM in step length,
    t_ss, CoM height and the QP's CAM weight, at both STEPS, to TOL."""
    assert bool(case["flags"][0])
    J = case["J"][0]
    for h, fd in case["fd"].items():
        for block, sl in _slices(case["model"]).items():
            scale = float(jnp.max(jnp.abs(fd[sl])))
            for i, name in enumerate(NAMES):
                err = float(jnp.max(jnp.abs(J[sl, i] - fd[sl, i])))
                assert err <= TOL * scale + 1e-12, f"d {block} / d {name} at h = {h}: {err:.2e} of {scale:.2e}"


@pytest.mark.slow
def test_reverse_mode_is_the_forward_jacobian_transposed(case):
    np.testing.assert_allclose(case["G"][0], case["c"] @ case["J"][0], rtol=1e-9, atol=1e-12)
    fd = case["fd"][STEPS[0]]
    np.testing.assert_allclose(case["G"][0], case["c"] @ fd, rtol=1e-6)


@pytest.mark.slow
def test_vmap_of_grad_is_a_loop_of_grad(case):
    """On the gait whose derivative is the plan's (the others: below). The
    gait stopped short of its tolerance differs by 1e-5 between the two: its
    last map's QPs start from another warm start, and a weakly active row
    of theirs is taken into the active set or not."""
    np.testing.assert_allclose(case["G"][0], case["G_loop"][0], rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_implicit_derivative_is_the_unrolled_loop_of_a_converged_gait(case):
    """plan_cam(diff="none") differentiated through its iterations (forward mode
    through the while loop, 11 iterations to tol 1e-10) against the implicit
    function theorem at the fixed point: offsets and swing waypoints."""
    sl = _slices(case["model"])
    n = sl["W"].stop
    J, Ju = case["J"][0][:n], case["J_unrolled"]
    np.testing.assert_allclose(J, Ju, rtol=0, atol=1e-7 * float(jnp.max(jnp.abs(Ju))))


@pytest.mark.slow
def test_a_plan_that_did_not_converge_or_solve_gives_a_flagged_finite_derivative(case):
    """The batch's second gait stops at 30 iterations short of its tolerance and
    the third's swing QPs get no iterations: both are flagged (derivative_ok
    False) and have finite Jacobians and gradients, and the converged gait
    beside them has its own (the loop's, above)."""
    np.testing.assert_array_equal(np.asarray(case["flags"]), [True, False, False])
    for k in ("J", "G"):
        assert np.all(np.isfinite(np.asarray(case[k]))), k


@pytest.mark.slow
def test_reverse_mode_of_the_baseline_plan_needs_no_loop(talos):
    """The baseline (iteration 0, no fixed point) in reverse mode: plan_outputs'
    loop of no iteration is not differentiated, the plan is its start. The
    gradient of the smallest smooth margin in the step length and the CoM
    height is its forward-mode derivative and its central differences."""
    model = planner.planner_model(talos)

    def m(th):
        p = gait.make_params(ST, step_length=0.2, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)
        p = dataclasses.replace(p, step_length=jnp.full((ST.n_steps,), th[0]), com_height=th[1])
        return objectives.plan_outputs(model, p, ST, method="baseline", per_interval=4).margins.min()

    th = jnp.array([0.2, 0.82])
    g = jax.jit(jax.grad(m))(th)
    np.testing.assert_allclose(g, jax.jit(jax.jacfwd(m))(th), rtol=1e-10)
    h = 1e-5
    fd = jax.jit(jax.vmap(m))(th + jnp.concatenate([h * jnp.eye(2), -h * jnp.eye(2)]))
    np.testing.assert_allclose(g, (fd[:2] - fd[2:]) / (2 * h), rtol=1e-6)
