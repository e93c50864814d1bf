"""3D-DCM: eCMP/VRP waypoints and closed-form DCM and CoM (paper Sec. II-B, IV).

Equations, and where they live:

* (3) xi_dot = (xi - v) / b,  (4) x_dot = -(x - xi) / b,  v = e + (0, 0, Delta z).
* (5) f = m / b^2 (x - e)                       -> :func:`contact_force`
* (6), (7) CoP from the contact wrench           -> :func:`cop_from_wrench`
* (9) E_xy = P_xy + Delta E_xy, E_z = P_z        -> :func:`plan_of` (a run: :class:`DCMSchedule`)
* (10) the eCMP offset Delta E_xy                -> :func:`ecmp_offset`
* (11) Xi = C_Xi E + c_Xi, X = C_X E + c_X       -> :func:`dcm_matrices`, :func:`waypoint_system`
* (12) X_dot, X_ddot at the waypoints            -> :func:`plan_of`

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

Running (issue 21; the paper's ref. [22], eq. 11 "with the gravity vector").
A flight segment has no contact force, so e = x (eq. 5) and the CoM is
ballistic: over a flight of length T from waypoint i, with x_dot_i =
(xi_i - x_i) / b and g = (0, 0, -9.81),

    x_{i+1}  = x_i + x_dot_i T + g T^2 / 2,      xi_{i+1} = x_{i+1} + b (x_dot_i + g T).

These rows couple the backward DCM and the forward CoM recursions, so a run's
waypoint conditions are one linear system in (Xi, X) per coordinate
(:func:`waypoint_system`); DCM and CoM are continuous at take-off and
touch-down because both sides share the waypoint's unknowns. The contact
force is continuous too: it vanishes at take-off and touch-down, where the
eCMP is the CoM. Inside a run's stance the eCMP depends on the CoM through
its vertical force f_z = m g fhat(s) (eq. 5: E_z = X_z - Delta z fhat) and
through eq. (10)'s first term (the eCMP on the line from the CoM through the
desired CoP), so V = alpha X + w at every waypoint, with alpha = 0 in a walk.
The scale of each stance's push is solved so that the CoM passes mid-stance
at ``com_height`` above the stance foot (:func:`dcm_schedule`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import gait as G
from jaxcam.gait import GaitParams, GaitStructure, cop_waypoints, footsteps, waypoint_times


def _phi(u):
    """(1 - exp(-u)) / u, smooth at u = 0 (series)."""
    small = u < 1e-6
    us = jnp.where(small, 1.0, u)
    return jnp.where(small, 1.0 - 0.5 * u + u * u / 6.0, -jnp.expm1(-us) / us)


def _segment_terms(T, b):
    """Per stance segment of duration T: alpha = exp(-T / b), phi(T / b),
    phi(2 T / b) and (1 - alpha^2) / 2, the coefficients of its two
    recursions (module docstring)."""
    u = T / b
    alpha = jnp.exp(-u)
    return alpha, _phi(u), _phi(2.0 * u), 0.5 * (1.0 - alpha**2)


def dcm_matrices(t: jax.Array, b: jax.Array, delta_z: jax.Array):
    """Eq. (11) of a walk: (C_Xi, c_Xi, C_X, c_X) for waypoint times t (n_w,),
    by the two triangular sweeps (no flight).

    C_Xi, C_X are (n_w, n_w) and act on each coordinate of E (n_w, 3);
    c_Xi, c_X are (n_w, 3) and carry the VRP height Delta z.
    """
    n = t.shape[0]
    alpha, ph, ph2, cc = _segment_terms(jnp.diff(t), b)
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
        c = cc[i]
        row = eye[i + 1] * (1.0 - c - ph2[i]) + c * M[i + 1] + eye[i] * (ph2[i] - alpha[i]) + alpha[i] * prev
        return row, row

    _, xrows = jax.lax.scan(fwd, M[0], jnp.arange(n - 1))
    N = jnp.concatenate([M[0][None], xrows])  # X = N V
    dz = jnp.zeros((n, 3), t.dtype).at[:, 2].set(delta_z)  # Delta Z of (12)
    return M, M @ dz, N, N @ dz


def waypoint_system(t: jax.Array, b: jax.Array, flight: np.ndarray, alpha: jax.Array, g: float):
    """Eq. (11) of any gait as one linear system for one coordinate.

    Unknowns y = [Xi; X] (2 n_w,); the VRP waypoints are V = alpha X + w
    (alpha (n_w,): 0 where the VRP is given, as in a walk). ``flight``
    (n_w - 1,) static bool marks the ballistic segments; ``g`` is the
    coordinate's gravity (-9.81 for z, 0 for x and y). Returns (A, B, r) with
    A y = B w + r: the stance rows are :func:`dcm_matrices`' recursions, the
    flight rows the ballistic ones of the module docstring, and the ends
    x_0 = xi_0 and xi_{n-1} = V_{n-1}."""
    n = t.shape[0]
    T = jnp.diff(t)
    a, ph, ph2, c = _segment_terms(T, b)
    seg = np.arange(n - 1)
    Y = jnp.zeros((2 * n, 2 * n), t.dtype)  # coefficients on y
    D = jnp.zeros((2 * n, n), t.dtype)  # coefficients on V
    r = jnp.zeros(2 * n, t.dtype)
    xi, x = seg, n + seg  # columns of Xi_i, X_i
    rb, rf = 2 + 2 * seg, 3 + 2 * seg  # the two rows of segment i
    st_ = jnp.asarray(~flight, t.dtype)
    fl = jnp.asarray(flight, t.dtype)
    one = jnp.ones_like(T)
    # row rb. stance: Xi_i - a Xi_{i+1} - (1 - phi) V_i - (phi - a) V_{i+1} = 0
    #         flight: X_{i+1} - X_i - (Xi_i - X_i) T / b = g T^2 / 2
    Y = Y.at[rb, xi].set(st_ - fl * T / b).at[rb, xi + 1].set(-st_ * a)
    Y = Y.at[rb, x].set(fl * (T / b - 1.0)).at[rb, x + 1].set(fl * one)
    D = D.at[rb, seg].set(-st_ * (1.0 - ph)).at[rb, seg + 1].set(-st_ * (ph - a))
    r = r.at[rb].set(fl * 0.5 * g * T**2)
    # row rf. stance: X_{i+1} - c Xi_{i+1} - a X_i - (1 - c - phi2) V_{i+1} - (phi2 - a) V_i = 0
    #         flight: Xi_{i+1} - X_{i+1} - Xi_i + X_i = b g T
    Y = Y.at[rf, xi].set(-fl * one).at[rf, xi + 1].set(-st_ * c + fl)
    Y = Y.at[rf, x].set(-st_ * a + fl).at[rf, x + 1].set(st_ - fl)
    D = D.at[rf, seg + 1].set(-st_ * (1.0 - c - ph2)).at[rf, seg].set(-st_ * (ph2 - a))
    r = r.at[rf].set(fl * b * g * T)
    # the ends: X_0 - Xi_0 = 0, Xi_{n-1} - V_{n-1} = 0
    Y = Y.at[0, n].set(1.0).at[0, 0].set(-1.0).at[1, n - 1].set(1.0)
    D = D.at[1, n - 1].set(-1.0)
    A = Y.at[:, n:].add(D * alpha[None, :])  # V = alpha X + w
    return A, -D, r


def ecmp_offset(E_z, X, P_xy, cam_rate_xy, b, mass):
    """Eq. (10): Delta E_xy (n_w, 2) from CoM waypoints and the CAM rate.

    All positions in the contact frame (z measured from the contact plane);
    ``cam_rate_xy`` is (n_w, 2), world-aligned.
    """
    return E_z[:, None] / X[:, 2:3] * (X[:, :2] - P_xy) + cam_offset(X[:, 2], cam_rate_xy, b, mass)


def contact_force(x, e, b, mass):
    """Eq. (5): f = m / b^2 (x - e)."""
    return mass / b**2 * (x - e)


def cop_from_wrench(x, f, cam_rate):
    """Eq. (6): CoP (x, y) from tau = x cross f + l_dot about the contact-frame origin."""
    tau = jnp.cross(x, f) + cam_rate
    return jnp.stack([-tau[..., 1], tau[..., 0]], axis=-1) / f[..., 2:3]


def cam_offset(X_z, cam_rate_xy, b, mass):
    """The CAM part of eq. (10), b^2 / (m X_z) [[0, 1], [-1, 0]] l_dot (n_w, 2),
    with X_z from the contact plane. Its other part, the eCMP on the line from
    the CoM through the CoP, is zero where E_z = P_z (a walk) and is solved
    with the waypoints in a run (:func:`dcm_schedule`), so Algorithm 1
    iterates on this part alone."""
    rot = jnp.stack([cam_rate_xy[:, 1], -cam_rate_xy[:, 0]], axis=-1)
    return b**2 / (mass * X_z[:, None]) * rot


class DCMSchedule(NamedTuple):
    """What a gait's 3D-DCM fixes before Algorithm 1 iterates: the waypoints
    as affine maps of the eCMP offsets Delta E_xy (n_w, 2), built once per
    gait (:func:`dcm_schedule`) and read by :func:`plan_of` every iteration.

    Xi_xy = C_Xi Delta E_xy + c_Xi[:, :2] (C_Xi (n_w, n_w) on each of x and y),
    Xi_z = c_Xi[:, 2], the same for X; E_xy = ratio X_xy + (1 - ratio) P_xy
    + contact Delta E_xy and E_z = c_E_z. In a walk C_Xi and C_X are eq.
    (11)'s, ratio is 0 and contact 1, so E = P + Delta E (eq. 9)."""

    t: jax.Array  # (n_w,) waypoint times
    P: jax.Array  # (n_w, 3) desired CoP, eq. (8) (in flight: see jaxcam.gait)
    b: jax.Array  # () DCM time constant
    flight: jax.Array  # (n_w - 1,) bool: ballistic segments
    contact: jax.Array  # (n_w,) 1 where an offset acts (a contact force), 0 in flight
    ratio: jax.Array  # (n_w,) (E_z - P_z) / (X_z - P_z): eq. (10)'s first term
    C_Xi: jax.Array
    c_Xi: jax.Array
    C_X: jax.Array
    c_X: jax.Array
    E_z: jax.Array  # (n_w,)
    push: jax.Array  # (n_steps,) a run's stance force scales kappa (fhat = ... + kappa sin(pi s)); 0 in a walk
    feet: jax.Array  # (n + 2, 3) footholds F_-1 .. F_n
    feet_yaw: jax.Array  # (n + 2,)


def stance_force_shapes(st: GaitStructure) -> tuple[np.ndarray, np.ndarray]:
    """A run's vertical stance force fhat = f_z / (m g) at each waypoint is
    base + sum_k kappa_k shape_k: the push of stance k is kappa_k sin(pi s);
    the first stance also unloads the standing weight, 1 - s, and the last
    takes it up again, s, so that the force is continuous at the ends of the
    run. Returns (base (n_w,), shape (n_steps, n_w)), static; zero off a
    push waypoint."""
    rule, frac, step = G.waypoint_rules(st)
    push = rule == G.WAYPOINT_PUSH
    base = np.where(push & (step == 1), 1.0 - frac, 0.0) + np.where(push & (step == st.n_steps), frac, 0.0)
    shape = np.stack([np.where(push & (step == k), np.sin(np.pi * frac), 0.0) for k in range(1, st.n_steps + 1)])
    return base, shape


def _mid_stance(st: GaitStructure) -> np.ndarray:
    """(n_steps, 2) waypoint indices around each stance's middle (equal for an even n_ss)."""
    start = G.phase_starts(st)
    ss = [start["ss", k] for k in range(1, st.n_steps + 1)]
    return np.array([[i0 + st.n_ss // 2, i0 + (st.n_ss + 1) // 2] for i0 in ss])


def dcm_schedule(p: GaitParams, st: GaitStructure) -> DCMSchedule:
    """The gait's :class:`DCMSchedule`: eq. (11) for a walk, the joint system
    of :func:`waypoint_system` for a run (module docstring)."""
    fs = footsteps(p, st)
    t = waypoint_times(p, st)
    P = cop_waypoints(p, st, fs)
    b, dz = p.b, p.com_height
    n = t.shape[0]
    zero_push = jnp.zeros(st.n_steps, t.dtype)
    if not st.running:
        C_xi, c_xi, C_x, c_x = dcm_matrices(t, b, dz)
        return DCMSchedule(t, P, b, jnp.zeros(n - 1, bool), jnp.ones(n, t.dtype), jnp.zeros(n, t.dtype),
                           C_xi, C_xi @ P + c_xi, C_x, C_x @ P + c_x, P[:, 2], zero_push, fs.pos, fs.yaw)
    rule, _, _ = G.waypoint_rules(st)
    walk, free = rule == G.WAYPOINT_WALK, rule == G.WAYPOINT_FREE
    flight = G.support_of_segments(st) == G.SUPPORT_FLIGHT
    base, shape = stance_force_shapes(st)
    # z: V_z = X_z - dz fhat + dz off the walk waypoints (E_z = X_z - dz fhat, eq. 5)
    A, B, r = waypoint_system(t, b, flight, jnp.asarray(np.where(walk, 0.0, 1.0)), -G.GRAVITY)
    w0 = jnp.where(walk, P[:, 2] + dz, dz * (1.0 - base))
    Y = jnp.linalg.solve(A, jnp.concatenate([(B @ w0 + r)[:, None], B @ (-dz * jnp.asarray(shape.T))], axis=1))
    mid = _mid_stance(st)
    X_mid = 0.5 * (Y[n + mid[:, 0]] + Y[n + mid[:, 1]])  # (n_steps, 1 + n_steps)
    target = P[mid[:, 0], 2] + dz  # each stance's CoM at com_height above its foot at mid-stance
    kappa = jnp.linalg.solve(X_mid[:, 1:], target - X_mid[:, 0])
    y_z = Y[:, 0] + Y[:, 1:] @ kappa
    Xi_z, X_z = y_z[:n], y_z[n:]
    fhat = jnp.asarray(base) + jnp.asarray(shape.T) @ kappa
    E_z = jnp.where(walk, P[:, 2], X_z - dz * fhat)
    h = X_z - P[:, 2]
    ratio = jnp.where(walk, 0.0, jnp.where(free, 1.0, (E_z - P[:, 2]) / jnp.where(free | walk, 1.0, h)))
    contact = jnp.asarray(np.where(free, 0.0, 1.0))
    # x, y: V = E = ratio X + (1 - ratio) P + contact Delta E
    A, B, _ = waypoint_system(t, b, flight, ratio, 0.0)
    Y = jnp.linalg.solve(A, jnp.concatenate([B * contact[None, :], B @ ((1.0 - ratio)[:, None] * P[:, :2])], axis=1))
    C, c = Y[:, :n], Y[:, n:]
    c_xi = jnp.concatenate([c[:n], Xi_z[:, None]], axis=1)
    c_x = jnp.concatenate([c[n:], X_z[:, None]], axis=1)
    return DCMSchedule(t, P, b, jnp.asarray(flight), contact, ratio, C[:n], c_xi, C[n:], c_x, E_z, kappa,
                       fs.pos, fs.yaw)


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
    flight: jax.Array  # (n_w - 1,) bool: ballistic segments
    contact: jax.Array  # (n_w,) 1 where an eCMP offset acts (a contact force), 0 in flight


def plan_of(sc: DCMSchedule, delta_e_xy: jax.Array | None = None) -> DCMPlan:
    """The 3D-DCM plan of a gait's schedule for eCMP offsets ``delta_e_xy``
    (n_w, 2) (None: 0, the baseline): eqs. (9), (11), (12)."""
    n = sc.t.shape[0]
    d = jnp.zeros((n, 2), sc.t.dtype) if delta_e_xy is None else delta_e_xy
    Xi = sc.c_Xi.at[:, :2].add(sc.C_Xi @ d)
    X = sc.c_X.at[:, :2].add(sc.C_X @ d)
    E_xy = sc.ratio[:, None] * X[:, :2] + (1.0 - sc.ratio)[:, None] * sc.P[:, :2] + sc.contact[:, None] * d
    E = jnp.concatenate([E_xy, sc.E_z[:, None]], axis=1)
    dz = sc.b**2 * G.GRAVITY
    V = E.at[:, 2].add(dz)
    Xd = (Xi - X) / sc.b  # eq. (12)
    Xdd = (X - V) / sc.b**2  # eq. (12): (X - E - Delta Z) / b^2
    return DCMPlan(sc.t, sc.P, E, V, Xi, X, Xd, Xdd, sc.b, sc.feet, sc.feet_yaw, sc.flight, sc.contact)


def plan_dcm(p: GaitParams, st: GaitStructure, delta_e_xy: jax.Array | None = None) -> DCMPlan:
    """The 3D-DCM plan of a gait. ``delta_e_xy`` (n_w, 2): eCMP offsets (0: baseline)."""
    return plan_of(dcm_schedule(p, st), delta_e_xy)


def segment_index(t: jax.Array, tq: jax.Array) -> jax.Array:
    """Index i of the waypoint segment [t_i, t_{i+1}) holding each query time."""
    return jnp.clip(jnp.searchsorted(t, tq, side="right") - 1, 0, t.shape[0] - 2)


def linear_between(T: jax.Array, Y: jax.Array, t: jax.Array) -> jax.Array:
    """(N, ...) the waypoint values Y (n_w, ...) at times T, linear in between, at
    the times t (N,): the desired CoP and the eCMP of a plan at dense samples."""
    i = segment_index(T, t)
    s = ((t - T[i]) / jnp.where(T[i + 1] > T[i], T[i + 1] - T[i], 1.0))[:, None]
    return Y[i] + s * (Y[i + 1] - Y[i])


class DenseCoM(NamedTuple):
    x: jax.Array  # (N, 3)
    xd: jax.Array
    xdd: jax.Array
    xi: jax.Array
    v: jax.Array  # VRP


def evaluate(plan: DCMPlan, tq: jax.Array) -> DenseCoM:
    """CoM, its rates, the DCM and the VRP at query times tq (N,), closed form:
    the module docstring's per-segment solutions, ballistic in flight.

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
    # flight: x = X_i + X_dot_i tau + g tau^2 / 2, e = x, so v = x + Delta z
    g = jnp.array([0.0, 0.0, -G.GRAVITY], t.dtype)
    x_f = X[i] + plan.Xd[i] * tau + 0.5 * g * tau**2
    xd_f = plan.Xd[i] + g * tau
    fl = plan.flight[i][:, None]
    x, xd = jnp.where(fl, x_f, x), jnp.where(fl, xd_f, xd)
    xdd = jnp.where(fl, g, xdd)
    return DenseCoM(x, xd, xdd, jnp.where(fl, x_f + b * xd_f, xi), jnp.where(fl, x_f - b**2 * g, v))


def dense_times(p: GaitParams, st: GaitStructure, rate_hz: float = 1000.0) -> np.ndarray:
    """Host-side 1 kHz time grid over the whole gait (its length is static)."""
    total = float(waypoint_times(p, st)[-1])
    return np.arange(int(np.floor(total * rate_hz + 1e-9)) + 1) / rate_hz


plan_dcm_jit = jax.jit(plan_dcm, static_argnums=1)
