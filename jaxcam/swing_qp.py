"""The swing-leg waypoint QP of eq. (21) with the constraints (22) and (23).

One QP per swing phase, over the interior knots of W (eq. 13): 3 (n_sw - 2)
x 6 variables (54 for n_sw = 5), flattened row-major (w[6 r + d] is row r,
coordinate d of the interior block). Everything is linear in w through the
spline rows of eq. (14) and the quantities computeIKwithCMM returned at the
phase's eCMP waypoints (eq. 17), linearised at the current iterate as
Algorithm 1 does:

* task-space CMM A_l_bar = A_l J^-1 and its rate
  A_l_bar_dot = A_l_dot J^-1 - A_l J^-1 J_dot J^-1; their swing-foot columns
  B, B_dot, the rest known from the current trajectory (eqs. 19, 20);
* the swing task velocity s = M x_sw_dot with M = diag(I3, E(rpy)) (Euler
  rates to the world angular velocity, E frozen at the current angles, the
  E_dot rpy_dot term frozen too);
* joint velocities (23): q_dot = J^-1 x_task_dot, the swing columns
  G = [J^-1]_{legs, sw}; joint accelerations (the time derivative of 23):
  q_ddot = G s_dot + H s + const with H = -[J^-1 J_dot J^-1]_{legs, sw}.

Cost (21), squared weighted norms summed over the phase's waypoints:
Q1 |L_c - L_c^d|^2 + Q2 |L_c_dot - L_c_dot^d|^2 + Q3 |x_sw_dot|^2 + Q4 |x_sw_ddot|^2.
Constraints, at the phase's interior waypoints and at the midpoints between
them (limits only at the waypoints, the paper's samples and the choice
``plan_cam(midpoints=False)``, let spikes through between them, the notes
measured 1.75x): the Cartesian box (22) around the default swing with
the sole above the ground, and |q_dot| <= q_dot_max, |q_ddot| <= q_ddot_max on
the swing leg's joints. The endpoints of the swing are fixed (lift-off and
touch-down poses at rest).

The constraint rows go to the ADMM as a structured operator
(:class:`jaxcam.solvers.operators.SplineJointOperator`: the spline rows at
the samples and the per-sample 6 x 6 maps G M and H M), not as the dense
(n_s (6 + 2 n_l), 54) matrix.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import swing
from jaxcam.rotations import euler_rate_matrix
from jaxcam.solvers import ADMM, QP, ADMMSettings, QPSolution
from jaxcam.solvers.operators import SplineJointOperator


class SwingWeights(NamedTuple):
    """Q1 to Q4 of eq. (21), diagonal (traced).

    Defaults measured on Talos (2 x 0.3 m steps, t_ss 0.7 s): with the CAM
    weighted as heavily as the swing speed (Q1 = 1, Q4 = 1e-3) Algorithm 1's
    swing updates grew from one iteration to the next (the QP's model keeps
    A_l_bar and J fixed while the IK configuration moves with W); with these
    the change falls ~10x per iteration.
    """

    Q1: jax.Array = (0.01, 0.01, 0.01)  # CAM, (kg m^2/s)^-2
    Q2: jax.Array = (1e-3, 1e-3, 1e-3)  # CAM rate, (N m)^-2
    Q3: jax.Array = (1.0, 1.0, 1.0, 0.1, 0.1, 0.1)  # swing velocity (x y z roll pitch yaw), (m/s)^-2, (rad/s)^-2
    Q4: jax.Array = (0.1, 0.1, 0.1, 0.01, 0.01, 0.01)  # swing acceleration


class SwingBounds(NamedTuple):
    """Cartesian box (22) around the default swing, per coordinate and sample (traced).

    Three shapes make the box, each at every constraint sample tau:

    - the half-widths ``below`` / ``above``, scaled by
      ``min(1, taper sin(pi tau / T_sw))``: the box narrows towards lift-off
      and touch-down, so the optimised swing leaves and meets the ground as the
      default one does;
    - z: never below the default swing (``below[2] = 0``). The default's
      height profile (apex ``swing_height``) is the minimum clearance the paper
      gives (22) for;
    - x, y: within ``landing`` times the default sole's clearance (its height
      above the line from lift-off to touch-down) of the default: a landing
      cone, so the sole is over its foothold before it comes down.

    Without the last two the CAM-aware swing met the floor late and low: on
    Talos in MJX, 0.35 to 0.45 m steps touched down ~70 ms early, 3 cm short
    of the foothold (issue 18's note has the study).
    """

    below: jax.Array = (0.10, 0.10, 0.0, 0.15, 0.15, 0.15)  # m / rad the swing may go below the default
    above: jax.Array = (0.10, 0.10, 0.05, 0.15, 0.15, 0.15)  # and above
    taper: jax.Array = 2.0  # the box's full width from sin(pi tau / T_sw) = 1 / taper on
    landing: jax.Array = 0.5  # x, y half-width at most landing x the default sole's clearance


class PhaseData(NamedTuple):
    """computeIKwithCMM outputs at the n_p eCMP waypoints of one swing phase."""

    tau: jax.Array  # (n_p,) time since lift-off
    J_inv: jax.Array  # (n_p, nv, k) inverse of the square task Jacobian J
    J_dot: jax.Array  # (n_p, k, nv)
    A_l: jax.Array  # (n_p, 3, nv)
    A_l_dot: jax.Array
    qd: jax.Array  # (n_p, nv)
    qdd: jax.Array
    cam: jax.Array  # (n_p, 3)
    cam_rate: jax.Array
    cam_ref: jax.Array  # (n_p, 3) L_c^d
    cam_rate_ref: jax.Array
    weight: jax.Array | None = None  # (n_p,) each waypoint's share of the cost (0: padding); None: all 1


SWING_SOLVER = ADMM(check_every=5, scaling_sweeps=5, polish=True)
"""The planner's ADMM for eq. (21): checks every 5 steps (these QPs converge
in 10 to 90), 5 Ruiz sweeps (3 left badly scaled ones at thousands of steps),
polished to the exact solution (:meth:`ADMM.polished`). These QPs are poorly
conditioned along some directions of W (positive definite, the swing-rate
terms alone span 1e-1 to 6e4 on the knots) and nearly degenerate (rows with
slack 1e-6 to 1e-4 at the optimum beside the 5 to 7 active ones): ADMM's
iterate at the tolerance is centimetres from the optimum, and where it
stops depends on its warm start, so Algorithm 1 fed with it has no fixed
point (the offsets creep ~1e-5 m an iteration, stopped by the tolerance where
the start decides). The polished solution is the same from any start, and
Algorithm 1 converges linearly (ratio ~0.15) to one plan, cold or continued
(experiments/benchmarks/README.md, issue 19). Of the polish's 40 passes
(``ADMM.polish_passes``) these QPs need up to 20 from an iterate ADMM
converged; at the reach frontier, from one ADMM left at its cap, up to 40."""


class SwingQPResult(NamedTuple):
    W: jax.Array  # (3 n_sw, 6) optimised waypoints
    cam: jax.Array  # (n_p, 3) L_c predicted by the QP's linear model (eq. 19)
    cam_rate: jax.Array  # (n_p, 3) L_c_dot predicted (eq. 20)
    qd_pred: jax.Array  # (n_s, n_legs) joint velocities at the constraint samples
    qdd_pred: jax.Array
    qp: QPSolution


def _sample_terms(data_i, W, knots, interior, sw_cols, legs):
    """Per-sample linear pieces (one waypoint)."""
    tau, Jinv, J_dot, A_l, A_l_dot, qd, qdd = data_i
    # only the swing-foot columns of J^-1 and of J^-1 J_dot J^-1 enter
    Jinv_sw = Jinv[:, sw_cols]
    JJJ_sw = Jinv @ (J_dot @ Jinv_sw)
    P, V, A = swing.quintic_rows(tau, knots)
    X, Xd, Xdd = P @ W, V @ W, A @ W
    E, E_dot = jax.jvp(euler_rate_matrix, (X[3:],), (Xd[3:],))
    M = jnp.zeros((6, 6), W.dtype).at[:3, :3].set(jnp.eye(3)).at[3:, 3:].set(E)
    edr = jnp.concatenate([jnp.zeros(3, W.dtype), E_dot @ Xd[3:]])  # frozen E_dot rpy_dot
    return dict(
        B=A_l @ Jinv_sw, Bd=A_l_dot @ Jinv_sw - A_l @ JJJ_sw, G=Jinv_sw[legs], H=-JJJ_sw[legs],
        M=M, edr=edr, s=M @ Xd, sd=M @ Xdd + edr, qd=qd[legs], qdd=qdd[legs], X=X,
    )


def build_swing_qp(data: PhaseData, mid: PhaseData | None, W: jax.Array, W_default: jax.Array, T_sw, floor_z, side,
                   legs: jax.Array, qd_max: jax.Array, qdd_max: jax.Array,
                   weights: SwingWeights, bounds: SwingBounds):
    """The QP of eq. (21) for one swing phase; returns (QP, helpers for the result).

    ``data``: the phase's n_p waypoints (the cost); ``mid``: the n_p - 1
    midpoints between them (only tau, J_inv, J_dot, A_l, A_l_dot, qd and qdd
    are read), or None. The constraint samples are the interior waypoints,
    then the midpoints (none with ``mid`` None: the paper's samples)."""
    n_sw = W.shape[0] // 3
    interior = swing.interior_mask(n_sw)
    knots = swing.knot_times(T_sw, n_sw)
    sw_cols = jnp.where(side, 12, 6) + jnp.arange(6)  # side: False left, True right (traced)
    Q1, Q2, Q3, Q4 = (jnp.asarray(q, W.dtype) for q in weights)
    n_p = data.tau.shape[0]
    fields = ("tau", "J_inv", "J_dot", "A_l", "A_l_dot", "qd", "qdd")
    sources = (data,) if mid is None else (data, mid)
    both = [jnp.concatenate([getattr(src, f) for src in sources]) for f in fields]
    # the linear pieces once per point: waypoints (cost and, interior, constraints), then midpoints
    terms = jax.vmap(lambda *a: _sample_terms(a, W, knots, interior, sw_cols, legs))(*both)
    per = {k: v[:n_p] for k, v in terms.items()}
    at_samples = lambda v: jnp.concatenate([v[1:n_p - 1], v[n_p:]])  # noqa: E731  interior waypoints, midpoints
    samples = {k: at_samples(v) for k, v in terms.items()}

    # the swing's velocity and acceleration at the waypoints, x_dot = (v' kron I_6) w + c_v
    # (w = vec of the interior knots X (n_k, 6)): v, a the interior spline rows (n_p, n_k),
    # cV, cA (n_p, 6) the fixed knots' share
    W_fix = W[~interior]
    _, V_rows, A_rows = jax.vmap(lambda t: swing.quintic_rows(t, knots))(data.tau)
    v, a = V_rows[:, interior], A_rows[:, interior]
    cV, cA = V_rows[:, ~interior] @ W_fix, A_rows[:, ~interior] @ W_fix
    n_k = v.shape[1]

    # --- cost (21) at the phase's waypoints --------------------------------
    B, Bd, M = per["B"], per["Bd"], per["M"]
    BM, BdM = B @ M, Bd @ M
    L_chi = data.cam - jnp.einsum("nij,nj->ni", B, per["s"])
    Ld_chi = data.cam_rate - jnp.einsum("nij,nj->ni", B, per["sd"]) - jnp.einsum("nij,nj->ni", Bd, per["s"])
    # F (n_p, 3, n_k 6): row i, column (k, c) = sum of (map)_ic (spline row)_k
    kron_rows = lambda Mx, r: jnp.einsum("nic,nk->nikc", Mx, r).reshape(n_p, Mx.shape[1], 6 * n_k)  # noqa: E731
    F_L = kron_rows(BM, v)
    f_L = jnp.einsum("nij,nj->ni", BM, cV) + L_chi - data.cam_ref
    F_Ld = kron_rows(BM, a) + kron_rows(BdM, v)
    f_Ld = (jnp.einsum("nij,nj->ni", BM, cA) + jnp.einsum("nij,nj->ni", B, per["edr"])
            + jnp.einsum("nij,nj->ni", BdM, cV) + Ld_chi - data.cam_rate_ref)

    wt = jnp.ones(n_p, W.dtype) if data.weight is None else data.weight

    def quad(F, f, Q):
        Fw = F * wt[:, None, None]
        return jnp.einsum("nia,i,nib->ab", Fw, Q, F), jnp.einsum("nia,i,ni->a", Fw, Q, f)

    def quad_kron(r, c, Q):
        """quad of F = r' kron I_6 (the swing rates' own terms, Q3 and Q4): (r'r) kron diag(Q)."""
        rw = r * wt[:, None]
        return jnp.kron(rw.T @ r, jnp.diag(Q)), (rw.T @ (c * Q)).reshape(-1)

    terms = [quad(F_L, f_L, Q1), quad(F_Ld, f_Ld, Q2), quad_kron(v, cV, Q3), quad_kron(a, cA, Q4)]
    Pm = sum(t[0] for t in terms)
    qv = sum(t[1] for t in terms)
    nvar = Pm.shape[0]
    Pm = 0.5 * (Pm + Pm.T) + 1e-9 * jnp.eye(nvar, dtype=W.dtype)

    # --- constraints at interior waypoints and midpoints ---------------------
    # (computeIKwithCMM run at the midpoints too: an average of the
    # neighbouring waypoints' terms misses the curvature, 5 % of q_ddot_max)
    tau_s = at_samples(both[fields.index("tau")])
    rows_s = jax.vmap(lambda t: swing.quintic_rows(t, knots))(tau_s)  # 3 x (n_s, 3 n_sw)
    cPs, cVs, cAs = (R[:, ~interior] @ W_fix for R in rows_s)  # (n_s, 6) the fixed knots' share
    G, H, Ms = samples["G"], samples["H"], samples["M"]
    GM, HM = G @ Ms, H @ Ms
    # velocity rows: q_dot(w) = G M (V w + cV) + (q_dot_cur - G s_cur)
    c_v = jnp.einsum("nij,nj->ni", GM, cVs) + samples["qd"] - jnp.einsum("nij,nj->ni", G, samples["s"])
    # acceleration rows: q_ddot(w) = G (M (A w + cA) + edr) + H M (V w + cV) + const
    c_a = (jnp.einsum("nij,nj->ni", GM, cAs) + jnp.einsum("nij,nj->ni", G, samples["edr"])
           + jnp.einsum("nij,nj->ni", HM, cVs) + samples["qdd"]
           - jnp.einsum("nij,nj->ni", G, samples["sd"]) - jnp.einsum("nij,nj->ni", H, samples["s"]))
    # Cartesian box (22) around the default swing (SwingBounds), sole above the floor
    X_def = rows_s[0] @ W_default
    width = jnp.minimum(1.0, bounds.taper * jnp.sin(jnp.pi * tau_s / T_sw))[:, None]  # narrow at both ends
    lo = X_def - width * jnp.asarray(bounds.below, W.dtype)
    hi = X_def + width * jnp.asarray(bounds.above, W.dtype)
    z_ends = W_default[0, 2] + (W_default[-3, 2] - W_default[0, 2]) * tau_s / T_sw  # the line lift-off to touch-down
    clear = jnp.maximum(X_def[:, 2] - z_ends, 0.0)
    half_xy = bounds.landing * clear[:, None]
    lo = lo.at[:, :2].set(jnp.maximum(lo[:, :2], X_def[:, :2] - half_xy))
    hi = hi.at[:, :2].set(jnp.minimum(hi[:, :2], X_def[:, :2] + half_xy))
    lo = lo.at[:, 2].set(jnp.maximum(lo[:, 2], floor_z))
    n_s, n_l = c_v.shape
    # the rows [Cartesian; q_dot; q_ddot] as a structured operator (never the dense matrix)
    A_op = SplineJointOperator.from_rows(
        Pr=rows_s[0][:, interior], Vr=rows_s[1][:, interior], Ar=rows_s[2][:, interior], G=GM, H=HM,
        row=jnp.ones(n_s * (6 + 2 * n_l), W.dtype), col=jnp.ones(nvar, W.dtype),
    )
    l_rows = jnp.concatenate([(lo - cPs).reshape(-1), (-qd_max[None] - c_v).reshape(-1),
                              (-qdd_max[None] - c_a).reshape(-1)])
    u_rows = jnp.concatenate([(hi - cPs).reshape(-1), (qd_max[None] - c_v).reshape(-1),
                              (qdd_max[None] - c_a).reshape(-1)])
    qp = QP(Pm, qv, A_op, l_rows, u_rows)
    helpers = dict(F_L=F_L, f_L=f_L + data.cam_ref, F_Ld=F_Ld, f_Ld=f_Ld + data.cam_rate_ref,
                   c_v=c_v, c_a=c_a, interior=interior, n_s=n_s, n_l=n_l)
    return qp, helpers


def solve_swing_qp(data: PhaseData, mid: PhaseData | None, W, W_default, T_sw, floor_z, side, legs, qd_max, qdd_max,
                   weights: SwingWeights, bounds: SwingBounds, settings: ADMMSettings,
                   init: QPSolution | None = None, solver: ADMM = SWING_SOLVER) -> SwingQPResult:
    """Build and solve eq. (21) for one swing phase with our ADMM."""
    qp, h = build_swing_qp(data, mid, W, W_default, T_sw, floor_z, side, legs, qd_max, qdd_max, weights, bounds)
    sol = solver.run(qp, settings, init)
    w = sol.x
    n_int = int(h["interior"].sum())
    W_new = W.at[np.flatnonzero(h["interior"])].set(w.reshape(n_int, 6))
    cam = h["F_L"] @ w + h["f_L"]
    cam_rate = h["F_Ld"] @ w + h["f_Ld"]
    _, qd_lin, qdd_lin = qp.A.split_rows(qp.A.mv(w))
    qd_pred = qd_lin + h["c_v"]
    qdd_pred = qdd_lin + h["c_a"]
    return SwingQPResult(W_new, cam, cam_rate, qd_pred, qdd_pred, sol)
