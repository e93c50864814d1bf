"""3D-DCM: eCMP/VRP waypoints and closed-form DCM and CoM (paper Sec. II-B, IV).

Equations, and where they live:

* (3) xi_dot = (xi - v) / b,  (4) x_dot = -(x - xi) / b,  v = e + (0, 0, Delta z).
* (5) f = m / b^2 (x - e)                       -> :func:`contact_force`
* (6), (7) CoP from the contact wrench           -> :func:`cop_from_wrench`
* (9) E_xy = P_xy + Delta E_xy, E_z = P_z        -> :func:`ecmp_waypoints`
* (10) the eCMP offset Delta E_xy                -> :func:`ecmp_offset`
* (11) Xi = C_Xi E + c_Xi, X = C_X E + c_X       -> :func:`dcm_matrices`
* (12) X_dot, X_ddot at the waypoints            -> :func:`plan_dcm`

Per segment i of duration T (local time tau in [0, T]) the VRP is linear,
v(tau) = V_i + s tau with s = (V_{i+1} - V_i) / T, and (3), (4) give

    xi(tau) = v(tau) + b s + exp((tau - T) / b) a,     a = xi_{i+1} - V_{i+1} - b s
    x(tau)  = v(tau) + a / 2 exp((tau - T) / b) + beta exp(-tau / b),
    beta    = x_i - V_i - a / 2 exp(-T / b).

The DCM runs backward from its terminal condition xi_N = V_N (at rest at the
end); the CoM runs forward from x_0 = xi_0, which makes the start exactly at
rest (x_dot(0) = 0; x_0 lies within exp(-t_settle / b) of the first VRP). Both
recursions are linear in the VRP waypoints, i.e. in E: that is (11). The
recursions are written with phi(u) = (1 - exp(-u)) / u so that zero-length
segments (t_ds = 0) are exact limits, not divisions by zero.

Running (later): a flight segment has e = x (no contact force, eq. 5) and a
ballistic CoM. It couples the backward DCM and forward CoM recursions, so the
waypoint conditions of a gait are then solved as one linear system in (Xi, X)
instead of two triangular sweeps; :func:`dcm_matrices` is the single place
that builds those rows and is where flight rows will enter.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam.gait import GaitParams, GaitStructure, cop_waypoints, footsteps, waypoint_times


def _phi(u):
    """(1 - exp(-u)) / u, smooth at u = 0 (series)."""
    small = u < 1e-6
    us = jnp.where(small, 1.0, u)
    return jnp.where(small, 1.0 - 0.5 * u + u * u / 6.0, -jnp.expm1(-us) / us)


def dcm_matrices(t: jax.Array, b: jax.Array, delta_z: jax.Array):
    """Eq. (11): (C_Xi, c_Xi, C_X, c_X) for waypoint times t (n_w,).

    C_Xi, C_X are (n_w, n_w) and act on each coordinate of E (n_w, 3);
    c_Xi, c_X are (n_w, 3) and carry the VRP height Delta z.
    """
    n = t.shape[0]
    T = jnp.diff(t)
    u = T / b
    alpha = jnp.exp(-u)
    ph = _phi(u)
    ph2 = _phi(2.0 * u)
    eye = jnp.eye(n, dtype=t.dtype)

    # Backward: xi_i = V_i + (V_{i+1} - V_i) phi(u) + alpha (xi_{i+1} - V_{i+1})
    def back(nxt, i):
        row = eye[i] * (1.0 - ph[i]) + eye[i + 1] * (ph[i] - alpha[i]) + alpha[i] * nxt
        return row, row

    _, rows = jax.lax.scan(back, eye[n - 1], jnp.arange(n - 2, -1, -1))
    M = jnp.concatenate([rows[::-1], eye[n - 1][None]])  # Xi = M V

    # Forward: x_{i+1} = V_{i+1} + (xi_{i+1} - V_{i+1}) (1 - alpha^2) / 2
    #                    - (V_{i+1} - V_i) phi(2u) + alpha (x_i - V_i),  x_0 = xi_0
    def fwd(prev, i):
        c = 0.5 * (1.0 - alpha[i] ** 2)
        row = eye[i + 1] * (1.0 - c - ph2[i]) + c * M[i + 1] + eye[i] * (ph2[i] - alpha[i]) + alpha[i] * prev
        return row, row

    _, xrows = jax.lax.scan(fwd, M[0], jnp.arange(n - 1))
    N = jnp.concatenate([M[0][None], xrows])  # X = N V
    dz = jnp.zeros((n, 3), t.dtype).at[:, 2].set(delta_z)  # Delta Z of (12)
    return M, M @ dz, N, N @ dz


def ecmp_waypoints(P: jax.Array, delta_e_xy: jax.Array) -> jax.Array:
    """Eq. (9): E_xy = P_xy + Delta E_xy, E_z = P_z."""
    return P.at[:, :2].add(delta_e_xy)


def ecmp_offset(E_z, X, P_xy, cam_rate_xy, b, mass):
    """Eq. (10): Delta E_xy (n_w, 2) from CoM waypoints and the CAM rate.

    All positions in the contact frame (z measured from the contact plane);
    ``cam_rate_xy`` is (n_w, 2), world-aligned.
    """
    Xz = X[:, 2:3]
    rot = jnp.stack([cam_rate_xy[:, 1], -cam_rate_xy[:, 0]], axis=-1)  # [[0, 1], [-1, 0]] l_dot
    return E_z[:, None] / Xz * (X[:, :2] - P_xy) + b**2 / (mass * Xz) * rot


def contact_force(x, e, b, mass):
    """Eq. (5): f = m / b^2 (x - e)."""
    return mass / b**2 * (x - e)


def cop_from_wrench(x, f, cam_rate):
    """Eq. (6): CoP (x, y) from tau = x cross f + l_dot about the contact-frame origin."""
    tau = jnp.cross(x, f) + cam_rate
    return jnp.stack([-tau[..., 1], tau[..., 0]], axis=-1) / f[..., 2:3]


class DCMPlan(NamedTuple):
    """Waypoints of one gait (all (n_w, 3) unless noted), world frame."""

    t: jax.Array  # (n_w,) waypoint times
    P: jax.Array  # desired CoP, eq. (8)
    E: jax.Array  # eCMP, eq. (9)
    V: jax.Array  # VRP = E + Delta z
    Xi: jax.Array  # DCM, eq. (11)
    X: jax.Array  # CoM, eq. (11)
    Xd: jax.Array  # CoM velocity, eq. (12)
    Xdd: jax.Array  # CoM acceleration, eq. (12)
    b: jax.Array  # () DCM time constant
    feet: jax.Array  # (n + 2, 3) footholds F_-1 .. F_n
    feet_yaw: jax.Array  # (n + 2,)


def plan_dcm(p: GaitParams, st: GaitStructure, delta_e_xy: jax.Array | None = None) -> DCMPlan:
    """The 3D-DCM plan of a gait. ``delta_e_xy`` (n_w, 2): eCMP offsets (0: baseline)."""
    fs = footsteps(p, st)
    t = waypoint_times(p, st)
    P = cop_waypoints(p, st, fs)
    if delta_e_xy is None:
        delta_e_xy = jnp.zeros((t.shape[0], 2), t.dtype)
    E = ecmp_waypoints(P, delta_e_xy)
    b = p.b
    C_xi, c_xi, C_x, c_x = dcm_matrices(t, b, p.com_height)
    Xi = C_xi @ E + c_xi
    X = C_x @ E + c_x
    V = E.at[:, 2].add(p.com_height)
    Xd = (Xi - X) / b  # eq. (12)
    Xdd = (X - V) / b**2  # eq. (12): (X - E - Delta Z) / b^2
    return DCMPlan(t, P, E, V, Xi, X, Xd, Xdd, b, fs.pos, fs.yaw)


def segment_index(t: jax.Array, tq: jax.Array) -> jax.Array:
    """Index i of the waypoint segment [t_i, t_{i+1}) holding each query time."""
    return jnp.clip(jnp.searchsorted(t, tq, side="right") - 1, 0, t.shape[0] - 2)


class DenseCoM(NamedTuple):
    x: jax.Array  # (N, 3)
    xd: jax.Array
    xdd: jax.Array
    xi: jax.Array
    v: jax.Array  # VRP


def evaluate(plan: DCMPlan, tq: jax.Array) -> DenseCoM:
    """CoM, its rates, the DCM and the VRP at query times tq (N,), closed form.

    Times outside [0, t_end] are clamped (at rest before and after).
    """
    t, V, Xi, X, b = plan.t, plan.V, plan.Xi, plan.X, plan.b
    tq = jnp.clip(tq, t[0], t[-1])
    i = segment_index(t, tq)
    T = (t[i + 1] - t[i])[:, None]
    tau = (tq - t[i])[:, None]
    Tsafe = jnp.where(T > 0, T, 1.0)
    s = jnp.where(T > 0, (V[i + 1] - V[i]) / Tsafe, 0.0)
    v = V[i] + s * tau
    a = Xi[i + 1] - V[i + 1] - b * s
    grow = jnp.exp((tau - T) / b)
    beta = X[i] - V[i] - 0.5 * a * jnp.exp(-T / b)
    decay = jnp.exp(-tau / b)
    xi = v + b * s + grow * a
    x = v + 0.5 * a * grow + beta * decay
    xd = (xi - x) / b  # (4)
    xdd = (x - v) / b**2  # from (3)-(5)
    return DenseCoM(x, xd, xdd, xi, v)


def dense_times(p: GaitParams, st: GaitStructure, rate_hz: float = 1000.0) -> np.ndarray:
    """Host-side 1 kHz time grid over the whole gait (its length is static)."""
    total = float(waypoint_times(p, st)[-1])
    return np.arange(int(np.floor(total * rate_hz + 1e-9)) + 1) / rate_hz


plan_dcm_jit = jax.jit(plan_dcm, static_argnums=1)
