"""3D-DCM closed form against numerical ODE integration, eq. (7), gradients, batching."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxcam import dcm as D
from jaxcam import gait as G

ST = G.GaitStructure(n_steps=4, n_ss=20, n_ds=4, n_settle=10)


def _params(**kw):
    base = dict(step_length=0.2, t_ss=0.7, t_ds=0.2, t_settle=0.8, com_height=0.82, heel_toe=0.03,
                step_height=[0.0, 0.05, 0.05, -0.03], turn=[0.0, 0.1, 0.1, 0.0], lateral_offset=0.01)
    base.update(kw)
    return G.make_params(ST, **base)


def _vrp(plan, t):
    t_w, V = np.asarray(plan.t), np.asarray(plan.V)
    return np.stack([np.interp(t, t_w, V[:, k]) for k in range(3)], axis=-1)


def test_closed_form_matches_rk4_integration():
    """DCM integrated backward from its terminal condition (stable direction),
    the CoM forward from x_0 with (4), RK4 at 0.1 ms: error <= 1e-7 m."""
    p = _params()
    plan = D.plan_dcm(p, ST)
    b = float(plan.b)
    h = 1e-4
    t_end = float(plan.t[-1])
    n = int(round(t_end / h))
    assert abs(n * h - t_end) < 1e-9  # waypoint times lie on the grid
    # VRP on a quarter-step grid: the stages of a backward RK4 at h / 2
    fine = np.linspace(0.0, t_end, 4 * n + 1)
    V = _vrp(plan, fine)
    grid = fine[::2]  # half steps: what the forward CoM RK4 at h needs of xi
    f = lambda x, v: (x - v) / b  # noqa: E731
    # xi_dot = (xi - v) / b, integrated backward (its stable direction) from xi(T) = V(T)
    hh = h / 2
    xi = np.zeros((2 * n + 1, 3))
    xi[-1] = V[-1]
    for k in range(2 * n, 0, -1):
        y, j = xi[k], 2 * k
        k1 = f(y, V[j])
        k2 = f(y - hh / 2 * k1, V[j - 1])
        k3 = f(y - hh / 2 * k2, V[j - 1])
        k4 = f(y - hh * k3, V[j - 2])
        xi[k - 1] = y - hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    # x_dot = -(x - xi) / b, forward from x_0, RK4 at h
    x = np.zeros((n + 1, 3))
    x[0] = np.asarray(plan.X[0])
    g = lambda x_, xi_: -(x_ - xi_) / b  # noqa: E731
    for k in range(n):
        y = x[k]
        k1 = g(y, xi[2 * k])
        k2 = g(y + h / 2 * k1, xi[2 * k + 1])
        k3 = g(y + h / 2 * k2, xi[2 * k + 1])
        k4 = g(y + h * k3, xi[2 * k + 2])
        x[k + 1] = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    dense = D.evaluate(plan, jnp.asarray(grid[::2]))
    assert np.abs(np.asarray(dense.xi) - xi[::2]).max() <= 1e-7
    assert np.abs(np.asarray(dense.x) - x).max() <= 1e-7
    # the waypoint matrices (11) reproduce the dense solution at the waypoints
    idx = np.rint(np.asarray(plan.t) / h).astype(int)
    assert np.abs(np.asarray(plan.X) - x[idx]).max() <= 1e-7
    assert np.abs(np.asarray(plan.Xi) - xi[2 * idx]).max() <= 1e-7


def test_terminal_and_initial_conditions():
    plan = D.plan_dcm(_params(), ST)
    np.testing.assert_allclose(plan.Xi[-1], plan.V[-1], atol=1e-15)  # DCM at rest at the end
    np.testing.assert_allclose(plan.Xd[0], 0.0, atol=1e-15)  # CoM at rest at the start
    # the final CoP is the middle of the last two footholds
    np.testing.assert_allclose(plan.P[-1], 0.5 * (plan.feet[-1] + plan.feet[-2]), atol=1e-15)


def test_continuity_across_waypoints():
    plan = D.plan_dcm(_params(), ST)
    tw = np.asarray(plan.t)[1:-1]
    eps = 1e-9
    lo = D.evaluate(plan, jnp.asarray(tw - eps))
    hi = D.evaluate(plan, jnp.asarray(tw + eps))
    for name in ("x", "xd", "xdd", "xi"):
        jump = np.abs(np.asarray(getattr(hi, name)) - np.asarray(getattr(lo, name))).max()
        assert jump < 1e-6, f"{name} jumps by {jump}"
    at = D.evaluate(plan, plan.t)
    np.testing.assert_allclose(at.x, plan.X, atol=1e-12)
    np.testing.assert_allclose(at.xi, plan.Xi, atol=1e-12)
    np.testing.assert_allclose(at.xd, plan.Xd, atol=1e-12)
    np.testing.assert_allclose(at.xdd, plan.Xdd, atol=1e-10)


def test_matrix_form_reproduces_segment_recursion():
    """(11) against a direct per-segment recursion with the exponentials written out."""
    p = _params()
    plan = D.plan_dcm(p, ST)
    t, V, b = np.asarray(plan.t), np.asarray(plan.V), float(plan.b)
    xi = np.zeros_like(V)
    xi[-1] = V[-1]
    for i in range(len(t) - 2, -1, -1):
        T = t[i + 1] - t[i]
        s = (V[i + 1] - V[i]) / T
        xi[i] = V[i] + b * s + np.exp(-T / b) * (xi[i + 1] - V[i + 1] - b * s)
    x = np.zeros_like(V)
    x[0] = xi[0]
    for i in range(len(t) - 1):
        T = t[i + 1] - t[i]
        s = (V[i + 1] - V[i]) / T
        a = xi[i + 1] - V[i + 1] - b * s
        beta = x[i] - V[i] - a / 2 * np.exp(-T / b)
        x[i + 1] = V[i + 1] + a / 2 + beta * np.exp(-T / b)
    np.testing.assert_allclose(plan.Xi, xi, atol=1e-12)
    np.testing.assert_allclose(plan.X, x, atol=1e-12)


def test_zero_double_support_is_a_limit():
    p0 = _params(t_ds=0.0)
    p1 = _params(t_ds=1e-7)
    a, b = D.plan_dcm(p0, ST), D.plan_dcm(p1, ST)
    assert np.all(np.isfinite(np.asarray(a.X)))
    np.testing.assert_allclose(a.X, b.X, atol=1e-6)


def test_eq7_both_ways():
    """From a CoM state and a CAM rate, the eCMP of (10) yields through (5)
    and (6) exactly the desired CoP."""
    rng = np.random.default_rng(0)
    m, b = 90.0, np.sqrt(0.82 / 9.81)
    for _ in range(20):
        x = rng.uniform([-0.3, -0.3, 0.6], [0.3, 0.3, 1.0], (1, 3))
        p_xy = rng.uniform(-0.1, 0.1, (1, 2))
        e_z = rng.uniform(-0.05, 0.05, (1,))
        ldot = rng.normal(0, 20.0, (1, 3))
        de = D.ecmp_offset(jnp.asarray(e_z), jnp.asarray(x), jnp.asarray(p_xy), jnp.asarray(ldot[:, :2]), b, m)
        e = np.concatenate([p_xy + np.asarray(de), e_z[:, None]], axis=1)
        f = D.contact_force(x, e, b, m)
        p_back = D.cop_from_wrench(jnp.asarray(x), jnp.asarray(f), jnp.asarray(ldot))
        np.testing.assert_allclose(p_back, p_xy, atol=1e-12)
        # and the other way: any eCMP gives, through (5) and (6), a CoP whose
        # offset (10) leads back to that eCMP
        e2 = np.concatenate([rng.uniform(-0.1, 0.1, (1, 2)), e_z[:, None]], axis=1)
        p2 = np.asarray(D.cop_from_wrench(jnp.asarray(x), jnp.asarray(D.contact_force(x, e2, b, m)), jnp.asarray(ldot)))
        de2 = D.ecmp_offset(jnp.asarray(e_z), jnp.asarray(x), jnp.asarray(p2), jnp.asarray(ldot[:, :2]), b, m)
        np.testing.assert_allclose(p2 + np.asarray(de2), e2[:, :2], atol=1e-12)


def test_gradients_match_finite_differences():
    base = _params()

    @jax.jit  # one compile per mode (op by op, each of check_grads' evaluations ran ~500 ops)
    def scalar(t_ss, L):
        p = dataclasses.replace(base, t_ss=t_ss, step_length=jnp.full(ST.n_steps, 1.0) * L)
        plan = D.plan_dcm(p, ST)
        dense = D.evaluate(plan, jnp.linspace(0.0, 5.0, 101))
        return jnp.sum(plan.X[:, :2] ** 2) + jnp.sum(dense.xd**2) + jnp.sum(plan.Xdd[:, 1] ** 2)

    check_grads(scalar, (jnp.asarray(0.7), jnp.asarray(0.2)), order=1, modes=["fwd", "rev"], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(
    "kw, msg",
    [
        (dict(t_ss=0.0), "t_ss: 0.0 is outside the allowed range (0.0, 10.0]"),
        (dict(t_ds=-0.1), "t_ds: -0.1 is outside the allowed range [0.0, 10.0]"),
        (dict(step_length=float("nan")), "step_length: nan must be finite"),
        (dict(com_height=-1.0), "com_height"),
        (dict(step_length=[0.1, 0.2]), "step_length: needs a number or 4 numbers"),
        (dict(bogus=1.0), "bogus: unknown gait parameter"),
    ],
)
def test_bad_parameters_are_refused(kw, msg):
    with pytest.raises(ValueError) as e:
        G.make_params(ST, **kw)
    assert msg in str(e.value)


def test_structure_checks():
    with pytest.raises(ValueError, match="n_steps: 0 must be an integer >= 1"):
        G.GaitStructure(n_steps=0)


def test_footsteps_and_support():
    st = G.GaitStructure(n_steps=3)
    p = G.make_params(st, step_length=0.3, step_width=0.2, step_height=0.1, turn=0.0)
    fs = G.footsteps(p, st)
    np.testing.assert_allclose(fs.pos[:, 0], [0, 0, 0.3, 0.6, 0.9], atol=1e-15)
    np.testing.assert_allclose(fs.pos[:, 1], [-0.1, 0.1, -0.1, 0.1, -0.1], atol=1e-15)
    np.testing.assert_allclose(fs.pos[:, 2], [0, 0, 0.1, 0.2, 0.3], atol=1e-15)
    # last_step_scale 0: the last step closes the feet (side by side at the end)
    fs0 = G.footsteps(G.make_params(st, step_length=0.3, step_width=0.2, last_step_scale=0.0), st)
    np.testing.assert_allclose(fs0.pos[:, 0], [0, 0, 0.3, 0.6, 0.6], atol=1e-15)
    sup = G.support_of_segments(st)
    assert sup.shape == (st.n_waypoints - 1,)
    assert set(sup.tolist()) == {G.SUPPORT_DOUBLE, G.SUPPORT_LEFT, G.SUPPORT_RIGHT}
    # in single support the CoP is on the stance foot
    P = np.asarray(G.cop_waypoints(p, st))
    first_ss = np.nonzero(sup == G.SUPPORT_LEFT)[0]
    first_ss = first_ss[: np.argmax(np.diff(first_ss) > 1) + 1]  # the first single support only
    np.testing.assert_allclose(P[first_ss, :2], np.tile(np.asarray(fs.pos[1, :2]), (len(first_ss), 1)), atol=1e-15)


def test_cli_dcm_writes_plan_and_plot(tmp_path):
    from jaxcam.cli import main

    out = tmp_path / "dcm"
    assert main(["dcm", "configs/gaits/paper_flat_walk.yaml", "--out", str(out), "--set", "n_steps=2"]) == 0
    z = np.load(out / "dcm_plan.npz")
    assert z["com_ref"].shape == (z["t"].shape[0], 3)
    np.testing.assert_allclose(np.diff(z["t"]), 1e-3, atol=1e-12)
    assert (out / "dcm_plan.png").stat().st_size > 0
    assert main(["dcm", "configs/gaits/paper_flat_walk.yaml", "--out", str(out), "--set", "t_ds=-1"]) == 2


# --- running: flight segments (issue 21) ---------------------------------------

RUN = G.GaitStructure(n_steps=4, n_ss=20, n_fl=6, n_settle=10, mode="run")


def _run_params(**kw):
    base = dict(step_length=0.3, t_ss=0.25, t_flight=0.08, t_settle=0.8, com_height=0.78, step_width=0.2,
                heel_toe=0.03, step_height=[0.0, 0.04, 0.0, -0.02], turn=[0.0, 0.1, 0.0, 0.0])
    base.update(kw)
    return G.make_params(RUN, **base)


def _rk4_segment(x, xd, tau_end, accel, n=100):
    """(x, x_dot) after tau_end of x_ddot = accel(tau, x), RK4 in n steps."""
    h = tau_end / n
    y = np.concatenate([x, xd])
    f = lambda tau, y: np.concatenate([y[3:], accel(tau, y[:3])])  # noqa: E731
    for k in range(n):
        tau = k * h
        k1 = f(tau, y)
        k2 = f(tau + h / 2, y + h / 2 * k1)
        k3 = f(tau + h / 2, y + h / 2 * k2)
        k4 = f(tau + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y[:3], y[3:]


def test_run_matches_segmentwise_integration_across_take_off_and_touch_down():
    """Each waypoint segment integrated from its first waypoint's CoM state
    (RK4, 100 steps): x_ddot = (x - v) / b^2 with the VRP linear in stance
    (eqs. 3, 4), x_ddot = g in flight. It arrives at the next waypoint's
    CoM position and velocity, so both are continuous across every take-off
    and touch-down, and the dense closed form agrees inside, all to 1e-9."""
    plan = D.plan_dcm_jit(_run_params(), RUN)
    t, X, Xd, V, b = (np.asarray(a) for a in (plan.t, plan.X, plan.Xd, plan.V, plan.b))
    flight = np.asarray(plan.flight)
    g = np.array([0.0, 0.0, -G.GRAVITY])
    assert flight.sum() == (RUN.n_steps - 1) * RUN.n_fl
    inside = t[:-1] + 0.37 * np.diff(t)
    dense = D.evaluate(plan, jnp.asarray(inside))
    worst = 0.0
    for i in range(len(t) - 1):
        T = t[i + 1] - t[i]
        if flight[i]:
            accel = lambda tau, x: g  # noqa: E731
        else:
            accel = lambda tau, x, i=i, T=T: (x - (V[i] + (V[i + 1] - V[i]) * tau / T)) / b**2  # noqa: E731
        x1, xd1 = _rk4_segment(X[i], Xd[i], T, accel)
        worst = max(worst, np.abs(x1 - X[i + 1]).max(), np.abs(xd1 - Xd[i + 1]).max())
        xm, xdm = _rk4_segment(X[i], Xd[i], 0.37 * T, accel)
        worst = max(worst, np.abs(np.asarray(dense.x[i]) - xm).max(), np.abs(np.asarray(dense.xd[i]) - xdm).max())
    assert worst <= 1e-9, worst
    # the DCM of (3) and the CoM acceleration of (12) at the waypoints
    at = D.evaluate(plan, plan.t)
    np.testing.assert_allclose(at.xi, plan.Xi, atol=1e-12)
    np.testing.assert_allclose(at.xdd, plan.Xdd, atol=1e-9)
    ballistic = np.asarray(plan.Xdd)[np.r_[flight, False] | np.r_[False, flight]]
    np.testing.assert_allclose(ballistic, np.broadcast_to(g, ballistic.shape), atol=1e-9)  # take-off, touch-down too


def test_run_has_no_contact_force_in_flight_and_its_stances_push():
    """Eq. (5) at the waypoints: the eCMP is the CoM from take-off to
    touch-down (f = 0, the force continuous at both), every stance pushes
    (f_z > 0), each stance's CoM passes mid-stance at com_height above its
    foot, and with zero CAM the wrench's CoP (6) is the desired CoP."""
    p = _run_params()
    sc = D.dcm_schedule(p, RUN)
    plan = D.plan_of(sc)
    rule, _, _ = G.waypoint_rules(RUN)
    free, push = rule == G.WAYPOINT_FREE, rule == G.WAYPOINT_PUSH
    m = 90.0
    f = np.asarray(D.contact_force(plan.X, plan.E, plan.b, m))
    np.testing.assert_allclose(f[free], 0.0, atol=1e-9)
    assert f[~free, 2].min() > 0.0
    mid = D._mid_stance(RUN)
    z_mid = 0.5 * (np.asarray(plan.X)[mid[:, 0], 2] + np.asarray(plan.X)[mid[:, 1], 2])
    np.testing.assert_allclose(z_mid - np.asarray(plan.P)[mid[:, 0], 2], 0.78, atol=1e-12)
    z0 = plan.P[:, 2]
    cop = jax.vmap(D.cop_from_wrench)(plan.X.at[:, 2].add(-z0), jnp.asarray(f), jnp.zeros_like(plan.X))
    np.testing.assert_allclose(np.asarray(cop)[push], np.asarray(plan.P)[push, :2], atol=1e-12)
    assert np.all(np.asarray(sc.push) > 0.5)  # each stance pushes well above the standing weight
    # offsets act only where a contact force does
    d = jnp.ones((RUN.n_waypoints, 2)) * 0.01
    a, b0 = D.plan_of(sc, d), plan
    np.testing.assert_allclose(np.asarray(a.E - a.X)[free], 0.0, atol=1e-12)
    assert np.abs(np.asarray(a.X - b0.X)).max() > 1e-3


def test_walk_as_one_linear_system_equals_the_two_sweeps():
    """:func:`waypoint_system` with no flight and a given VRP (alpha = 0) is
    eq. (11) of the triangular sweeps, coordinate by coordinate."""
    plan = D.plan_dcm(_params(), ST)
    n = plan.t.shape[0]
    A, B, r = D.waypoint_system(plan.t, plan.b, np.zeros(n - 1, bool), jnp.zeros(n), -G.GRAVITY)
    for c in range(3):
        y = np.linalg.solve(np.asarray(A), np.asarray(B @ plan.V[:, c] + r))
        np.testing.assert_allclose(y[:n], plan.Xi[:, c], atol=1e-12)
        np.testing.assert_allclose(y[n:], plan.X[:, c], atol=1e-12)


def test_run_derivatives_wrt_flight_time_match_finite_differences():
    base = _run_params()

    @jax.jit
    def scalar(t_flight, L):
        p = dataclasses.replace(base, t_flight=t_flight, step_length=jnp.full(RUN.n_steps, 1.0) * L)
        plan = D.plan_dcm(p, RUN)
        dense = D.evaluate(plan, jnp.linspace(0.0, 3.0, 61))
        return jnp.sum(plan.X**2) + jnp.sum(dense.xd**2) + jnp.sum(plan.E[:, :2] ** 2)

    check_grads(scalar, (jnp.asarray(0.08), jnp.asarray(0.3)), order=1, modes=["fwd", "rev"], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("mode", ["walk", "run"])
def test_vmap_equals_loop_and_no_recompile(mode):
    # a run's dense solves batched and one by one may round apart; a walk's sweeps do not
    st, make, key, tol = (ST, _params, "t_ss", 1e-13) if mode == "walk" else (RUN, _run_params, "t_flight", 1e-12)
    traces = []

    def f(p):
        traces.append(1)
        return D.plan_dcm(p, st)

    values = [(0.1, 0.6), (0.2, 0.7), (0.3, 0.9)] if mode == "walk" else [(0.2, 0.05), (0.3, 0.08), (0.4, 0.12)]
    ps = [make(step_length=L, **{key: T}) for L, T in values]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *ps)
    fb = jax.jit(jax.vmap(f))
    out = fb(batch)
    for i, p in enumerate(ps):
        for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(D.plan_dcm(p, st))):
            np.testing.assert_allclose(a[i], b, rtol=0, atol=tol)
    n = len(traces)
    fb(jax.tree.map(lambda a: a * 1.01, batch))
    assert len(traces) == n


@pytest.mark.parametrize(
    "mode, kw, msg",
    [
        ("run", dict(t_flight=0.0), "t_flight: 0.0 must be > 0 in a run"),
        ("run", dict(t_flight=-0.1), "t_flight: -0.1 is outside the allowed range [0.0, 2.0]"),
        ("run", dict(t_flight=0.1, t_ds=0.2), "t_ds: 0.2: a run has no double support"),
        ("walk", dict(t_flight=0.1), "t_flight: 0.1 must be 0 in a walk"),
    ],
)
def test_bad_running_parameters_are_refused(mode, kw, msg):
    with pytest.raises(ValueError) as e:
        G.make_params(G.GaitStructure(mode=mode), **kw)
    assert msg in str(e.value)


def test_bad_running_structures_are_refused():
    with pytest.raises(ValueError, match="n_steps: 1 is too few for mode 'run'"):
        G.GaitStructure(n_steps=1, mode="run")
    with pytest.raises(ValueError, match="mode: 'hop' must be one of walk, run"):
        G.GaitStructure(mode="hop")
    with pytest.raises(ValueError, match="n_fl: 0 must be an integer >= 1"):
        G.GaitStructure(mode="run", n_fl=0)


def test_run_yaml_loads_and_plans():
    st, p, _ = G.load_gait("configs/gaits/paper_run.yaml")
    assert st.running
    plan = D.plan_dcm_jit(p, st)
    assert np.all(np.isfinite(np.asarray(plan.X)))
    sup = G.support_of_segments(st)
    assert (sup == G.SUPPORT_FLIGHT).sum() == (st.n_steps - 1) * st.n_fl


def test_cli_dcm_plans_a_run(tmp_path, capsys):
    from jaxcam.cli import main

    out = tmp_path / "run"
    assert main(["dcm", "configs/gaits/paper_run.yaml", "--out", str(out), "--set", "n_steps=3", "--set", "t_ss=0.25",
                 "--set", "t_flight=0.08",
                 "--set", "step_length=0.3"]) == 0
    z = np.load(out / "dcm_plan.npz")
    assert (z["support"] == G.SUPPORT_FLIGHT).any()
    assert "0.909 m/s" in capsys.readouterr().out  # 0.3 m every t_ss + t_flight = 0.33 s
