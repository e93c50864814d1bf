"""Random dense QPs of the swing-leg size with a planted, known optimum.

Used by the solver tests and the QP benchmark (NumPy, host side). A problem
is built backwards from an optimum (x*, y*) and an active set, so that its
KKT conditions hold by construction:

* P = Q diag(eig) Q' with eigenvalues log-spaced over ``cond`` decades;
* rows of A Gaussian, scaled over ``row_decades`` decades when badly conditioned;
* active rows: the bound equals A_i x*; strictly active ones carry y* != 0,
  weakly active ones (degenerate) y* = 0; a few equality rows l = u;
  ``n_active`` may exceed n (dependent active rows: degenerate on purpose);
* inactive rows: x* strictly inside with a random slack; some one-sided;
* q = -P x* - A'y* (stationarity).

With P positive definite, x* is the unique minimiser.
"""

from __future__ import annotations

import numpy as np

from jaxcam.solvers.admm import QP


def planted_qp(
    rng: np.random.Generator,
    n: int = 54,
    m: int = 600,
    n_active: int = 40,
    n_weak: int = 10,
    n_eq: int = 4,
    cond: float = 2.0,
    row_decades: float = 0.0,
) -> tuple[QP, np.ndarray, np.ndarray]:
    """(qp, x_star, y_star) in float64 NumPy arrays.

    cond: decades spanned by the eigenvalues of P (2 = well, 6 = badly
    conditioned); row_decades: decades spanned by the row norms of A.
    """
    if not 0 <= n_eq <= n_active <= m or n_weak > n_active - n_eq:
        raise ValueError(f"planted_qp: need 0 <= n_eq <= n_active <= m and n_weak <= n_active - n_eq, "
                         f"got n_eq={n_eq}, n_active={n_active}, n_weak={n_weak}, m={m}")
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    eig = np.logspace(0.0, -cond, n)
    P = (Q * eig) @ Q.T
    P = 0.5 * (P + P.T)
    A = rng.normal(size=(m, n)) / np.sqrt(n)
    A *= np.logspace(-row_decades / 2, row_decades / 2, m)[rng.permutation(m)][:, None]
    x = rng.normal(size=n)
    Ax = A @ x
    rows = rng.permutation(m)
    eq, act, inact = rows[:n_eq], rows[n_eq:n_active], rows[n_active:]
    weak, strong = act[:n_weak], act[n_weak:]
    upper = rng.random(len(strong)) < 0.5
    y = np.zeros(m)
    y[eq] = rng.normal(size=n_eq)
    mag = rng.uniform(0.1, 2.0, len(strong)) / np.linalg.norm(A[strong], axis=1)
    y[strong] = np.where(upper, mag, -mag)
    l = np.full(m, -np.inf)
    u = np.full(m, np.inf)
    slack = rng.uniform(0.1, 1.0, m) * np.linalg.norm(A, axis=1)
    l[eq] = u[eq] = Ax[eq]
    u[strong[upper]] = Ax[strong[upper]]
    l[strong[upper]] = Ax[strong[upper]] - slack[strong[upper]] * 5
    l[strong[~upper]] = Ax[strong[~upper]]
    weak_up = rng.random(len(weak)) < 0.5
    u[weak[weak_up]] = Ax[weak[weak_up]]
    l[weak[~weak_up]] = Ax[weak[~weak_up]]
    side = rng.integers(0, 3, len(inact))  # 0 both bounds, 1 only upper, 2 only lower
    u[inact[side != 2]] = Ax[inact[side != 2]] + slack[inact[side != 2]]
    l[inact[side != 1]] = Ax[inact[side != 1]] - slack[inact[side != 1]]
    q = -P @ x - A.T @ y
    return QP(P=P, q=q, A=A, l=l, u=u), x, y


def primal_infeasible_qp(rng: np.random.Generator, n: int = 54, m: int = 300) -> QP:
    """A feasible planted QP plus two rows asking a' x >= 1 and a' x <= -1."""
    qp, _, _ = planted_qp(rng, n=n, m=m - 2)
    a = rng.normal(size=(1, n))
    A = np.vstack([qp.A, a, a])
    l = np.concatenate([qp.l, [1.0, -np.inf]])
    u = np.concatenate([qp.u, [np.inf, -1.0]])
    return QP(qp.P, qp.q, A, l, u)


def dual_infeasible_qp(rng: np.random.Generator, n: int = 54, m: int = 300) -> QP:
    """Unbounded below: P is singular along e_0, q_0 < 0, and no row bounds x_0 from above."""
    qp, _, _ = planted_qp(rng, n=n, m=m)
    P = qp.P.copy()
    P[0, :] = P[:, 0] = 0.0
    A = qp.A.copy()
    A[:, 0] = 0.0
    q = qp.q.copy()
    q[0] = -1.0
    return QP(P, q, A, qp.l, qp.u)


def swing_size_batch(rng: np.random.Generator, count: int, m: int = 1200, bad_share: float = 0.5):
    """``count`` planted QPs of 54 variables and ``m`` rows; a ``bad_share`` of
    them badly conditioned (P over 6 decades, rows over 4) with 80 active rows
    (more than n: degenerate). Returns stacked (qp, x_star, y_star)."""
    qps, xs, ys = [], [], []
    for i in range(count):
        bad = i < int(round(bad_share * count))
        qp, x, y = planted_qp(
            rng, n=54, m=m, n_active=80 if bad else 40, n_weak=20 if bad else 8, n_eq=6,
            cond=6.0 if bad else 2.0, row_decades=4.0 if bad else 0.0,
        )
        qps.append(qp)
        xs.append(x)
        ys.append(y)
    stacked = QP(*(np.stack([getattr(p, f) for p in qps]) for f in QP._fields))
    return stacked, np.stack(xs), np.stack(ys)
