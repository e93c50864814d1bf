"""Swing-leg trajectories as quintic splines through waypoints (eqs. 13, 14).

A swing phase of duration T_sw has n_sw knots at fixed times (here equally
spaced). Knot i carries position, velocity and acceleration of each of the
six spatial coordinates (x, y, z, roll, pitch, yaw): W_i (3, 6), stacked
knot-major into W (3 n_sw, 6) as eq. (13). Between two knots the trajectory
is the unique quintic with those end values (quintic Hermite), so the spline
is C2 by construction, and every sample is linear in W (eq. 14):

    x_sw(t) = P_c(t) W,   xd_sw(t) = V_c(t) W,   xdd_sw(t) = A_c(t) W,

with rows P_c, V_c, A_c (3 n_sw,) from :func:`quintic_rows`. The first and
last knots are the lift-off and touch-down poses (fixed in the QP of eq. 21),
so the QP variables are the 3 (n_sw - 2) x 6 interior entries (54 for the
default n_sw = 5).

The initial swing trajectory of Section III (:func:`initial_waypoints`):
x, y and yaw one quintic each from rest to rest; z two quintics, up to the
apex at T_sw / 2 (at rest vertically) and down again; roll and pitch zero
(flat feet). With n_sw odd the apex is a knot, and sampling these quintics
at the knots reproduces them exactly in the spline.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def check_n_sw(n_sw: int) -> int:
    """n_sw must be odd and >= 3 (the z apex at T_sw / 2 is a knot)."""
    if not isinstance(n_sw, (int, np.integer)) or n_sw < 3 or n_sw % 2 == 0:
        raise ValueError(f"n_sw = {n_sw!r}: must be an odd integer >= 3 (the swing apex at T_sw/2 is a knot)")
    return int(n_sw)


def knot_times(T_sw, n_sw: int) -> jax.Array:
    """(n_sw,) knot times 0 .. T_sw, equally spaced (fixed: the QP stays a QP)."""
    return jnp.linspace(0.0, 1.0, check_n_sw(n_sw)) * T_sw


def _hermite5(s):
    """Quintic Hermite basis on s in [0, 1] and its first two s-derivatives.

    p(s) = h0 p0 + h1 T v0 + h2 T^2 a0 + h3 p1 + h4 T v1 + h5 T^2 a1.
    """
    s2, s3, s4, s5 = s * s, s**3, s**4, s**5
    h = jnp.stack([
        1 - 10 * s3 + 15 * s4 - 6 * s5,
        s - 6 * s3 + 8 * s4 - 3 * s5,
        0.5 * (s2 - 3 * s3 + 3 * s4 - s5),
        10 * s3 - 15 * s4 + 6 * s5,
        -4 * s3 + 7 * s4 - 3 * s5,
        0.5 * (s3 - 2 * s4 + s5),
    ])
    dh = jnp.stack([
        -30 * s2 + 60 * s3 - 30 * s4,
        1 - 18 * s2 + 32 * s3 - 15 * s4,
        0.5 * (2 * s - 9 * s2 + 12 * s3 - 5 * s4),
        30 * s2 - 60 * s3 + 30 * s4,
        -12 * s2 + 28 * s3 - 15 * s4,
        0.5 * (3 * s2 - 8 * s3 + 5 * s4),
    ])
    ddh = jnp.stack([
        -60 * s + 180 * s2 - 120 * s3,
        -36 * s + 96 * s2 - 60 * s3,
        0.5 * (2 - 18 * s + 36 * s2 - 20 * s3),
        60 * s - 180 * s2 + 120 * s3,
        -24 * s + 84 * s2 - 60 * s3,
        0.5 * (6 * s - 24 * s2 + 20 * s3),
    ])
    return h, dh, ddh


def quintic_rows(t, knots: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Rows P_c(t), V_c(t), A_c(t) (3 n_sw,) of eq. (14) at one time t.

    t is clipped to [knots[0], knots[-1]]; W is knot-major:
    W[3 i + 0] position, W[3 i + 1] velocity, W[3 i + 2] acceleration of knot i.
    """
    n_sw = knots.shape[0]
    t = jnp.clip(t, knots[0], knots[-1])
    i = jnp.clip(jnp.searchsorted(knots, t, side="right") - 1, 0, n_sw - 2)
    T = knots[i + 1] - knots[i]
    s = (t - knots[i]) / T
    h, dh, ddh = _hermite5(s)
    scale = jnp.stack([1.0, T, T * T, 1.0, T, T * T])  # how each basis multiplies p, v, a
    cols = jnp.concatenate([3 * i + jnp.arange(3), 3 * (i + 1) + jnp.arange(3)])
    zero = jnp.zeros(3 * n_sw, dtype=jnp.result_type(t, knots))
    P = zero.at[cols].set(h * scale)
    V = zero.at[cols].set(dh * scale / T)
    A = zero.at[cols].set(ddh * scale / (T * T))
    return P, V, A


def sample_matrices(times: jax.Array, knots: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Stacked rows at many times (eq. 18): each (len(times), 3 n_sw)."""
    return jax.vmap(quintic_rows, in_axes=(0, None))(times, knots)


def _rest_to_rest(p0, p1, s, T):
    """Quintic from p0 to p1 at rest at both ends: value, rate, acceleration at s in [0, 1]."""
    h, dh, ddh = _hermite5(s)
    d = p1 - p0
    return p0 + h[3] * d, dh[3] * d / T, ddh[3] * d / (T * T)


def initial_waypoints(p_start, p_end, yaw_start, yaw_end, height, T_sw, n_sw: int = 5) -> jax.Array:
    """Default swing waypoints W (3 n_sw, 6) of Section III.

    p_start, p_end (3,): sole centre at lift-off and touch-down (world);
    yaw_start, yaw_end: sole yaw (rad); height: apex clearance above the
    higher of the two footholds (m).
    """
    n_sw = check_n_sw(n_sw)
    s = jnp.linspace(0.0, 1.0, n_sw)
    xy, xy_d, xy_dd = jax.vmap(lambda si: _rest_to_rest(p_start[:2], p_end[:2], si, T_sw))(s)
    yaw, yaw_d, yaw_dd = jax.vmap(lambda si: _rest_to_rest(yaw_start, yaw_end, si, T_sw))(s)
    apex = jnp.maximum(p_start[2], p_end[2]) + height
    half = 0.5 * T_sw
    up = jax.vmap(lambda si: _rest_to_rest(p_start[2], apex, jnp.clip(2 * si, 0.0, 1.0), half))(s)
    down = jax.vmap(lambda si: _rest_to_rest(apex, p_end[2], jnp.clip(2 * si - 1, 0.0, 1.0), half))(s)
    first = s <= 0.5
    z, z_d, z_dd = (jnp.where(first, u, d) for u, d in zip(up, down))
    zeros = jnp.zeros(n_sw)
    pos = jnp.stack([xy[:, 0], xy[:, 1], z, zeros, zeros, yaw], axis=1)
    vel = jnp.stack([xy_d[:, 0], xy_d[:, 1], z_d, zeros, zeros, yaw_d], axis=1)
    acc = jnp.stack([xy_dd[:, 0], xy_dd[:, 1], z_dd, zeros, zeros, yaw_dd], axis=1)
    return jnp.stack([pos, vel, acc], axis=1).reshape(3 * n_sw, 6)


def interior_mask(n_sw: int) -> np.ndarray:
    """(3 n_sw,) bool: the rows of W that the QP optimises (all knots but the first and last)."""
    m = np.zeros(3 * check_n_sw(n_sw), dtype=bool)
    m[3:-3] = True
    return m
