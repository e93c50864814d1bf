"""Clarabel (interior point, test-only dependency) as the exact QP reference.

The notes measured it reliable on degenerate swing-size QPs where quadprog
and ProxSuite (default settings) failed. l <= A x <= u becomes Clarabel's
A_c x + s = b, s in K: equality rows in the zero cone, finite upper bounds as
A x <= u and finite lower bounds as -A x <= -l in the nonnegative cone. Its
duals map back to ours as y = z_upper - z_lower (y = z on equalities).
"""

from __future__ import annotations

import clarabel
import numpy as np
from scipy import sparse


def clarabel_solve(P, q, A, l, u, tol: float = 1e-14):
    """(x, y, status string) of the QP; y in jaxcam's sign convention."""
    P, q, A, l, u = (np.asarray(a, dtype=float) for a in (P, q, A, l, u))
    eq = np.isfinite(l) & np.isfinite(u) & (np.abs(u - l) < 1e-12 * (1 + np.abs(u)))
    up = np.isfinite(u) & ~eq
    lo = np.isfinite(l) & ~eq
    rows = [A[eq], A[up], -A[lo]]
    b = np.concatenate([u[eq], u[up], -l[lo]])
    cones = []
    if eq.any():
        cones.append(clarabel.ZeroConeT(int(eq.sum())))
    if up.any() or lo.any():
        cones.append(clarabel.NonnegativeConeT(int(up.sum() + lo.sum())))
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = tol
    s.tol_ktratio = 1e-8
    s.max_iter = 500
    solver = clarabel.DefaultSolver(
        sparse.csc_matrix(np.triu(P)), q, sparse.csc_matrix(np.vstack(rows)), b, cones, s
    )
    sol = solver.solve()
    x = np.asarray(sol.x)
    z = np.asarray(sol.z)
    y = np.zeros(len(l))
    ne, nu = int(eq.sum()), int(up.sum())
    y[eq] = z[:ne]
    y[up] += z[ne : ne + nu]
    y[lo] -= z[ne + nu :]
    return x, y, str(sol.status)


def kkt_derivative(P, q, A, l, u, x, y, dP, dq, dA, dl, du, active_tol=1e-7):
    """Directional derivative (dx, dy) of the solution from the exact optimum.

    The active set is read off the exact duals (|y| > active_tol) and the
    linearised KKT system [[P, A_a'], [A_a, 0]] [dx; dy_a] =
    -[dP x + dq + dA_a' y_a; dA_a x - db_a] is solved densely (lstsq, so a
    degenerate active set still gets the minimum-norm dual).
    """
    act = np.abs(y) > active_tol
    upper = y > 0
    Aa, ya = A[act], y[act]
    db = np.where(upper, du, dl)[act]
    n, k = P.shape[0], int(act.sum())
    K = np.block([[P, Aa.T], [Aa, np.zeros((k, k))]])
    rhs = -np.concatenate([dP @ x + dq + dA[act].T @ ya, dA[act] @ x - db])
    sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
    dy = np.zeros(len(y))
    dy[act] = sol[n:]
    return sol[:n], dy
