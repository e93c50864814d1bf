import jax
import numpy as np
import pytest

import jaxcam

jax.config.update("jax_enable_x64", True)

# Under pytest-xdist (`-n auto --dist loadgroup`, the README's test command)
# each test file runs on one worker, so its module fixtures compile once; the
# files that share the session fixture `straight` (a sweep) share a worker too.
XDIST_GROUPS = {"test_validate_mjx": "test_sweep"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        stem = item.path.stem
        item.add_marker(pytest.mark.xdist_group(XDIST_GROUPS.get(stem, stem)))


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
