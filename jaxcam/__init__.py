"""jaxcam: CAM-aware 3D-DCM planning (Schuller et al., RA-L 2026) in JAX.

jaxcam works in float64: importing it enables ``jax_enable_x64``.
"""

import jax

jax.config.update("jax_enable_x64", True)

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
