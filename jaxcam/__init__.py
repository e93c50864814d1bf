"""jaxcam: CAM-aware 3D-DCM planning (Schuller et al., RA-L 2026) in JAX.

jaxcam works in float64: importing it enables ``jax_enable_x64``. Importing
it also switches on the persistent compilation cache (:mod:`jaxcam.cache`).
"""

import os

# XLA:CPU (jaxlib 0.10.2) can deadlock on two cores: its concurrency-optimised
# scheduler runs independent batched LAPACK calls (LU of the task Jacobians)
# side by side on the intra-op pool, and each waits inside a pool worker for
# batch tasks queued to that same pool (gdb: jax::ParallelBatchMap in
# LuDecomposition, every worker parked). The flag must be set before the CPU
# backend starts, hence here, before anything runs.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxcam import cache as _cache  # noqa: E402

CACHE_DIR = _cache.configure()  # the persistent compilation cache (jaxcam.cache; JAXCAM_CACHE_DIR=off: none)

from jaxcam.robot import Robot, RobotConfigError, builtin_robot_names, load_robot  # noqa: E402
from jaxcam import centroidal as _centroidal  # noqa: E402

__version__ = "0.1.0"


def centroidal_momentum_matrix(robot, qpos):
    """A_G (6, nv) at qpos (MuJoCo layout): linear rows, then the angular rows A_l.

    ``robot`` is a :class:`Robot` (or its ``.kin`` tree). Jitted; vmap it over
    a leading batch axis of qpos with ``jax.vmap``.
    """
    tree = robot.kin if isinstance(robot, Robot) else robot
    return _cmm_jit(tree, qpos)


_cmm_jit = jax.jit(_centroidal.centroidal_momentum_matrix)

__all__ = ["Robot", "RobotConfigError", "builtin_robot_names", "centroidal_momentum_matrix", "load_robot"]
