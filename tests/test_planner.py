"""Algorithm 1 on Talos, small gaits: offsets, swing QP, oracles."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxcam import dcm, gait, planner, swing_qp

ST = gait.GaitStructure(n_steps=2, n_ss=12, n_ds=4, n_settle=6)


@pytest.fixture(scope="module")
def plans(talos):
    model = planner.planner_model(talos)
    p = gait.make_params(ST, step_length=0.2, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)

    def run(max_iter):
        settings = planner.PlannerSettings(tol=1e-9)
        res = jax.jit(lambda p: planner.plan_cam(model, p, ST, method="ecmp", settings=settings,
                                                 max_iter=max_iter))(p)
        cop = planner.multibody_cop(res.plan, res.dyn.cam_rate, model.mass)
        return res, np.asarray(cop)

    return model, p, run(0), run(3)


def _cop_err(res, cop):
    return np.abs(cop[:, :2] - np.asarray(res.plan.P[:, :2]))


def test_offsets_remove_the_cop_error_of_the_baseline(plans):
    _, _, (base, cop0), (cam, cop3) = plans
    e0, e3 = _cop_err(base, cop0).mean(0), _cop_err(cam, cop3).mean(0)
    assert np.all(e0 > 5e-4)  # the baseline misses the CoP by the CAM the swing induces
    assert np.all(e3 < 1e-4)  # mean below 0.1 mm in x and y at the waypoints
    assert np.all(e3 < e0 / 10)
    d = np.asarray(cam.delta)
    assert np.all(np.diff(d) < 0)  # the change of the offsets shrinks every iteration
    assert int(cam.iterations) == 3
    assert bool(base.dyn.ik_converged.all()) and bool(cam.dyn.ik_converged.all())


def test_whole_body_rates_agree_with_mujoco(talos, plans):
    """At the waypoints, on the full model (the planner runs on the reduced one,
    q_f locked): the sole velocities J q_dot against mj_jacSite, and the CAM
    A_l q_dot against mj_subtreeVel (angular momentum about the CoM)."""
    model, _, _, (cam, _) = plans
    m, d = talos.mj_model, mujoco.MjData(talos.mj_model)
    dyn = cam.dyn
    sites = [talos.site_id("left_sole"), talos.site_id("right_sole")]
    for i in (5, 14, 20):  # inside the first swing, and after it
        d.qpos[:] = np.asarray(model.full_qpos(dyn.q[i]))
        d.qvel[:] = np.asarray(model.full_qvel(dyn.qd[i]))
        mujoco.mj_forward(m, d)
        mujoco.mj_subtreeVel(m, d)
        np.testing.assert_allclose(d.subtree_angmom[1], dyn.cam[i], atol=1e-9)
        np.testing.assert_allclose(d.subtree_com[0], cam.plan.X[i], atol=1e-8)
        for k, s in enumerate(sites):
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jacSite(m, d, jp, jr, s)
            np.testing.assert_allclose(jp @ d.qvel, dyn.J[i, 6 + 6 * k : 9 + 6 * k] @ dyn.qd[i], atol=1e-9)


def test_cam_rate_is_the_time_derivative_of_the_cam(plans):
    """eq. (20) against a central difference of eq. (19): the whole chain (DCM
    closed form at any time, task trajectory, IK, A_l q_dot) evaluated at t +- h."""
    model, p, _, (cam, _) = plans
    W = planner.default_swing_waypoints(p, ST)
    h = 1e-5

    @jax.jit
    def cam_at(t, q0):
        c = dcm.evaluate(cam.plan, t[None])
        tp = planner.task_point(model, planner.swing_schedule(p, ST), ST, W, c.x[0], c.xd[0], c.xdd[0], t)
        return planner.compute_ik_with_cmm(model, tp, q0).cam

    for i in (14, 17, 21, 30):  # single support (both feet), double support
        t, q = cam.plan.t[i], cam.dyn.q[i]
        fd = (cam_at(t + h, q) - cam_at(t - h, q)) / (2 * h)
        np.testing.assert_allclose(fd, cam.dyn.cam_rate[i], atol=1e-5 * (1 + float(jnp.max(jnp.abs(fd)))))


def test_predicted_warm_start_changes_where_the_ik_starts_not_where_it_ends(plans):
    """dynamics_along starts each IK from the previous sample advanced by its
    q_dot, q_ddot and the jerk of the last two; started from the previous
    configuration alone, the same IK ends at the same solution, in more iterations."""
    model, p, _, (cam, _) = plans
    pl = cam.plan

    @jax.jit
    def from_last_configuration(W):
        def step(q_prev, i):
            tp = planner.task_point(model, planner.swing_schedule(p, ST), ST, W, pl.X[i], pl.Xd[i], pl.Xdd[i], pl.t[i])
            wd = planner.compute_ik_with_cmm(model, tp, q_prev)
            return wd.q, (wd.q, wd.qd, wd.ik_iterations)
        return jax.lax.scan(step, model.q_nominal, jnp.arange(pl.t.shape[0]))[1]

    q, qd, its = from_last_configuration(cam.W)
    dyn = cam.dyn
    assert bool(dyn.ik_converged.all())
    np.testing.assert_allclose(dyn.q, q, atol=1e-9)
    np.testing.assert_allclose(dyn.qd, qd, atol=1e-7)
    assert float(np.mean(dyn.ik_iterations)) < float(np.mean(its)) - 0.5


def test_dynamics_along_gives_up_at_the_first_unreachable_sample(plans):
    """With ``alive``, the scan stops solving after the first sample whose IK fails
    (a vmapped batch then waits on no unreachable member): the samples before it
    are the same solves as without, the later ones get no iterations and are not
    converged; ``alive`` False solves nothing. Where every sample is reachable it
    is the plan's own motion."""
    model, p, _, (cam, _) = plans
    pl, i = cam.plan, 20

    @jax.jit
    def along(X, alive):
        return planner.dynamics_along(model, p, ST, cam.W, X, pl.Xd, pl.Xdd, pl.t, model.q_nominal, alive=alive)

    same = along(pl.X, True)
    np.testing.assert_allclose(same.q, cam.dyn.q, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(same.ik_iterations, cam.dyn.ik_iterations)
    far = along(pl.X.at[i, 0].add(2.0), True)  # the CoM 2 m ahead of both feet at one waypoint
    assert bool(far.ik_converged[:i].all()) and not bool(far.ik_converged[i:].any())
    np.testing.assert_array_equal(far.q[:i], same.q[:i])
    assert int(far.ik_iterations[i]) > 0 and not np.any(np.asarray(far.ik_iterations[i + 1:]))
    assert np.all(np.isfinite(np.asarray(far.q)))
    none = along(pl.X, False)
    assert not bool(none.ik_converged.any()) and not np.any(np.asarray(none.ik_iterations))


def test_vmap_equals_loop_and_forward_derivative_matches_finite_differences(talos):
    # its own model and gait, not the `plans` fixture: under xdist this test runs on
    # a worker of its own (tests/conftest.py), beside the rest of this file
    model = planner.planner_model(talos)
    p = gait.make_params(ST, step_length=0.2, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)

    def score(step_length):
        q = dataclasses.replace(p, step_length=jnp.full((ST.n_steps,), step_length))  # traced, past the host checks
        res = planner.plan_cam(model, q, ST, method="ecmp", max_iter=1)
        return jnp.sum(res.dyn.cam_rate**2), res.delta_e_xy

    def score_and_slope(step_length):  # the value and its forward-mode derivative in one compile
        (s, e), (ds, _) = jax.jvp(score, (step_length,), (jnp.ones_like(step_length),))
        return s, e, ds

    # one batched compile gives the batch, the derivative and its central differences
    h = 1e-5
    lengths = jnp.array([0.15, 0.25, 0.2 - h, 0.2, 0.2 + h])
    vs, ve, vds = jax.jit(jax.vmap(score_and_slope))(lengths)
    f = jax.jit(score)
    for i in range(2):
        s, e = f(lengths[i])
        np.testing.assert_allclose(vs[i], s, rtol=1e-10)
        np.testing.assert_allclose(ve[i], e, atol=1e-12)
    # forward mode through IK, CMM and the DCM closed form against central differences
    fd = (vs[4] - vs[2]) / (2 * h)
    np.testing.assert_allclose(vds[3], fd, rtol=1e-5)


@pytest.fixture(scope="module")
def tight_limit(talos):
    """0.3 m steps and a joint velocity limit 15 % below the peak of the
    Section III swing (accelerations left free): the model, the gait, the
    baseline plan, the limit scale and the swing-leg velocity ratio."""
    model = planner.planner_model(talos)
    p = gait.make_params(ST, step_length=0.3, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)
    idx = planner.swing_windows(ST).idx
    right = np.array([ST.swing_side(k) == "right" for k in range(1, ST.n_steps + 1)])

    def swing_leg_ratio(res, scale):
        qd = np.abs(np.asarray(res.dyn.qd))
        out = []
        for k in range(ST.n_steps):
            dofs = model.leg_dofs[6:] if right[k] else model.leg_dofs[:6]
            lim = np.asarray(model.qd_max[6:] if right[k] else model.qd_max[:6]) * scale
            out.append(np.max(qd[idx[k]][:, dofs] / lim))
        return max(out)

    base = jax.jit(lambda p: planner.plan_cam(model, p, ST, method="baseline"))(p)
    scale = 0.85 * swing_leg_ratio(base, 1.0)
    assert swing_leg_ratio(base, scale) > 1.1
    return model, p, base, scale, swing_leg_ratio


@pytest.mark.parametrize("midpoints", [True, pytest.param(False, marks=pytest.mark.slow)])  # False: +50 s
def test_swing_qp_keeps_a_tight_velocity_limit_that_the_default_swing_breaks(tight_limit, midpoints):
    """Joint velocity limit set below what the Section III swing needs: the
    baseline breaks it, the optimised swing (swing QP only) keeps it at every
    waypoint, evaluated by IK on the final trajectory (not the QP's model);
    with the limits at the waypoints and the midpoints, and at the waypoints
    only (the paper's samples)."""
    model, p, base, scale, swing_leg_ratio = tight_limit
    settings = planner.PlannerSettings(qd_scale=scale, qdd_scale=10.0)
    opt = jax.jit(lambda p, s: planner.plan_cam(model, p, ST, method="swing", max_iter=4, settings=s,
                                                midpoints=midpoints))(p, settings)
    assert np.all(np.asarray(opt.qp_status) == 1)
    assert swing_leg_ratio(opt, scale) <= 1.0  # the QP's model is exact at its samples (IK says so)
    assert bool(opt.dyn.ik_converged.all())


def test_waypoint_only_qp_is_the_midpoint_qp_without_the_midpoint_rows():
    """build_swing_qp with mid=None (the paper's constraint samples) is the QP
    with midpoints, its cost unchanged and its constraints the rows of the
    interior waypoints (random per-sample data: this is algebra)."""
    rng = np.random.default_rng(0)
    n_p, nv, n_sw, T = 6, 18, 5, 0.7
    r = lambda *shape: jnp.asarray(rng.normal(size=shape))  # noqa: E731

    def phase(tau):
        n = tau.shape[0]
        return swing_qp.PhaseData(tau=jnp.asarray(tau), J_inv=r(n, nv, nv), J_dot=r(n, nv, nv), A_l=r(n, 3, nv),
                                  A_l_dot=r(n, 3, nv), qd=r(n, nv), qdd=r(n, nv), cam=r(n, 3), cam_rate=r(n, 3),
                                  cam_ref=r(n, 3), cam_rate_ref=r(n, 3))

    tau = np.linspace(0.0, T, n_p)
    data, mid = phase(tau), phase(0.5 * (tau[1:] + tau[:-1]))
    W = 0.05 * r(3 * n_sw, 6)
    legs = jnp.arange(12, 18)
    args = (W, W, T, -0.01, True, legs, jnp.full(6, 5.0), jnp.full(6, 30.0), swing_qp.SwingWeights(),
            swing_qp.SwingBounds())
    build = jax.jit(lambda data, mid: swing_qp.build_swing_qp(data, mid, *args)[0])
    qp_m, qp_w = build(data, mid), build(data, None)
    n_s_m, n_s_w = 2 * n_p - 3, n_p - 2
    assert qp_w.A.shape == (n_s_w * 18, qp_m.A.shape[1])
    # rows are [Cartesian (n_s, 6); q_dot (n_s, 6); q_ddot (n_s, 6)]: the waypoints come first in each block
    keep = np.concatenate([b * n_s_m * 6 + np.arange(n_s_w * 6) for b in range(3)])
    np.testing.assert_array_equal(qp_w.P, qp_m.P)
    np.testing.assert_array_equal(qp_w.q, qp_m.q)
    np.testing.assert_allclose(qp_w.A.dense(), qp_m.A.dense()[keep], rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(qp_w.l, qp_m.l[keep], rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(qp_w.u, qp_m.u[keep], rtol=1e-14, atol=1e-14)


def test_cartesian_box_narrows_to_the_default_swing_at_lift_off_and_touch_down():
    """(22)'s box around the default swing (SwingBounds): the angles' half-widths
    x min(1, taper sin(pi tau / T)), full mid-swing; z from the default's height
    (the minimum clearance) up; x, y within landing x the default's clearance
    (a landing cone); all closing on the default pose at both ends."""
    from jaxcam import swing

    rng = np.random.default_rng(1)
    n_p, nv, n_sw, T = 17, 18, 5, 0.7
    r = lambda *shape: jnp.asarray(rng.normal(size=shape))  # noqa: E731
    tau = np.linspace(0.0, T, n_p)
    data = swing_qp.PhaseData(tau=jnp.asarray(tau), J_inv=r(n_p, nv, nv), J_dot=r(n_p, nv, nv), A_l=r(n_p, 3, nv),
                              A_l_dot=r(n_p, 3, nv), qd=r(n_p, nv), qdd=r(n_p, nv), cam=r(n_p, 3),
                              cam_rate=r(n_p, 3), cam_ref=r(n_p, 3), cam_rate_ref=r(n_p, 3))
    # a 0.6 m stride onto a 4 cm step, 5 cm apex above the higher foothold
    W_def = swing.initial_waypoints(jnp.array([0.0, -0.085, 0.0]), jnp.array([0.6, -0.085, 0.04]), 0.0, 0.0, 0.05,
                                    T, n_sw)
    W = W_def + 0.01 * r(3 * n_sw, 6) * swing.interior_mask(n_sw)[:, None]  # the same lift-off and touch-down
    bounds = swing_qp.SwingBounds()
    qp, _ = swing_qp.build_swing_qp(data, None, W, W_def, T, 0.0, True, jnp.arange(12, 18), jnp.full(6, 5.0),
                                    jnp.full(6, 30.0), swing_qp.SwingWeights(), bounds)
    n_s = n_p - 2
    A = np.asarray(qp.A.dense())[: n_s * 6]
    interior = swing.interior_mask(n_sw)
    # the Cartesian rows' bounds as absolute poses: add back the fixed knots' share
    P_rows = np.asarray(swing.sample_matrices(jnp.asarray(tau[1:-1]), swing.knot_times(T, n_sw))[0])
    fixed = (P_rows[:, ~interior] @ np.asarray(W_def)[~interior]).reshape(-1)
    lo = (np.asarray(qp.l)[: n_s * 6] + fixed).reshape(n_s, 6)
    hi = (np.asarray(qp.u)[: n_s * 6] + fixed).reshape(n_s, 6)
    X_def = P_rows @ np.asarray(W_def)
    np.testing.assert_allclose(A @ np.asarray(W_def)[interior].reshape(-1) + fixed, X_def.reshape(-1), atol=1e-12)
    s = np.minimum(1.0, bounds.taper * np.sin(np.pi * tau[1:-1] / T))
    assert s[0] < 1.0 and s[-1] < 1.0 and s[n_s // 2] == 1.0
    below, above = np.asarray(bounds.below), np.asarray(bounds.above)
    np.testing.assert_allclose(lo[:, 3:], X_def[:, 3:] - s[:, None] * below[3:], atol=1e-12)
    np.testing.assert_allclose(hi[:, 3:], X_def[:, 3:] + s[:, None] * above[3:], atol=1e-12)
    np.testing.assert_allclose(lo[:, 2], X_def[:, 2], atol=1e-12)  # never below the default swing
    np.testing.assert_allclose(hi[:, 2], X_def[:, 2] + s * above[2], atol=1e-12)
    # above the line from lift-off to touch-down (none, so x, y held to the default, where the
    # default rises slower than the line towards the higher foothold)
    clear = np.maximum(X_def[:, 2] - 0.04 * tau[1:-1] / T, 0.0)
    assert clear[0] == 0.0 and np.all(clear[1:] > 0) and clear[-1] < 0.005
    half = np.minimum(s[:, None] * below[:2], bounds.landing * clear[:, None])
    np.testing.assert_allclose(X_def[:, :2] - lo[:, :2], half, atol=1e-12)
    np.testing.assert_allclose(hi[:, :2] - X_def[:, :2], np.minimum(s[:, None] * above[:2], half), atol=1e-12)
    assert np.max(half[[0, -1]]) < 0.003  # over the foothold before it comes down


def test_plan_with_waypoint_only_limits_traces_with_the_paper_sizes(talos):
    """plan_cam(midpoints=False) traces (its cold QP start has the QP's sizes:
    a while loop refuses a carry that changes shape) with the interior
    waypoints' rows only."""
    model = planner.planner_model(talos)
    p = gait.make_params(ST, step_length=0.2, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)
    out = jax.eval_shape(lambda p: planner.plan_cam(model, p, ST, method="cam", max_iter=2, midpoints=False), p)
    assert out.W.shape == (ST.n_steps, 15, 6)
    assert planner._cold_start(ST, 5, midpoints=False).y.shape == (ST.n_steps, (ST.n_ss - 1) * 18)
    assert planner._cold_start(ST, 5).y.shape == (ST.n_steps, (2 * ST.n_ss - 1) * 18)


@pytest.fixture(scope="module")
def accel_limited(talos):
    """0.3 m steps in 0.7 s under an acceleration limit of 30 rad/s^2 (a robot
    YAML's per-joint number; Talos' own limits, derived from its efforts, are
    far above): the model, the gait and Algorithm 1 with both switches, its
    start and whether to check its iteration 0 traced arguments (one compile
    for cold and continued starts)."""
    model = planner.planner_model(talos)
    model = model._replace(qdd_max=jnp.full_like(model.qdd_max, 30.0))
    p = gait.make_params(ST, step_length=0.3, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)
    run = jax.jit(lambda p, start, check=True: planner.plan_cam(model, p, ST, method="cam", max_iter=10, start=start,
                                                                check_start=check))
    cold = lambda p: planner.PlanStart.cold(model, p, ST)  # noqa: E731
    return model, p, run, cold, run(p, cold(p), True)


def test_cam_aware_plan_meets_the_acceleration_limit_and_the_cop(accel_limited):
    """The Section III swing exceeds the limit on a leg joint; Algorithm 1 with
    both switches meets it (checked by IK at the waypoints) and puts the
    multi-body CoP on the desired one."""
    model, p, _, _, cam = accel_limited
    base = jax.jit(lambda p: planner.plan_cam(model, p, ST, method="baseline"))(p)
    ratio = lambda r: np.max(np.abs(np.asarray(r.dyn.qdd[:, model.leg_dofs])) / np.asarray(model.qdd_max))  # noqa: E731
    assert ratio(base) > 1.2
    assert ratio(cam) <= 1.0
    assert np.all(np.asarray(cam.qp_status) == 1)
    cop = planner.multibody_cop(cam.plan, cam.dyn.cam_rate, model.mass)
    assert np.max(np.abs(np.asarray(cop[:, :2] - cam.plan.P[:, :2])).mean(0)) < 1e-5
    assert bool(cam.converged) and np.asarray(cam.delta)[int(cam.iterations) - 1] <= planner.PlannerSettings().tol
    with pytest.raises(ValueError, match="method"):
        planner.plan_cam(model, p, ST, method="fancy")


def test_relative_state_carries_to_a_gait_and_back(accel_limited):
    """PlanStart.relative and .at are inverse; the relative swing of a plan
    started cold is zero at iteration 0 (the Section III swing itself)."""
    model, p, _, cold, cam = accel_limited
    s = planner.PlanStart.of(cam)
    back = s.relative(p, ST).at(p, ST)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(s)):
        np.testing.assert_allclose(a, b, atol=1e-15)
    rel = cold(p).relative(p, ST)
    assert np.all(np.asarray(rel.W) == 0.0) and np.all(np.asarray(rel.qp.x) == -np.asarray(
        planner._interior(planner.default_swing_waypoints(p, ST))))


def test_continued_fixed_point_is_the_cold_one_to_the_tolerance(accel_limited):
    """Continuation: a gait 1 cm and 10 ms away, started from this gait's
    converged state (offsets, swing relative to its own default, QP iterates),
    reaches the plan of its cold start to the fixed point's accuracy, in fewer
    iterations. The accuracy bound from the contraction L measured on the cold
    run's changes: each iterate stopped at |x_k+1 - x_k| <= tol lies within
    tol L / (1 - L) of the fixed point, so the two within twice that. It
    holds because the swing QPs are polished to their exact solutions
    (swing_qp.SWING_SOLVER): ADMM's iterates alone stop where their warm
    start decides, and the two plans were 2.7e-4 m apart."""
    model, p, run, cold, cam = accel_limited
    q = gait.make_params(ST, step_length=0.31, t_ss=0.71, t_ds=0.2, t_settle=0.6, com_height=0.82)
    c = run(q, cold(q), True)
    w = run(q, planner.PlanStart.of(cam).relative(p, ST).at(q, ST), True)
    assert bool(c.converged) and bool(w.converged)
    assert np.all(np.asarray(c.qp.polished)) and np.all(np.asarray(w.qp.polished))
    d = np.asarray(c.delta)[: int(c.iterations)]
    L = np.max(d[1:] / d[:-1])
    assert 0.0 < L < 1.0
    tol = planner.PlannerSettings().tol
    bound = 2 * tol * L / (1 - L)
    assert np.max(np.abs(np.asarray(w.delta_e_xy - c.delta_e_xy))) <= bound
    assert int(w.iterations) < int(c.iterations)
    assert np.max(np.abs(np.asarray(w.W - c.W))) < 1e-3  # the swing too, to a millimetre


def test_a_gait_whose_iteration_0_is_out_of_reach_is_unreachable_whatever_its_start(accel_limited):
    """Algorithm 1 begins at iteration 0, the baseline's plan; where the IK
    cannot reach it the loop stops and the gait is unreachable. A 0.9 m step
    started from the 0.3 m gait's converged state is checked there first and
    planned as from its cold start: the same plan, bit for bit, and
    unreachable. Told not to check (``check_start`` False), it stays at the
    state it was given, which is not the cold plan (so the check decides)."""
    model, p, run, cold, cam = accel_limited
    q = gait.make_params(ST, step_length=0.9, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)
    start = planner.PlanStart.of(cam).relative(p, ST).at(q, ST)
    c, w, u = run(q, cold(q), True), run(q, start, True), run(q, start, False)
    assert not bool(np.all(np.asarray(c.dyn.ik_converged))) and not bool(c.converged)
    for a, b in zip(jax.tree_util.tree_leaves(w), jax.tree_util.tree_leaves(c)):
        np.testing.assert_array_equal(a, b)
    assert not bool(u.converged)
    np.testing.assert_array_equal(u.delta_e_xy, start.delta_e_xy)
    assert np.max(np.abs(np.asarray(u.delta_e_xy - c.delta_e_xy))) > 1e-3


def _implicit_case(talos):
    """The 2-step gait of the planner tests, CAM-aware to convergence (tol 1e-10),
    as a function of (step length, CoM height): the offsets and swing waypoints,
    with ``diff`` chosen, and whether it converged."""
    model = planner.planner_model(talos)
    p = gait.make_params(ST, step_length=0.2, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)
    settings = planner.PlannerSettings(tol=1e-10)

    def out(theta, diff):
        q = dataclasses.replace(p, step_length=jnp.full((ST.n_steps,), theta[0]), com_height=theta[1])
        r = planner.plan_cam(model, q, ST, method="cam", settings=settings, max_iter=30, diff=diff)
        return (r.delta_e_xy, r.W), r.converged

    return out, jnp.array([0.2, 0.82])


def _central_differences(out, theta, h):
    """(d offsets, d W) / d theta_i, i = 0, 1, by central differences of the converged plans (one batch)."""
    steps = jnp.concatenate([h * jnp.eye(2), -h * jnp.eye(2)])
    (e, W), conv = jax.jit(jax.vmap(lambda d: out(theta + d, "none")))(steps)
    assert bool(jnp.all(conv))
    return (e[:2] - e[2:]) / (2 * h), (W[:2] - W[2:]) / (2 * h)


@pytest.mark.slow
def test_implicit_derivative_of_the_converged_cam_plan_matches_central_differences(talos):
    """Forward mode through Algorithm 1 at its fixed point (plan_cam(diff="implicit"):
    the IK's and the swing QPs' implicit derivatives inside the fixed point's),
    in the step length: the offsets and the swing waypoints against central
    differences of converged plans at two steps, to 1e-7 of their largest value
    (measured: 1e-9). Slow (about 200 s, the JVP's compile): `pytest -m slow`."""
    out, theta = _implicit_case(talos)
    (e0, W0), conv = jax.jit(lambda th: out(th, "none"))(theta)
    assert bool(conv)
    (e, W), (de, dW) = jax.jit(lambda th: jax.jvp(lambda t: out(t, "implicit")[0], (th,),
                                                   (jnp.array([1.0, 0.0]),)))(theta)
    np.testing.assert_array_equal(e, e0)  # the primal is the loop's, bit for bit
    np.testing.assert_array_equal(W, W0)
    for h in (1e-4, 1e-5):
        fd_e, fd_W = _central_differences(out, theta, h)
        np.testing.assert_allclose(de, fd_e[0], rtol=0, atol=1e-7 * float(jnp.max(jnp.abs(fd_e[0]))))
        np.testing.assert_allclose(dW, fd_W[0], rtol=0, atol=1e-7 * float(jnp.max(jnp.abs(fd_W[0]))))


@pytest.mark.slow
def test_reverse_mode_of_the_converged_cam_plan_is_its_forward_mode(talos):
    """jax.grad through Algorithm 1's fixed point equals the forward-mode
    Jacobian contracted with the same cotangent, and both the central
    differences, in the step length and the CoM height."""
    out, theta = _implicit_case(talos)
    rng = np.random.default_rng(0)
    (e0, W0), _ = jax.jit(lambda th: out(th, "none"))(theta)
    ce, cW = jnp.asarray(rng.normal(size=e0.shape)), jnp.asarray(rng.normal(size=W0.shape))

    def loss(th):
        e, W = out(th, "implicit")[0]
        return jnp.sum(ce * e) + jnp.sum(cW * W)

    g = jax.jit(jax.grad(loss))(theta)
    J = jax.jit(jax.jacfwd(loss))(theta)
    np.testing.assert_allclose(g, J, rtol=1e-10)
    fd_e, fd_W = _central_differences(out, theta, 1e-5)
    fd = jnp.einsum("ij,kij->k", ce, fd_e) + jnp.einsum("abc,kabc->k", cW, fd_W)
    np.testing.assert_allclose(g, fd, rtol=1e-6)


@pytest.mark.parametrize("mode", ["walk", "run"])
def test_each_foot_swings_exactly_where_it_bears_no_weight(mode):
    """The swing windows against the support table, segment by segment: no
    foot swings in double support, the foot that does not stand swings in
    single support (the stance foot never does), and both swing in flight.
    A walk's windows are its single supports (t_ss); a run's cross the
    flights on either side of their stance."""
    st = gait.GaitStructure(n_steps=4, n_ss=8, n_ds=2, n_fl=3, n_settle=2, mode=mode)
    kw = dict(t_flight=0.08, t_ss=0.25) if mode == "run" else dict(t_ss=0.6, t_ds=0.2)
    p = gait.make_params(st, step_length=0.3, **kw)
    lift, dur, right = (np.asarray(a) for a in planner.swing_phases(p, st))
    t = np.asarray(gait.waypoint_times(p, st))
    mid = 0.5 * (t[1:] + t[:-1])
    swinging = (mid[None] > lift[:, None]) & (mid[None] < (lift + dur)[:, None])  # (n_steps, n_w - 1)
    right_sw = (swinging & right[:, None]).any(0)
    left_sw = (swinging & ~right[:, None]).any(0)
    assert swinging.sum(0).max() <= 2
    sup = gait.support_of_segments(st)
    expect = {gait.SUPPORT_DOUBLE: (False, False), gait.SUPPORT_LEFT: (False, True),
              gait.SUPPORT_RIGHT: (True, False), gait.SUPPORT_FLIGHT: (True, True)}
    for code, (l_sw, r_sw) in expect.items():
        on = sup == code
        assert np.all(left_sw[on] == l_sw) and np.all(right_sw[on] == r_sw), code
    assert (sup == gait.SUPPORT_FLIGHT).any() == (mode == "run")
    if mode == "walk":
        np.testing.assert_array_equal(dur, 0.6)
    else:
        np.testing.assert_allclose(dur, [0.33, 0.41, 0.41, 0.33], atol=1e-15)


@pytest.mark.parametrize("mode", ["walk", "run"])
def test_swing_windows_hold_each_swing_from_lift_off_to_touch_down(mode):
    """Each step's QP samples (planner.swing_windows) are the waypoints from its
    lift-off to its touch-down (planner.swing_schedule's times), each once
    with weight 1; the padding to the longest window repeats the first
    interior waypoint and midpoint with weight 0; the midpoints are those of
    the window's intervals, each solved once however many windows share it.
    A walk's windows are its single supports, unpadded."""
    st = gait.GaitStructure(n_steps=4, n_ss=8, n_ds=2, n_fl=3, n_settle=2, mode=mode)
    kw = dict(t_flight=0.08, t_ss=0.25) if mode == "run" else dict(t_ss=0.6, t_ds=0.2)
    p = gait.make_params(st, step_length=0.3, **kw)
    win = planner.swing_windows(st)
    t = np.asarray(gait.waypoint_times(p, st))
    lift, dur, _ = (np.asarray(a) for a in planner.swing_phases(p, st))
    n_p = win.idx.shape[1]
    assert n_p == (st.n_ss + 2 * st.n_fl + 1 if mode == "run" else st.n_ss + 1)
    for k in range(st.n_steps):
        idx, w = win.idx[k], win.weight[k]
        own = idx[w > 0]
        np.testing.assert_array_equal(own, np.arange(own[0], own[-1] + 1))  # every waypoint once, in order
        np.testing.assert_allclose(t[own[[0, -1]]], [lift[k], lift[k] + dur[k]], atol=1e-14)
        pad = np.flatnonzero(w == 0)
        assert np.all(idx[pad] == own[1]) and np.all(np.isin(pad, np.arange(2, 2 + pad.size)))
        mids = win.intervals[win.mid[k]]
        np.testing.assert_array_equal(np.unique(mids), own[:-1])  # the window's intervals
        assert np.all(mids[:pad.size + 1] == own[0])
    assert len(set(win.intervals.tolist())) == win.intervals.size
    if mode == "walk":
        assert np.all(win.weight == 1.0)
        single = np.isin(gait.support_of_segments(st), [gait.SUPPORT_LEFT, gait.SUPPORT_RIGHT])
        np.testing.assert_array_equal(win.intervals, np.flatnonzero(single))
    else:
        ends = st.n_ss + st.n_fl + 1
        assert win.weight.sum(1).tolist() == [ends] + [n_p] * (st.n_steps - 2) + [ends]


def test_a_padded_swing_window_is_the_same_qp():
    """A window padded as planner.swing_windows pads it (its first interior
    waypoint and first midpoint repeated, the repeats with cost weight 0)
    gives build_swing_qp the same cost to round-off and the same constraint
    rows plus copies of rows it has (random per-sample data: this is
    algebra)."""
    rng = np.random.default_rng(1)
    n_p, nv, n_sw, T, pad = 6, 18, 5, 0.7, 3
    r = lambda *shape: jnp.asarray(rng.normal(size=shape))  # noqa: E731

    def phase(tau):
        n = tau.shape[0]
        return swing_qp.PhaseData(tau=jnp.asarray(tau), J_inv=r(n, nv, nv), J_dot=r(n, nv, nv), A_l=r(n, 3, nv),
                                  A_l_dot=r(n, 3, nv), qd=r(n, nv), qdd=r(n, nv), cam=r(n, 3), cam_rate=r(n, 3),
                                  cam_ref=r(n, 3), cam_rate_ref=r(n, 3), weight=jnp.ones(n))

    tau = np.linspace(0.0, T, n_p)
    data, mid = phase(tau), phase(0.5 * (tau[1:] + tau[:-1]))
    rep_w = np.concatenate([[0, 1], np.repeat(1, pad), np.arange(2, n_p)])
    rep_m = np.concatenate([np.repeat(0, pad), np.arange(n_p - 1)])
    padded = jax.tree_util.tree_map(lambda a: a[rep_w], data)._replace(
        weight=jnp.asarray(np.concatenate([[1.0, 1.0], np.zeros(pad), np.ones(n_p - 2)])))
    mid_p = jax.tree_util.tree_map(lambda a: a[rep_m], mid)
    W = 0.05 * r(3 * n_sw, 6)
    args = (W, W, T, -0.01, True, jnp.arange(12, 18), jnp.full(6, 5.0), jnp.full(6, 30.0), swing_qp.SwingWeights(),
            swing_qp.SwingBounds())
    qp = swing_qp.build_swing_qp(data, mid, *args)[0]
    qp_p = swing_qp.build_swing_qp(padded, mid_p, *args)[0]
    np.testing.assert_allclose(qp_p.P, qp.P, rtol=1e-12, atol=1e-12 * np.abs(qp.P).max())
    np.testing.assert_allclose(qp_p.q, qp.q, rtol=1e-12, atol=1e-12 * np.abs(qp.q).max())
    # the constraint samples: interior waypoints then midpoints; each padded sample is one of the originals
    sample_of = np.concatenate([rep_w[1:-1] - 1, (n_p - 2) + rep_m])
    n_s, n_s_p = 2 * n_p - 3, sample_of.size
    keep = np.concatenate([b * n_s * 6 + (6 * sample_of[:, None] + np.arange(6)).reshape(-1) for b in range(3)])
    for a, b_ in ((qp_p.A.dense(), qp.A.dense()[keep]), (qp_p.l, qp.l[keep]), (qp_p.u, qp.u[keep])):
        np.testing.assert_allclose(a, b_, rtol=1e-13, atol=1e-13)
    assert set(sample_of.tolist()) == set(range(n_s)) and n_s_p == n_s + 2 * pad


RUN = gait.GaitStructure(n_steps=3, n_ss=10, n_fl=4, n_settle=4, mode="run")


@pytest.fixture(scope="module")
def run_plans(talos):
    """A short run (3 steps of 0.2 m, the last half, 0.3 s stances, 0.06 s
    flights): the baseline and Algorithm 1 through its flights."""
    model = planner.planner_model(talos)
    p = gait.make_params(RUN, step_length=0.2, last_step_scale=0.5, t_ss=0.3, t_flight=0.06, t_settle=0.6,
                         com_height=0.78, step_width=0.2, swing_height=0.05)
    s = planner.PlannerSettings(tol=1e-7)
    plan = jax.jit(lambda p, method: planner.plan_cam(model, p, RUN, method=method, settings=s, max_iter=40),
                   static_argnums=1)
    return model, p, plan(p, "baseline"), plan(p, "cam")


def test_algorithm_1_plans_a_run_through_its_flights(run_plans):
    """Algorithm 1 on a run converges with every swing QP solved (their
    windows cross the flights, where both legs swing and both QPs act on
    the same CAM); the offsets act only in contact, the eCMP is the CoM
    from take-off to touch-down; and the CAM-aware swings lower the legs'
    pitch momentum in flight, where no contact can absorb it (the paper's
    Fig. 10 mechanism; on this gait by 22 %: the flights lie at the ends
    of the swings, where the Cartesian box narrows to the default swing)."""
    model, p, base, cam = run_plans
    assert bool(cam.converged) and np.all(np.asarray(cam.qp_status) == 1)
    assert bool(np.all(base.dyn.ik_converged)) and bool(np.all(cam.dyn.ik_converged))
    contact = np.asarray(cam.plan.contact) > 0
    delta = np.asarray(cam.delta_e_xy)
    assert np.all(delta[~contact] == 0.0) and np.abs(delta[contact]).max() > 1e-3
    free = gait.waypoint_rules(RUN)[0] == gait.WAYPOINT_FREE
    np.testing.assert_allclose(np.asarray(cam.plan.E)[free], np.asarray(cam.plan.X)[free], atol=1e-12)
    # both legs swing in every flight: the middle step's window holds both flights
    fl = np.flatnonzero(np.asarray(gait.support_of_segments(RUN)) == gait.SUPPORT_FLIGHT)
    assert set(fl) <= set(planner.swing_windows(RUN).idx[1].tolist())
    pitch = lambda cp: np.abs(np.asarray(cp.dyn.cam)[fl, 1]).max()  # noqa: E731
    assert pitch(cam) < 0.85 * pitch(base), (pitch(cam), pitch(base))
