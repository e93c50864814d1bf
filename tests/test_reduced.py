"""The planner's reduced model (q_f locked at nominal) against MuJoCo C on the full model."""

import mujoco
import numpy as np
import pytest

import jaxcam
from conftest import random_state
from jaxcam import kinematics as kin
from jaxcam.reduced import reduced_model


@pytest.fixture(scope="module", params=["talos", "g1"])
def pair(request, talos, g1):
    full = {"talos": talos, "g1": g1}[request.param]
    return full, reduced_model(full)


def test_reduced_model_keeps_the_legs_and_the_mass(pair):
    full, red = pair
    r = red.robot
    assert r.nv == 18 and r.nq == 19 and r.free_joints == ()
    assert r.mass == pytest.approx(full.mass, rel=1e-14)
    assert r.mj_model.nbody < full.mj_model.nbody  # the locked bodies are fused
    np.testing.assert_array_equal(r.q_nominal, full.q_nominal[red.qpos_idx])
    for side in range(2):  # the same joints, limits carried over
        np.testing.assert_array_equal(red.dof_idx[r.leg_dof_idx[side]], full.leg_dof_idx[side])
        np.testing.assert_array_equal(r.qvel_max[r.leg_dof_idx[side]], full.qvel_max[full.leg_dof_idx[side]])


def test_reduced_kinematics_and_cam_equal_the_full_model(pair):
    """Our JAX kinematics and CMM on the reduced tree against mj_kinematics /
    mj_subtreeVel on the full model with q_f at nominal and q_f_dot = 0."""
    full, red = pair
    r = red.robot
    m, d = full.mj_model, mujoco.MjData(full.mj_model)
    sites_full = [full.site_id(f"{s}_sole") for s in ("left", "right")]
    sites_red = [r.site_id(f"{s}_sole") for s in ("left", "right")]
    rng = np.random.default_rng(3)
    for _ in range(4):
        q, v = random_state(r, rng)
        d.qpos[:] = full.q_nominal
        d.qpos[red.qpos_idx] = q
        d.qvel[:] = 0.0
        d.qvel[red.dof_idx] = v
        mujoco.mj_forward(m, d)
        mujoco.mj_subtreeVel(m, d)
        fr = kin.forward_kinematics(r.kin, q)
        for sf, sr in zip(sites_full, sites_red):
            np.testing.assert_allclose(fr.site_xpos[sr], d.site_xpos[sf], atol=1e-12)
            np.testing.assert_allclose(fr.site_xmat[sr].reshape(-1), d.site_xmat[sf], atol=1e-12)
        A_G = np.asarray(jaxcam.centroidal_momentum_matrix(r, q))
        np.testing.assert_allclose(A_G[3:] @ v, d.subtree_angmom[1], atol=1e-10)
        np.testing.assert_allclose(A_G[:3] @ v, full.mass * d.subtree_linvel[0], atol=1e-10)
        np.testing.assert_allclose(kin.center_of_mass(r.kin, fr), d.subtree_com[0], atol=1e-12)
