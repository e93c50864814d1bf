"""Rotation helpers in MuJoCo's conventions, written down once.

* Quaternions are (w, x, y, z), unit norm, Hamilton product, as in MuJoCo's
  ``qpos`` of a free joint and ``xquat``.
* Rotation matrices map body-frame vectors to the world frame
  (``x_world = R @ x_body``), as MuJoCo's ``xmat`` reshaped to (3, 3).
* ``so3_log`` returns the rotation vector (axis times angle), the
  SO(3) logarithm used by the IK orientation residuals.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def skew(v: jnp.ndarray) -> jnp.ndarray:
    """(3,) -> (3, 3) matrix with ``skew(a) @ b == cross(a, b)``."""
    x, y, z = v[0], v[1], v[2]
    zero = jnp.zeros_like(x)
    return jnp.array([[zero, -z, y], [z, zero, -x], [-y, x, zero]])


def quat_to_mat(q: jnp.ndarray) -> jnp.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation matrix (3, 3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_mul(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def axis_angle_to_mat(axis: jnp.ndarray, angle: jnp.ndarray) -> jnp.ndarray:
    """Rodrigues' formula for a unit axis (3,) and an angle (rad)."""
    k = skew(axis)
    return jnp.eye(3) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


def quat_integrate(q: jnp.ndarray, omega_body: jnp.ndarray, dt) -> jnp.ndarray:
    """q * exp(omega_body dt / 2): MuJoCo's free-joint quaternion update.

    Smooth at omega = 0 (no norm evaluated at zero), so its derivative there,
    which implicit differentiation of the IK uses, is finite.
    """
    th2 = jnp.dot(omega_body, omega_body) * dt * dt
    small = th2 < 1e-24
    theta = jnp.sqrt(jnp.where(small, 1.0, th2))
    half = 0.5 * theta
    scale = jnp.where(small, 0.5 * dt * (1.0 - th2 / 24.0), jnp.sin(half) / theta * dt)
    cos_half = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(half))
    dq = jnp.concatenate([cos_half[None], scale * omega_body])
    return quat_mul(q, dq)


def so3_log(R: jnp.ndarray) -> jnp.ndarray:
    """Rotation vector of R (3, 3): axis * angle with angle in [0, pi).

    theta = atan2(sin, cos) from the skew part and the trace; smooth at the
    identity (series theta / sin theta = 1 + theta^2 / 6, with no sqrt or
    arccos evaluated at its singular point, so forward and reverse
    derivatives stay finite there); accurate away from pi, which is where IK
    residuals live.
    """
    cos_t = 0.5 * (jnp.trace(R) - 1.0)
    w = 0.5 * jnp.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s2 = jnp.dot(w, w)  # sin^2 theta
    small = (s2 < 1e-12) & (cos_t > 0.0)
    sin_t = jnp.sqrt(jnp.where(small, 1.0, s2))
    theta = jnp.arctan2(sin_t, cos_t)
    factor = jnp.where(small, 1.0 + s2 / 6.0, theta / sin_t)
    return factor * w


def so3_exp(phi: jnp.ndarray) -> jnp.ndarray:
    """exp(phi^): the rotation by the rotation vector phi (3,), the inverse of
    :func:`so3_log` (Rodrigues; series near the identity, so smooth at phi = 0)."""
    theta2 = jnp.dot(phi, phi)
    small = theta2 < 1e-8
    t = jnp.sqrt(jnp.where(small, 1.0, theta2))
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(t)) / jnp.where(small, 1.0, theta2))
    K = skew(phi)
    return jnp.eye(3, dtype=phi.dtype) + a * K + b * (K @ K)


def so3_left_jacobian_inv(phi: jnp.ndarray) -> jnp.ndarray:
    """J_l(phi)^-1: d log(exp(w^) R) / dw at log(R) = phi.

    I - 1/2 phi^ + (1/theta^2 - (1 + cos theta) / (2 theta sin theta)) phi^2
    (series 1/12 + theta^2/720 near 0). Used to make the world-frame
    orientation residual log(R R_target') exact in Gauss-Newton.
    """
    theta2 = jnp.dot(phi, phi)
    small = theta2 < 1e-8
    t2 = jnp.where(small, 1.0, theta2)
    t = jnp.sqrt(t2)
    coef = jnp.where(small, 1.0 / 12.0 + theta2 / 720.0, 1.0 / t2 - (1.0 + jnp.cos(t)) / (2.0 * t * jnp.sin(t)))
    K = skew(phi)
    return jnp.eye(3, dtype=phi.dtype) - 0.5 * K + coef * (K @ K)


# --- Euler angles of the swing spline (roll, pitch, yaw; R = Rz Ry Rx) ---


def rz(yaw):
    """Rotation about z by yaw (rad)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z, o = jnp.zeros_like(yaw), jnp.ones_like(yaw)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def ry(a):
    """Rotation about y."""
    c, s = jnp.cos(a), jnp.sin(a)
    z, o = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.array([[c, z, s], [z, o, z], [-s, z, c]])


def rx(a):
    """Rotation about x."""
    c, s = jnp.cos(a), jnp.sin(a)
    z, o = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.array([[o, z, z], [z, c, -s], [z, s, c]])


def euler_rotation(rpy):
    """R = Rz(yaw) Ry(pitch) Rx(roll): the swing spline's rotational coordinates."""
    return rz(rpy[2]) @ ry(rpy[1]) @ rx(rpy[0])


def euler_of(R):
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll), the inverse of
    :func:`euler_rotation` for |pitch| < pi / 2 (a base's or a sole's
    attitude; at pitch +-pi / 2 roll and yaw share one axis)."""
    return jnp.stack([jnp.arctan2(R[..., 2, 1], R[..., 2, 2]),
                      jnp.arctan2(-R[..., 2, 0], jnp.hypot(R[..., 2, 1], R[..., 2, 2])),
                      jnp.arctan2(R[..., 1, 0], R[..., 0, 0])], axis=-1)


def euler_rate_matrix(rpy):
    """E with omega_world = E (roll_dot, pitch_dot, yaw_dot) for R = Rz Ry Rx."""
    Rz = rz(rpy[2])
    ex, ey, ez = jnp.eye(3)
    return jnp.stack([Rz @ ry(rpy[1]) @ ex, Rz @ ey, ez], axis=1)


def euler_angular(rpy, rpy_d, rpy_dd):
    """World angular velocity and acceleration from Euler angles and their rates."""
    E, E_dot = jax.jvp(euler_rate_matrix, (rpy,), (rpy_d,))
    return E @ rpy_d, E @ rpy_dd + E_dot @ rpy_d
