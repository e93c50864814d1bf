"""The feasibility check's geometry (jaxcam.validate): the stance sole of a
dense sample is the one its support names, at phase boundaries too."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxcam import gait, optimize, planner

ST = gait.GaitStructure(n_steps=4, n_ss=16, n_ds=4, n_settle=4)


def test_stance_of_a_single_support_segment_is_where_the_cop_reference_stands():
    """In single support (heel_toe 0) the desired CoP stands still on the stance
    foothold: both ends of every single-support segment are its CoP waypoint
    (an oracle independent of the phase bookkeeping), and the other segments
    have no single stance."""
    p = gait.make_params(ST, step_length=0.4, t_ss=0.468, t_ds=0.132, t_settle=0.6, heel_toe=0.0,
                         last_step_scale=0.0)
    support, stance = gait.support_of_segments(ST), gait.stance_of_segments(ST)
    P, F = np.asarray(gait.cop_waypoints(p, ST)), np.asarray(gait.footsteps(p, ST).pos)
    ss = (support == gait.SUPPORT_LEFT) | (support == gait.SUPPORT_RIGHT)
    assert ss.sum() == ST.n_steps * ST.n_ss and stance.shape == support.shape
    i = np.flatnonzero(ss)
    np.testing.assert_allclose(F[stance[i], :2], P[i, :2], atol=1e-15)
    np.testing.assert_allclose(F[stance[i], :2], P[i + 1, :2], atol=1e-15)
    assert np.all(stance[~ss] == 0)
    # the stance foot is the one opposite the swing: left stance stands on the left foothold
    left = F[stance[i], 1] > 0.0  # a straight walk along x: the left footholds at y = +w/2
    np.testing.assert_array_equal(left, support[i] == gait.SUPPORT_LEFT)


@pytest.mark.slow
def test_the_frontier_gait_at_a_rounded_timing_keeps_its_cop_margin(talos):
    """The sweep's fastest CAM-aware gait at 0.6 s (0.4336 m), its double-support
    share given as 0.132 / 0.6 (one rounding step above 0.22, as a design's
    start computes it): a dense sample at the start of the second single
    support was labelled single support by its waypoint segment and double
    support by the phase table that placed the stance sole, which put the
    CoP on the first footstep's sole: a CoP margin of -0.32 m on a gait with
    6 cm. Support and stance now come from one segment index. Slow (the
    4-step plan's compile)."""
    st = gait.GaitStructure(n_steps=4, n_ss=16, n_ds=4, n_settle=4)
    p = gait.make_params(st, step_length=0.43359375, t_ss=0.468, t_ds=0.132, t_settle=0.6,
                         last_step_scale=0.0)
    d = optimize.Design(planner.planner_model(talos), st, ("step_duration", "ds_share"), "speed", "cam", 10, 8)
    o = d.outputs(jnp.array([0.6, 0.132 / 0.6]), optimize.theta_of(p))
    assert bool(o.derivative_ok)
    assert 0.05 < float(o.hard.cop) < 0.07 and 0.05 < float(o.margins.cop) <= float(o.hard.cop)


def test_sole_clearance_is_the_lowest_corner_over_each_swing_above_its_floor():
    """validate.sole_clearance against brute force: the four corners of each
    sole (its rectangle in the sole frame, randomly tilted and raised per
    sample), the lowest of the swinging sole's over the samples from its
    lift-off to its touch-down, above the lower of the step's footholds
    (steps up and down)."""
    from types import SimpleNamespace

    from jaxcam import validate
    from jaxcam.rotations import euler_rotation

    st = gait.GaitStructure(n_steps=3, n_ss=6, n_ds=2, n_settle=2)
    p = gait.make_params(st, step_length=0.3, step_height=[0.1, -0.05, 0.0], t_ss=0.6, t_ds=0.2, t_settle=0.5)
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, float(gait.waypoint_times(p, st)[-1]), 400)
    N = t.size
    pos = rng.uniform(-0.2, 0.3, size=(N, 2, 3))
    rpy = rng.uniform(-0.4, 0.4, size=(N, 2, 3))
    rot = np.asarray(jnp.vectorize(euler_rotation, signature="(3)->(3,3)")(jnp.asarray(rpy)))
    half = np.array([[0.11, 0.07], [0.10, 0.065]])
    got = validate.sole_clearance(SimpleNamespace(sole_half=jnp.asarray(half)), p, st,
                                  SimpleNamespace(t=jnp.asarray(t)),
                                  SimpleNamespace(sole_pos=jnp.asarray(pos), sole_rot=jnp.asarray(rot)))
    lift, dur, right = (np.asarray(a) for a in planner.swing_phases(p, st))
    F = np.asarray(gait.footsteps(p, st).pos)
    for k in range(st.n_steps):
        s = int(right[k])
        inside = (t >= lift[k]) & (t <= lift[k] + dur[k])
        corners = [pos[inside, s] + a * half[s, 0] * rot[inside, s, :, 0] + b * half[s, 1] * rot[inside, s, :, 1]
                   for a in (-1, 1) for b in (-1, 1)]
        low = min(c[:, 2].min() for c in corners)
        np.testing.assert_allclose(float(got[k]), low - min(F[k, 2], F[k + 2, 2]), atol=1e-14)


def test_a_run_is_out_of_reach_in_flight_where_its_first_unreached_sample_is():
    """validate.flight_unreached names where the IK first failed: at a
    waypoint from take-off to touch-down (the waypoints' failure decides,
    the dense motion then gave up from its start), else at a dense sample
    in a flight; a failure in stance is not one in flight, whatever fails
    after it (the dense IK gives up at its first failure)."""
    from types import SimpleNamespace

    from jaxcam import validate

    st = gait.GaitStructure(n_steps=3, n_ss=6, n_fl=3, n_settle=2, mode="run")
    p = gait.make_params(st, step_length=0.3, t_ss=0.25, t_flight=0.08, t_settle=0.5)
    t_w = gait.waypoint_times(p, st)
    times = validate.interval_times(t_w, 4)
    from jaxcam import dcm

    support = jnp.asarray(gait.support_of_segments(st))[dcm.segment_index(t_w, times)]
    flight = np.flatnonzero(np.asarray(support) == gait.SUPPORT_FLIGHT)
    stance = np.flatnonzero(np.isin(np.asarray(support), [gait.SUPPORT_LEFT, gait.SUPPORT_RIGHT]))
    free = np.flatnonzero(gait.waypoint_rules(st)[0] == gait.WAYPOINT_FREE)
    push = np.flatnonzero(gait.waypoint_rules(st)[0] == gait.WAYPOINT_PUSH)
    n_w, N = t_w.shape[0], times.shape[0]

    def failing_from(n, i):  # the IK gives up at i: i and everything after it unreached
        return jnp.asarray(np.arange(n) < i)

    def case(w_fail=None, d_fail=None):
        m = SimpleNamespace(support=support, ik_converged=failing_from(N, N if d_fail is None else d_fail))
        return bool(validate.flight_unreached(st, m, failing_from(n_w, n_w if w_fail is None else w_fail)))

    assert not case()
    assert case(d_fail=flight[3])
    assert not case(d_fail=stance[stance > flight[0]][0])  # later flights unreached too
    assert case(w_fail=free[-1], d_fail=0)  # the last touch-down
    assert not case(w_fail=push[2], d_fail=0)
    assert not case(w_fail=0, d_fail=flight[0])  # the waypoints' failure decides
