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
