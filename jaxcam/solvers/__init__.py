"""jaxcam's own solvers, in a functional jaxopt-like style (no optax, no jaxopt).

* :mod:`jaxcam.solvers.admm`: OSQP-style ADMM for dense convex QPs (the swing-leg QP, eq. 21).
* :mod:`jaxcam.solvers.ik`: damped Gauss-Newton (Levenberg-Marquardt) inverse kinematics (eq. 17).
* :mod:`jaxcam.solvers.fixed_point`: the batched fixed-point driver of Algorithm 1.
* :mod:`jaxcam.solvers.implicit`: the one implicit-differentiation entry point they all use.
* :mod:`jaxcam.solvers.box`: an augmented Lagrangian with projected quasi-Newton steps on a box
  (gait design, :mod:`jaxcam.optimize`).

All are single-instance functions with status codes instead of exceptions;
vmap them (or ``lax.map`` in chunks) at the sweep layer.
"""

from jaxcam.solvers.admm import ADMM, QP, ADMMSettings, QPSolution, Status

__all__ = ["ADMM", "QP", "ADMMSettings", "QPSolution", "Status"]
