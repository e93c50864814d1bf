"""MJX rollouts (jaxcam.rollout) against MuJoCo C and physical laws.

Oracles: MuJoCo C's mj_forward + mj_contactForce for the decoded contact
forces, forward dynamics (mj_forward with the wrenches applied) for the
inverse-dynamics feed-forward, statics (sum of vertical forces = m g, CoP =
CoM ground projection) for a standing rollout, and the unbatched rollout for
the batched one.
"""

import copy
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from jaxcam import rollout as ro

N_STAND = 750  # 1.5 s at dt = 2 ms


@pytest.fixture(scope="module")
def rm(talos):
    return ro.rollout_model(talos.mj_model, talos.leg_dof_idx, dt=0.002)


@pytest.fixture(scope="module")
def stands(talos, rm):
    """Two standing references (nominal, arms moved) and their single rollouts."""
    q2 = talos.q_nominal.copy()
    arm = [talos.mj_model.joint(n).qposadr[0] for n in ("arm_left_4_joint", "arm_right_1_joint")]
    q2[arm] += (-0.3, 0.2)
    refs = [ro.standing_reference(rm, talos.q_nominal, N_STAND), ro.standing_reference(rm, q2, N_STAND)]
    single = jax.jit(functools.partial(ro.rollout, rm))
    s = ro.RolloutSettings()
    logs = [jax.device_get(single(s, r)) for r in refs]
    return refs, logs


def test_standing_rollout_stays_up_with_cop_at_com_projection_and_weight(rm, stands):
    refs, logs = stands
    for ref, log in zip(refs, logs):
        met = ro.rollout_metrics(rm, ro.RolloutSettings(), ref, log)
        assert bool(met["mjx_ok"]) and not bool(met["mjx_fell"])
        late = slice(N_STAND - 250, None)  # the last 0.5 s, after the contacts settled
        # statics: the measured CoP is the CoM's ground projection ...
        d = np.linalg.norm(log.cop[late, :2] - log.com[late, :2], axis=1)
        assert d.max() < 2e-3, d.max()
        # ... and the floor carries the weight, upwards (the sign convention), no net friction
        weight = rm.mass * rm.gravity
        np.testing.assert_allclose(log.force[late, 2], weight, rtol=2e-3)
        assert np.abs(log.force[late, :2]).max() < 1e-2 * weight
        np.testing.assert_allclose(log.foot_fz[late].sum(axis=1), log.force[late, 2], rtol=1e-9)
        assert (log.foot_fz[late] > 0.3 * weight).all()  # both feet loaded
        assert np.all(~np.asarray(log.saturated))


def test_batched_rollout_equals_single_rollouts(rm, stands):
    refs, logs = stands
    fn = ro.batch_rollout_fn(rm)
    blog, bmet = jax.device_get(fn(ro.RolloutSettings(), ro.stack_references(refs)))
    for i, log in enumerate(logs):
        for name in ro.RolloutLog._fields:
            np.testing.assert_allclose(np.asarray(getattr(blog, name))[i], np.asarray(getattr(log, name)),
                                       rtol=1e-7, atol=1e-9, err_msg=name)
    # new numbers (gains, a different reference) do not recompile
    fn(ro.RolloutSettings(kp_leg=1400.0, kd=25.0), ro.stack_references(refs[::-1]))
    assert fn._cache_size() == 1


def test_contact_forces_match_mujoco_c(talos):
    """Decoded MJX contact forces (pyramidal cone) against mj_contactForce of
    MuJoCo C on the same state, both solvers run to convergence."""
    rm = ro.rollout_model(talos.mj_model, talos.leg_dof_idx, dt=0.002, solver_iterations=100, ls_iterations=50)
    m = rm.mj_model
    q = talos.q_nominal.copy()
    q[2] -= 0.002  # 2 mm into the floor
    v = np.zeros(m.nv)
    v[:3] = (0.05, -0.03, -0.02)  # sliding and pressing: friction and normal forces
    fwd = jax.jit(lambda q, v: ro.measured_cop(rm, mjx.forward(rm.mx, mjx.make_data(rm.mx).replace(qpos=q, qvel=v))))
    cop, force, foot_fz = jax.device_get(fwd(jnp.asarray(q), jnp.asarray(v)))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q, v
    mujoco.mj_forward(m, d)
    total, fz_foot, moment = np.zeros(3), np.zeros(2), np.zeros(2)
    for i in range(d.ncon):
        c = d.contact[i]
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, f6)
        fw = c.frame.reshape(3, 3).T @ f6[:3]  # contact frame -> world; force of geom1 (floor) on geom2 (sole)
        assert c.geom1 == 0 and c.geom2 in rm.sole_geoms
        total += fw
        fz_foot[list(rm.sole_geoms).index(c.geom2)] += fw[2]
        moment += fw[2] * c.pos[:2]
    np.testing.assert_allclose(force, total, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(foot_fz, fz_foot, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(cop[:2], moment / total[2], atol=1e-6)
    assert abs(total[0]) > 10.0  # the sliding state does load the friction rows


def test_feedforward_reproduces_the_motion_under_forward_dynamics(talos, rm):
    """tau_ff and the sole wrenches, applied in MuJoCo C's forward dynamics
    (contacts off), give back the reference acceleration (single and double support)."""
    m = copy.deepcopy(rm.mj_model)
    m.opt.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
                           | mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS | mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL)
    m.jnt_actfrclimited[:] = 0  # random accelerations need torques beyond the URDF efforts
    rng = np.random.default_rng(3)
    n = 3
    Q = np.repeat(talos.q_nominal[None], n, axis=0)
    Q[:, 7:] += rng.normal(0, 0.05, (n, m.nq - 7))
    V = rng.normal(0, 0.3, (n, m.nv))
    A = rng.normal(0, 2.0, (n, m.nv))
    for support in (0, 1, 2):
        S = np.full(n, support)
        tau, wrench, resid, soles = ro.feedforward(rm, Q, V, A, S)
        assert resid.max() < 1e-9
        for k in range(n):
            d = mujoco.MjData(m)
            d.qpos[:], d.qvel[:], d.ctrl[:] = Q[k], V[k], tau[k]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            for i in ro.SUPPORT_FEET[support]:
                body = m.site_bodyid[rm.sole_sites[i]]
                qf = np.zeros(m.nv)
                mujoco.mj_applyFT(m, d, wrench[k, i, :3], wrench[k, i, 3:], d.site_xpos[rm.sole_sites[i]], body, qf)
                d.qfrc_applied[:] += qf
            mujoco.mj_forward(m, d)
            np.testing.assert_allclose(d.qacc, A[k], atol=1e-7)
            np.testing.assert_allclose(soles[k], d.site_xpos[rm.sole_sites])
        if support:
            other = 1 - (support - 1)
            assert np.all(wrench[:, other] == 0.0)


def test_bad_inputs_are_refused(talos, rm):
    with pytest.raises(ValueError, match="dt"):
        ro.rollout_model(talos.mj_model, talos.leg_dof_idx, dt=0.02)
    t = np.arange(10) * 0.0015  # not on the 2 ms grid
    Z = np.zeros((10, rm.mj_model.nv))
    Q = np.repeat(talos.q_nominal[None], 10, axis=0)
    with pytest.raises(ValueError, match="grid"):
        ro.reference_from_motion(rm, t, Q, Z, Z, np.zeros(10, int), np.zeros((10, 3)), np.zeros((10, 3)), 20)
    with pytest.raises(ValueError, match="n_steps"):
        ro.reference_from_motion(rm, np.arange(10) * rm.dt, Q, Z, Z, np.zeros(10, int), np.zeros((10, 3)),
                                 np.zeros((10, 3)), 5)
