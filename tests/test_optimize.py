"""Gait design by gradient (jaxcam.optimize, `jaxcam optimize`): the design's
map from its variables to the gait and the planner's weights, its checks at
the boundary, and (slow) a design run on the short walk, confirmed by the
sweep's hard checks."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxcam import cli, gait, optimize, planner

ST = gait.GaitStructure(n_steps=2, n_ss=12, n_ds=4, n_settle=6)
P = gait.make_params(ST, step_length=0.2, t_ss=0.7, t_ds=0.2, t_settle=0.6, com_height=0.82)


@pytest.fixture(scope="module")
def model(talos):
    return planner.planner_model(talos)


def test_design_variables_map_to_the_gait_and_the_qp_weights_and_back(model):
    d = optimize.Design(model, ST, ("step_length", "step_duration", "ds_share", "com_height", "Q1", "Q3"))
    theta = optimize.theta_of(P)
    x0 = d.start(P)
    np.testing.assert_allclose(x0, [0.2, 0.9, 0.2 / 0.9, 0.82, 1.0, 1.0], rtol=1e-15)
    p, s = d.gait_and_settings(jnp.asarray(x0), theta)
    for k in ("step_length", "t_ss", "t_ds", "com_height", "swing_height"):
        np.testing.assert_allclose(getattr(p, k), getattr(P, k), rtol=1e-14, err_msg=k)
    p, s = d.gait_and_settings(jnp.array([0.3, 0.8, 0.25, 0.8, 2.0, 0.5]), theta)
    np.testing.assert_allclose([p.t_ss, p.t_ds], [0.6, 0.2], rtol=1e-14)
    np.testing.assert_allclose(p.step_length, [0.3, 0.3])
    w0 = planner.PlannerSettings().weights
    np.testing.assert_allclose(s.weights.Q1, 2.0 * np.asarray(w0.Q1))
    np.testing.assert_allclose(s.weights.Q3, 0.5 * np.asarray(w0.Q3))
    np.testing.assert_allclose(s.weights.Q2, np.asarray(w0.Q2))
    assert float(optimize.objectives.speed(p)) == pytest.approx(0.3 / 0.8)


@pytest.mark.parametrize("kwargs, match", [
    (dict(vary=("stride",)), "'stride' is not a design variable"),
    (dict(vary=()), "at least one"),
    (dict(vary=("com_height", "com_height")), "twice"),
    (dict(vary=("t_ss", "ds_share")), "together"),
    (dict(vary=("com_height",), objective="fast"), "objective"),
    (dict(vary=("com_height",), method="best"), "method"),
])
def test_bad_designs_are_refused_with_the_field(model, kwargs, match):
    with pytest.raises(ValueError, match=match):
        optimize.Design(model, ST, **kwargs)


def test_bounds_default_per_variable_and_are_checked(model):
    d = optimize.Design(model, ST, ("step_length", "com_height"))
    lo, hi = optimize.bounds(d, {"step_length": (0.2, 0.6)})
    np.testing.assert_array_equal(lo, [0.2, optimize.VARIABLES["com_height"][0]])
    np.testing.assert_array_equal(hi, [0.6, optimize.VARIABLES["com_height"][1]])
    with pytest.raises(ValueError, match="'t_ss' is not varied"):
        optimize.bounds(d, {"t_ss": (0.5, 0.9)})
    with pytest.raises(ValueError, match=r"step_length = \[0.6, 0.2\]"):
        optimize.bounds(d, {"step_length": (0.6, 0.2)})


@pytest.mark.parametrize("extra, match", [
    (["--vary", "stride"], "not a design variable"),
    (["--vary", "step_length", "--bounds", "step_length=0.2"], "expected key=lo:hi"),
    (["--vary", "step_length", "--objective", "fast"], "objective"),
    (["--vary", "step_length", "--max-evals", "0"], "--max-evals"),
    (["--vary", "step_length", "--set", "t_ss=-1"], "t_ss"),
])
def test_cli_refuses_bad_arguments_before_planning(extra, match, capsys):
    assert cli.main(["optimize", "configs/gaits/sweep_walk.yaml", *extra]) == 2
    assert match in capsys.readouterr().err


@pytest.mark.slow
def test_a_faster_short_walk_is_found_and_its_answer_passes_the_hard_check(model, talos):
    """Maximise the speed over the step length and the CoM height at t_ss 0.7 s,
    t_ds 0.2 s. The start (0.2 m, 0.22 m/s) has margin everywhere. The search
    lowers the CoM and lengthens the step, past a kink of the joint
    acceleration margin, to the IK's reach (measured in the CLI: after 95
    evaluations it ends STALLED at the edge of reach, 0.4733 m at a CoM
    height of 0.745 m, 0.526 m/s; this test's default budget is 60). Its answer (optimize.answer: the last point, or the
    best feasible one of a run cut short) meets every margin and passes the
    sweep's hard check. A second run from another start with other settings
    uses the same executable (no compile). Slow (the optimizer's compile,
    about 5 min): `pytest -m slow`."""
    d = optimize.Design(model, ST, ("step_length", "com_height"))
    lo, hi = optimize.bounds(d, {"step_length": (0.2, 0.6)})
    theta = optimize.theta_of(P)
    r, _ = optimize.optimize(d, lo, hi, d.start(P), theta)
    assert int(r.status) in (optimize.BoxStatus.SOLVED, optimize.BoxStatus.STALLED, optimize.BoxStatus.MAX_ITER)
    assert bool(r.start_feasible)
    x, which = optimize.answer(r)
    assert which in ("last", "best_feasible")
    p, _ = d.gait_and_settings(jnp.asarray(x), theta)
    assert float(optimize.objectives.speed(p)) > 0.49  # m/s, from 0.22
    # every margin met: the last point's, or (x_feasible) each margin at least the back-off
    assert float(r.violation) == 0.0 if which == "last" else (bool(r.feasible_found) and -float(r.f_feasible) > 0.49)
    assert optimize.hard_check(talos, d, x, theta)["reason"] == "feasible"
    again, times = optimize.optimize(d, lo, hi, d.start(P) + np.array([0.05, 0.0]), theta,
                                     optimize.BoxSettings(max_evals=2))
    assert times["compile_seconds"] < 1.0 and int(again.evaluations) == 2
    assert len(d.__dict__["_executables"]) == 2  # the optimizer's and the hard check's
