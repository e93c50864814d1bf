"""End to end on a small Talos walk: dense 1 kHz validation, plan.npz, the CLI."""

import json

import mujoco
import numpy as np
import pytest

from jaxcam import cli, gait, pipeline

SETS = ["n_steps=2", "n_settle=6", "t_settle=0.6"]  # the paper flat walk (35 ms waypoints), 2 steps


@pytest.fixture(scope="module")
def small_gait():
    st, p, _ = gait.load_gait("configs/gaits/paper_flat_walk.yaml", cli.parse_sets(SETS))
    return st, p


def test_dense_cop_error_baseline_against_cam_aware(talos, small_gait):
    """At 1 kHz over single support: the CAM-aware plan's CoP error against the
    baseline's, which is its iteration 0 (no offsets, the Section III swing;
    pipeline.per_iteration_cop, Figs. 3 and 4, also what `jaxcam plan --plot`
    draws, so this compile serves the CLI test too)."""
    st, p = small_gait
    cam = pipeline.run_plan(talos, st, p, method="cam", max_iter=4)
    per = pipeline.per_iteration_cop(talos, st, p, cam)["cop_err_mean_per_iteration"]
    c = cam.metrics
    for k, ax in enumerate("xy"):
        assert c[f"cop_err_mean_{ax}"] < 1e-3  # below 1 mm over single support, at 1 kHz
        assert per[0, k] > 3 * c[f"cop_err_mean_{ax}"]  # the baseline's several times larger
    assert c["ik_converged"] and c["ik_residual_max"] < 1e-8
    assert c["cop_margin_min"] > 0.0  # the multi-body CoP stays on the stance sole
    assert 0.0 < c["qdot_ratio_max"] < 1.0
    # the whole-body motion at 1 kHz is smooth: q_dot integrates to q
    m = cam.motion
    dq = np.diff(np.asarray(m.qpos[:, 7:]), axis=0) / 1e-3
    mid = 0.5 * (np.asarray(m.qvel[1:, 6:]) + np.asarray(m.qvel[:-1, 6:]))
    assert np.max(np.abs(dq - mid)) < 1e-3


def test_cli_plan_writes_npz_json_and_figures(tmp_path, capsys, talos):
    out = tmp_path / "plan.npz"
    # the same gait, method and max_iter as test_dense_cop_error_...: the compile is a cache hit
    rc = cli.main(["plan", "configs/gaits/paper_flat_walk.yaml", "--method", "cam", "--max-iter", "4", "--out",
                   str(out), "--json", "--plot", str(tmp_path / "fig")] + sum((["--set", s] for s in SETS), []))
    assert rc == 0
    metrics = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("cop_err_mean_x", "cop_err_mean_y", "cop_err_max_x", "cop_err_max_y", "qdot_ratio_max",
                "iterations", "converged", "plan_seconds"):
        assert key in metrics
    d = np.load(out)
    for key in ("model_xml", "t", "qpos", "support", "cop_ref", "com_ref", "ecmp_ref", "cam_ref", "waypoint_t",
                "ecmp_waypoints", "swing_waypoints", "delta_ecmp_norm"):
        assert key in d.files, key
    n = d["t"].shape[0]
    assert d["qpos"].shape == (n, talos.nq) and d["support"].shape == (n,)
    assert np.allclose(np.diff(d["t"]), 1e-3)
    assert d["delta_ecmp_norm"].shape == (metrics["iterations"],)
    # the model in the file is the model used: MuJoCo loads it and puts the soles where the plan says
    model = mujoco.MjModel.from_xml_string(str(d["model_xml"]))
    data = mujoco.MjData(model)
    data.qpos[:] = d["qpos"][n // 2]
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    np.testing.assert_allclose(data.subtree_com[0], d["com_ref"][n // 2], atol=1e-5)  # to_xml rounds numbers
    assert (tmp_path / "fig" / "plan.png").exists() and (tmp_path / "fig" / "plan.svg").exists()


def test_cli_plan_refuses_bad_input(capsys):
    assert cli.main(["plan", "configs/gaits/paper_flat_walk.yaml", "--method", "magic"]) == 2
    assert "method" in capsys.readouterr().err
    assert cli.main(["plan", "configs/gaits/paper_flat_walk.yaml", "--set", "t_ss=-1"]) == 2
    assert "t_ss" in capsys.readouterr().err
