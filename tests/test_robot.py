"""The robot loader: built-in robots, user YAMLs, and clear refusals."""

import copy

import mujoco
import numpy as np
import pytest
import yaml

import jaxcam
from jaxcam.robot import ROBOT_CONFIG_DIR, RobotConfigError, example_robot_data_dir, robot_from_config


def _talos_cfg():
    return yaml.safe_load((ROBOT_CONFIG_DIR / "talos.yaml").read_text())


def test_builtin_robots(talos, g1):
    assert talos.nq == 39 and talos.nv == 38
    # the URDF totals; the model is its own MJCF, whose writer keeps 6
    # significant digits per body (|error| <= 5e-7 x the mass)
    assert abs(talos.mass - 90.272192) <= 5e-7 * 90.272192
    assert g1.nq == 36 and g1.nv == 35
    assert abs(g1.mass - 33.341142) <= 5e-7 * 33.341142
    for r in (talos, g1):
        assert r.leg_qpos_idx.shape == (2, 6)
        assert r.mj_model.nu == r.nv - 6  # one motor per hinge
        assert np.all(np.isfinite(r.qvel_max[6:])) and np.all(r.qvel_max[6:] > 0)
        assert np.all(np.isinf(r.qvel_max[:6]))


def test_the_model_is_exactly_its_xml(robot):
    """plan.npz and MJX load robot.to_xml(): it must compile to the very model the planner used."""
    m2 = mujoco.MjModel.from_xml_string(robot.to_xml())
    m = robot.mj_model
    for f in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos", "body_quat", "jnt_axis", "jnt_pos",
              "dof_armature", "site_pos", "geom_size", "qpos0"):
        np.testing.assert_array_equal(getattr(m2, f), getattr(m, f), err_msg=f)


def test_nominal_posture_stands_on_the_floor(robot):
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.q_nominal
    mujoco.mj_kinematics(m, d)
    for f in robot.feet:
        z = d.site_xpos[robot.site_id(f.site)][2]
        assert abs(z) < 1e-3, f"{f.side} sole at z = {z}"


def test_talos_half_sitting_from_srdf(talos):
    j = talos.mj_model.joint("leg_left_4_joint")
    assert talos.q_nominal[j.qposadr[0]] == pytest.approx(0.859395)


def test_self_contained_xml_round_trip(talos):
    m2 = mujoco.MjModel.from_xml_string(talos.to_xml())
    assert m2.nq == talos.nq and m2.nv == talos.nv and m2.nu == talos.mj_model.nu
    assert m2.body_subtreemass[1] == pytest.approx(talos.mass, rel=1e-6)  # to_xml rounds


def test_user_yaml_with_a_path(tmp_path):
    cfg = _talos_cfg()
    src = example_robot_data_dir() / cfg["source"]["file"]
    cfg["source"] = {"file": str(src)}
    cfg["name"] = "my_talos"
    p = tmp_path / "my_talos.yaml"
    p.write_text(yaml.safe_dump(cfg))
    r = jaxcam.load_robot(p)
    assert r.name == "my_talos" and r.nv == 38


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c["feet"]["left"].__setitem__("body", "no_such_link"), "feet.left.body: the model has no body 'no_such_link'"),
        (lambda c: c.__setitem__("root_body", "nowhere"), "root_body: the model has no body 'nowhere'"),
        (lambda c: c["legs"]["right"].pop(), "legs.right: a leg needs exactly 6 joints, got 5"),
        (lambda c: c["legs"]["left"].__setitem__(0, "leg_left_9_joint"), "legs.left: the model has no joint 'leg_left_9_joint'"),
        (lambda c: c["feet"]["right"].__setitem__("sole_half_size", [0.1, 0.0]), "feet.right.sole_half_size"),
        (lambda c: c["feet"]["right"].__setitem__("sole_half_size", [-0.1, 0.05]), "must be > 0"),
        (lambda c: c["limits"].__setitem__("acceleration_default", 0), "limits.acceleration_default: 0.0 must be > 0"),
        (lambda c: c["limits"].__setitem__("velocity", {"bogus_joint": 3}), "limits.velocity: the model has no joint 'bogus_joint'"),
        (lambda c: c.pop("feet"), "feet: missing"),
        (lambda c: c["source"].__setitem__("file", "nope.urdf"), "source.file"),
    ],
)
def test_bad_descriptions_are_refused(edit, message):
    cfg = copy.deepcopy(_talos_cfg())
    edit(cfg)
    with pytest.raises(RobotConfigError) as e:
        robot_from_config(cfg)
    assert message in str(e.value)


def test_unknown_robot_name():
    with pytest.raises(RobotConfigError, match="no built-in robot"):
        jaxcam.load_robot("atlas")


def test_cli_robots_lists_talos_and_g1(capsys):
    from jaxcam.cli import main

    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    assert "talos: 90.272 kg, nq 39, nv 38" in out
    assert "g1: 33.341 kg, nq 36, nv 35" in out
    assert "leg_left_4_joint" in out
