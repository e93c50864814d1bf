import jax
import numpy as np
import pytest

import jaxcam

jax.config.update("jax_enable_x64", True)

# Under pytest-xdist (`-n auto --dist loadgroup --no-loadscope-reorder`, the README's test command)
# each test file runs on one worker, so its module fixtures compile once; a
# long test with no fixture of its file's gets a group of its own. The groups
# go out longest first (the worker that finishes takes the next; xdist's own
# reorder, by test count, is off), so that two workers end together; the order
# is that of the measured cold durations (issue 19, session 18: test_validate_mjx, whose
# fixture runs the tiny sweep, first; test_sweep, which then loads its stored planners, last).
OWN_GROUP = {"test_vmap_equals_loop_and_forward_derivative_matches_finite_differences": "test_planner_vmap",
             "test_implicit_derivative_of_the_converged_cam_plan_matches_central_differences": "test_planner_implicit"}
LONGEST_FIRST = ["test_validate_mjx", "test_planner_implicit", "test_planner", "test_rollout", "test_pipeline",
                 "test_admm", "test_ik", "test_block_inverse", "test_dcm", "test_upper_body", "test_planner_vmap",
                 "test_kinematics",
                 "test_operators", "test_cache", "test_sweep"]


def pytest_collection_modifyitems(config, items):
    if not config.pluginmanager.hasplugin("xdist"):
        return
    group = {}
    for item in items:
        group[item] = OWN_GROUP.get(item.originalname, item.path.stem)
        item.add_marker(pytest.mark.xdist_group(group[item]))
    rank = {g: i for i, g in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda it: rank.get(group[it], len(rank)))  # stable: each file's own order kept


@pytest.fixture(scope="session")
def talos():
    return jaxcam.load_robot("talos")


@pytest.fixture(scope="session")
def g1():
    return jaxcam.load_robot("g1")


@pytest.fixture(scope="session", params=["talos", "g1"])
def robot(request):
    return request.getfixturevalue(request.param)


@pytest.fixture(scope="session")
def straight(tmp_path_factory):
    """The tiny sweep (tests/tiny_sweep.py) run once: (folder parent, config, summary, table rows).
    Tests that write into the folder work on a copy."""
    from tiny_sweep import write_sweep

    from jaxcam.sweep import load_sweep, read_table, run_sweep

    tmp = tmp_path_factory.mktemp("sweep")
    cfg = load_sweep(write_sweep(tmp, "tiny"))
    summary = run_sweep(cfg, tmp / "straight", progress=False)
    return tmp, cfg, summary, read_table(tmp / "straight" / "table.csv")


def random_state(robot, rng, spread=0.4):
    """A random (qpos, qvel): base anywhere, tilted; joints around nominal."""
    q = robot.q_nominal.copy()
    q[:3] = rng.uniform(-2.0, 2.0, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] += rng.normal(0.0, spread, robot.nq - 7)
    v = rng.normal(0.0, 1.0, robot.nv)
    return q, v


def pytest_configure(config):
    # tests/oracles is importable as `oracles` (test-only references)
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
