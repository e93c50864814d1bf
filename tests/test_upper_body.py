"""The upper body holds the momentum (jaxcam.upper_body): MuJoCo C's momentum
and inverse dynamics of the motion in flight and stance, line 22's reference,
the switch, vmap against a loop, traced settings."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxcam import dcm, gait, planner, upper_body as ub, validate
from jaxcam.rotations import euler_of, quat_to_mat

RUN = gait.GaitStructure(n_steps=3, n_ss=10, n_fl=4, n_settle=4, mode="run")
PER_INTERVAL = 4


def run_params(step_length=0.2):
    return gait.make_params(RUN, step_length=step_length, last_step_scale=0.5, t_ss=0.3, t_flight=0.06,
                            t_settle=0.6, com_height=0.78, step_width=0.2, swing_height=0.05)


@pytest.fixture(scope="module")
def run_motion(talos):
    """A short run's iteration 0 (3 steps of 0.2 m, 0.3 s stances, 0.06 s
    flights) and its dense motion, the upper body held and moving."""
    fixed = planner.planner_model(talos, structured=False)
    moving = planner.planner_model(talos, structured=False, upper_body="momentum")
    p = run_params()
    cp = jax.jit(lambda p: planner.plan_cam(fixed, p, RUN, method="baseline"))(p)
    times = validate.interval_times(cp.plan.t, PER_INTERVAL)
    um = moving.upper.model
    motion = jax.jit(lambda s, p, plan, W: ub.momentum_motion(um, s, p, RUN, plan, W, times))
    ms = motion(ub.UpperBodySettings(), p, cp.plan, cp.W)
    mf = jax.jit(lambda p, cp: validate.dense_motion(fixed, p, RUN, cp, times))(p, cp)
    mm = jax.jit(lambda p, cp: validate.dense_motion(moving, p, RUN, cp, times))(p, cp)
    return dict(fixed=fixed, moving=moving, p=p, cp=cp, times=times, motion=motion, ms=ms, mf=mf, mm=mm)


def _mj_cam(robot, qpos, qvel):
    """(N, 3) the CAM about the CoM by MuJoCo C (mj_subtreeVel's subtree_angmom of the root)."""
    m, d = robot.mj_model, mujoco.MjData(robot.mj_model)
    out = []
    for q, v in zip(np.asarray(qpos), np.asarray(qvel)):
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        mujoco.mj_subtreeVel(m, d)
        out.append(d.subtree_angmom[1].copy())
    return np.asarray(out)


def _flights(st, plan, times):
    """The dense samples of each flight, one index array per flight (its segments joined)."""
    seg = np.asarray(dcm.segment_index(plan.t, times))
    fl = np.asarray(gait.support_of_segments(st))[seg] == gait.SUPPORT_FLIGHT
    edges = np.flatnonzero(np.diff(np.concatenate([[0], fl.astype(int), [0]])))
    return [np.arange(a, b) for a, b in zip(edges[::2], edges[1::2])]


def test_in_flight_the_whole_body_cam_is_constant_by_mujoco(run_motion, talos):
    """Between take-off and touch-down no contact acts, so the CAM about the
    CoM is conserved: MuJoCo C's (mj_subtreeVel) equals the motion's A_l q_dot
    to 1e-10 and stays constant within each flight to 1e-9 kg m^2/s, where
    the legs alone (the upper body held) change it by kg m^2/s."""
    r = run_motion
    mm, mf = r["mm"], r["mf"]
    flights = _flights(RUN, r["cp"].plan, r["times"])
    assert len(flights) == RUN.n_steps - 1
    for k in flights:
        L = _mj_cam(talos, mm.qpos[k], mm.qvel[k])
        np.testing.assert_allclose(L, np.asarray(mm.cam)[k], atol=1e-10)
        assert np.ptp(L, axis=0).max() < 1e-9, np.ptp(L, axis=0)
        L_fixed = _mj_cam(talos, mf.qpos[k], mf.qvel[k])
        assert np.ptp(L_fixed, axis=0).max() > 0.5, np.ptp(L_fixed, axis=0)  # what the upper body swings back
    assert np.abs(np.asarray(mm.cam_rate)[np.concatenate(flights)]).max() < 1e-9


def test_in_flight_the_motion_needs_no_external_wrench_by_mj_inverse(run_motion, talos):
    """The flight is free flight: MuJoCo C's inverse dynamics (mj_inverse,
    constraints off) of the planned q, q_dot, q_ddot needs no force and no
    moment on the floating base (the CoM ballistic, the CAM rate zero), to
    1e-6 of the robot's weight; the upper body held needs tens of N m."""
    r = run_motion
    m, d = talos.mj_model, mujoco.MjData(talos.mj_model)
    weight = float(talos.mass) * gait.GRAVITY
    flags = m.opt.disableflags
    m.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    try:
        def base_rows(motion, k):
            d.qpos[:], d.qvel[:], d.qacc[:] = (np.asarray(a[k]) for a in (motion.qpos, motion.qvel, motion.qacc))
            mujoco.mj_inverse(m, d)
            return d.qfrc_inverse[:6].copy()

        samples = np.concatenate(_flights(RUN, r["cp"].plan, r["times"]))
        moving = np.array([base_rows(r["mm"], k) for k in samples])
        held = np.array([base_rows(r["mf"], k) for k in samples])
    finally:
        m.opt.disableflags = flags
    assert np.abs(moving).max() < 1e-6 * weight, np.abs(moving).max(axis=0)
    assert np.abs(held[:, 3:]).max() > 10.0


def test_in_contact_the_cam_follows_line_22s_reference_within_what_the_contact_supplies(run_motion, talos):
    """In contact the vertical CAM (MuJoCo C's) is zero to 1e-10, where the
    upper body held leaves the legs' yaw momentum. x and y follow line 22's
    reference (the legs' CAM with Section III's upper body) where the
    contact can supply its rate: within 0.05 kg m^2/s while the held upper
    body's CoP stays within ``cop_radius`` of the desired one. Where it
    cannot (the force vanishes at take-off and touch-down) the upper body
    holds the rest: the CoP of eq. (6) stays within 6 cm of the desired CoP
    at every loaded sample, where the upper body held puts it metres away.
    After a touch-down the flight's difference returns within the stance,
    and the base that the flights pitched turns back upright. The CAM rate
    is the derivative of the CAM along the samples (central differences)."""
    r = run_motion
    ms, mm, mf = r["ms"], r["mm"], r["mf"]
    t = np.asarray(r["times"])
    flights = _flights(RUN, r["cp"].plan, r["times"])
    L = _mj_cam(talos, mm.qpos, mm.qvel)
    np.testing.assert_allclose(L, np.asarray(ms.cam), atol=1e-10)
    contact = np.ones(t.size, bool)
    contact[np.concatenate(flights)] = False
    assert np.abs(L[:, 2]).max() < 1e-10 and np.abs(np.asarray(mf.cam)[contact, 2]).max() > 0.3
    loaded = contact & (talos.mass * (np.asarray(mm.com_acc)[:, 2] + gait.GRAVITY) > 1e-3)
    cop_err = lambda m: np.linalg.norm(np.asarray(m.cop)[:, :2] - np.asarray(m.cop_ref)[:, :2], axis=1)  # noqa: E731
    assert cop_err(mm)[loaded].max() < 0.06 and cop_err(mf)[loaded].max() > 1.0, (cop_err(mm)[loaded].max(),)
    gap = np.linalg.norm(L[:, :2] - np.asarray(ms.cam_fixed)[:, :2], axis=1)
    inside = np.arange(np.argmax(cop_err(mf) > ub.UpperBodySettings().cop_radius))  # the held CoP in the disc
    assert inside.size > t.size // 8 and gap[inside].max() < 0.05, gap[inside].max()
    after = np.arange(flights[0][-1] + 1, flights[1][0])  # the stance between the flights
    assert gap[after].max() > 2.0 and gap[after].min() < 0.2 * gap[after].max(), (gap[after].max(), gap[after].min())
    pitch = np.asarray(euler_of(jax.vmap(quat_to_mat)(mm.qpos[:, 3:7])))[:, 1]
    assert np.abs(pitch).max() > np.radians(1.0) and abs(pitch[-1]) < 0.25 * np.abs(pitch).max(), np.degrees(pitch[-1])
    # the rates: central differences within each segment (the rates jump at the phase changes)
    seg = np.asarray(dcm.segment_index(r["cp"].plan.t, r["times"]))
    i = np.flatnonzero((seg[:-2] == seg[1:-1]) & (seg[2:] == seg[1:-1])) + 1
    dt = (t[i + 1] - t[i - 1])[:, None]
    Ld_fd = (np.asarray(mm.cam)[i + 1] - np.asarray(mm.cam)[i - 1]) / dt
    err = np.abs(Ld_fd - np.asarray(mm.cam_rate)[i])
    assert np.median(err) < 0.01 * np.abs(np.asarray(mm.cam_rate)[i]).max(), np.median(err)


def test_the_switch_leaves_algorithm_1_and_holds_the_upper_body_when_off(run_motion, talos):
    """``upper_body`` changes the dense motion only: Algorithm 1 plans the
    same, bit for bit, with either model. Off (``fixed``, the default) the
    base keeps Section III's roll and pitch and q_f its nominal posture at
    rest; on, the arms and torso move and the base pitches."""
    r = run_motion
    p = r["p"]
    cp_m = jax.jit(lambda p: planner.plan_cam(r["moving"], p, RUN, method="baseline"))(p)
    for a, b in zip(jax.tree_util.tree_leaves(r["cp"]), jax.tree_util.tree_leaves(cp_m)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    spec = r["moving"].upper.model.spec
    fq, fv = np.asarray(spec.posture_qpos), np.asarray(spec.posture_dof)
    mf, mm = r["mf"], r["mm"]
    nominal = np.broadcast_to(talos.q_nominal[fq], (mf.t.size, fq.size))
    np.testing.assert_array_equal(np.asarray(mf.qpos)[:, fq], nominal)
    assert np.all(np.asarray(mf.qvel)[:, fv] == 0.0) and np.all(np.asarray(mf.qacc)[:, fv] == 0.0)
    quat = np.asarray(mf.qpos)[:, 3:7]
    np.testing.assert_allclose(quat[:, 1:3], 0.0, atol=1e-9)  # yaw only: no roll, no pitch (straight run)
    assert np.abs(np.asarray(mm.qvel)[:, fv]).max() > 0.5
    assert np.abs(np.asarray(mm.qpos)[:, 3:7][:, 1:3]).max() > 1e-3
    with pytest.raises(ValueError, match="upper_body 'arms'"):
        planner.planner_model(talos, upper_body="arms")


def test_vmap_equals_loop_and_new_settings_do_not_recompile(run_motion):
    """Batched equals looped (two step lengths); new values of the traced
    settings reuse the compiled program and change the motion."""
    r = run_motion
    um = r["moving"].upper.model
    ps = [run_params(0.2), run_params(0.16)]
    plans = [jax.jit(lambda p: dcm.plan_dcm(p, RUN))(p) for p in ps]
    Ws = [planner.default_swing_waypoints(p, RUN) for p in ps]
    stack = lambda *a: jnp.stack(a)  # noqa: E731
    pb, planb, Wb = (jax.tree_util.tree_map(stack, *x) for x in (ps, plans, Ws))
    s = ub.UpperBodySettings()
    times = r["times"]
    batched = jax.jit(jax.vmap(lambda p, plan, W: ub.momentum_motion(um, s, p, RUN, plan, W, times)))(pb, planb, Wb)
    for i in range(2):
        one = r["motion"](s, ps[i], plans[i], Ws[i])
        for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(batched)):
            np.testing.assert_allclose(np.asarray(b)[i], np.asarray(a), rtol=1e-9, atol=1e-9)
    f = r["motion"]
    n0 = f._cache_size()
    other = f(s._replace(base_weight=5.0, kp=50.0), ps[0], plans[0], Ws[0])
    assert f._cache_size() == n0
    assert np.abs(np.asarray(other.q) - np.asarray(r["motion"](s, ps[0], plans[0], Ws[0]).q)).max() > 1e-3


@pytest.mark.parametrize("field,value", [("base_weight", 0.0), ("kp", -1.0), ("cam_gain", float("nan")),
                                         ("kd", np.ones(2)), ("kd", 0.0), ("cop_weight", 0.0), ("cop_radius", -0.1)])
def test_bad_settings_are_refused_with_the_field_named(field, value):
    with pytest.raises(ValueError, match=f"UpperBodySettings.{field}"):
        ub.check_settings(ub.UpperBodySettings()._replace(**{field: value}))
    assert ub.check_settings(ub.UpperBodySettings()) == ub.UpperBodySettings()
