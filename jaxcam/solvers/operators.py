"""Constraint matrices of the ADMM as linear operators.

The ADMM (:mod:`jaxcam.solvers.admm`) touches its constraint matrix A only
through the few products below, so A can be a dense array or a structured
operator that never forms its (m, n) entries:

* ``mv(x)`` = A x and ``rmv(y)`` = A' y;
* ``gram(w)`` = A' diag(w) A (the reduced KKT matrix, the polishing system);
* ``abs_max(e, d)`` = the row and column infinity norms of diag(e) A diag(d)
  (Ruiz equilibration);
* ``scale(e, d)`` = the operator diag(e) A diag(d).

Every operator is a pytree of traced arrays (shapes static), so it vmaps,
differentiates (the implicit VJP returns a cotangent of the same structure)
and never recompiles for new numbers. A plain array is the dense operator:
:func:`as_operator` wraps it.

:class:`SplineJointOperator` is the swing-leg QP's (eqs. 21 to 23): per
constraint sample s, the swing coordinates are spline rows times the
interior knots X (n_k, 6), and the joint rows multiply their rates by small
per-sample matrices. Its memory is that of the per-sample pieces, a tenth of
the dense (m, n) matrix, which is what bounds the ADMM iterations on CPU.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class DenseOperator(NamedTuple):
    """A (m, n) stored as its entries."""

    M: jax.Array

    @property
    def shape(self) -> tuple[int, int]:
        return self.M.shape

    def mv(self, x):
        return self.M @ x

    def rmv(self, y):
        return y @ self.M  # faster than M.T @ y on CPU

    def gram(self, w):
        return (self.M.T * w[None, :]) @ self.M

    def abs_max(self, e, d):
        S = jnp.abs(self.M) * e[:, None] * d[None, :]  # fused into the reductions, not stored
        return jnp.max(S, axis=1, initial=0.0), jnp.max(S, axis=0, initial=0.0)

    def scale(self, e, d):
        return DenseOperator(e[:, None] * self.M * d[None, :])

    def dense(self):
        return self.M


def as_operator(A):
    """A dense array as a :class:`DenseOperator`; an operator as it is."""
    return A if hasattr(A, "mv") else DenseOperator(A)


class SplineJointOperator(NamedTuple):
    """Constraint rows of the swing QP at S samples, x = vec(X), X (n_k, 6) row-major.

    Rows, in this order (each block sample-major):
      * Cartesian (22): p_s' X                          (S x 6)
      * joint velocities (23): G_s (v_s' X)             (S x n_l)
      * joint accelerations: G_s (a_s' X) + H_s (v_s' X)  (S x n_l)
    times the row scale ``row`` (m,) on the left and the column scale ``col``
    (n,) on the right (1 when unscaled). p_s, v_s, a_s are the spline rows of
    eq. (14) at sample s on the interior knots; G_s, H_s (n_l, 6) map the
    swing's velocity and acceleration to the joint rates.
    """

    R: jax.Array  # (3 S, n_k) the spline rows [p_s; v_s; a_s] (positions, velocities, accelerations)
    G: jax.Array  # (S, n_l, 6)
    H: jax.Array  # (S, n_l, 6)
    row: jax.Array  # (m,)
    col: jax.Array  # (n,)
    Rt: jax.Array  # (n_k, 3 S) R' stored once: A' y contracts over the samples, and a transpose
    # inside the ADMM loop cost XLA:CPU a copy per iteration (a quarter of the QP's time)

    @classmethod
    def from_rows(cls, Pr, Vr, Ar, G, H, row, col) -> "SplineJointOperator":
        """The operator of the spline rows (each (S, n_k)) and per-sample joint maps."""
        R = jnp.concatenate([Pr, Vr, Ar])
        return cls(R, G, H, row, col, R.T)

    @property
    def Pr(self) -> jax.Array:
        """(S, n_k) position rows."""
        return self.R[: self.G.shape[0]]

    @property
    def Vr(self) -> jax.Array:
        """(S, n_k) velocity rows."""
        S = self.G.shape[0]
        return self.R[S : 2 * S]

    @property
    def Ar(self) -> jax.Array:
        """(S, n_k) acceleration rows."""
        return self.R[2 * self.G.shape[0] :]

    @property
    def shape(self) -> tuple[int, int]:
        S, n_l = self.G.shape[:2]
        return S * (6 + 2 * n_l), self.Pr.shape[1] * 6

    def split_rows(self, y):
        """(Cartesian (S, 6), joint velocity (S, n_l), joint acceleration (S, n_l)) blocks of a row vector."""
        S, n_l = self.G.shape[:2]
        return y[: 6 * S].reshape(S, 6), y[6 * S : (6 + n_l) * S].reshape(S, n_l), y[(6 + n_l) * S :].reshape(S, n_l)

    # one stacked product with the spline rows and per-sample contractions
    # with G, H (dot_generals batched over s): on CPU, batch 256, 2 to 3 times
    # faster than three products and broadcast sums

    def mv(self, x):
        X = (self.col * x).reshape(-1, 6)
        S = self.G.shape[0]
        Y = self.R @ X  # (3 S, 6): the swing's position, velocity, acceleration at each sample
        pos, vel, acc = Y[:S], Y[S : 2 * S], Y[2 * S :]
        rv = jnp.einsum("slc,sc->sl", self.G, vel)
        ra = jnp.einsum("slc,sc->sl", self.G, acc) + jnp.einsum("slc,sc->sl", self.H, vel)
        return self.row * jnp.concatenate([pos.reshape(-1), rv.reshape(-1), ra.reshape(-1)])

    def rmv(self, y):
        yp, yv, ya = self.split_rows(self.row * y)
        g_vel = jnp.einsum("slc,sl->sc", self.G, yv) + jnp.einsum("slc,sl->sc", self.H, ya)  # (S, 6)
        g_acc = jnp.einsum("slc,sl->sc", self.G, ya)
        X = self.Rt @ jnp.concatenate([yp, g_vel, g_acc])  # Pr' yp + Vr' g_vel + Ar' g_acc
        return self.col * X.reshape(-1)

    def gram(self, w):
        wp, wv, wa = self.split_rows(self.row**2 * w)
        n_k = self.Pr.shape[1]
        G, H = self.G, self.H
        # per-sample 6 x 6 weighted Gram blocks of the joint rows
        gg_v = jnp.einsum("slc,sl,sld->scd", G, wv, G)
        gg_a = jnp.einsum("slc,sl,sld->scd", G, wa, G)
        gh_a = jnp.einsum("slc,sl,sld->scd", G, wa, H)
        hh_a = jnp.einsum("slc,sl,sld->scd", H, wa, H)
        Vr, Ar = self.Vr, self.Ar
        T = (jnp.einsum("sk,sj,scd->kcjd", Vr, Vr, gg_v + hh_a) + jnp.einsum("sk,sj,scd->kcjd", Ar, Ar, gg_a)
             + jnp.einsum("sk,sj,scd->kcjd", Ar, Vr, gh_a) + jnp.einsum("sk,sj,sdc->kcjd", Vr, Ar, gh_a))
        cart = jnp.einsum("sc,sk,sj->kcj", wp, self.Pr, self.Pr)  # block diagonal in the coordinate
        T = T + cart[:, :, :, None] * jnp.eye(6, dtype=T.dtype)[None, :, None, :]
        n = 6 * n_k
        return self.col[:, None] * T.reshape(n, n) * self.col[None, :]

    def abs_max(self, e, d):
        ep, ev, ea = self.split_rows(self.row * e)
        D = (self.col * d).reshape(-1, 6)  # (n_k, 6)
        aP, aV = jnp.abs(self.Pr), jnp.abs(self.Vr)
        aG = jnp.abs(self.G)
        # Cartesian rows: entry (s c, k c) = p_sk
        row_p = ep * jnp.max(aP[:, :, None] * D[None], axis=1)  # (S, 6)
        col_p = jnp.max(aP[:, :, None] * ep[:, None, :], axis=0) * D  # (n_k, 6)
        # velocity rows: entry (s l, k c) = G_slc v_sk
        mv_sc = jnp.max(aV[:, :, None] * D[None], axis=1)  # (S, 6): max_k |v_sk| D_kc
        row_v = ev * jnp.max(aG * mv_sc[:, None, :], axis=2)
        g_sc = jnp.max(aG * ev[:, :, None], axis=1)  # (S, 6)
        col_v = jnp.max(aV[:, :, None] * g_sc[:, None, :], axis=0) * D
        # acceleration rows: entry (s l, k c) = G_slc a_sk + H_slc v_sk (not separable)
        Ta = jnp.abs(self.G[:, :, None, :] * self.Ar[:, None, :, None]
                     + self.H[:, :, None, :] * self.Vr[:, None, :, None])
        Ta = Ta * ea[:, :, None, None] * D[None, None]
        row_a = jnp.max(Ta, axis=(2, 3))
        col_a = jnp.max(Ta, axis=(0, 1))
        rows = jnp.concatenate([row_p.reshape(-1), row_v.reshape(-1), row_a.reshape(-1)])
        cols = jnp.maximum(jnp.maximum(col_p, col_v), col_a).reshape(-1)
        return rows, cols

    def scale(self, e, d):
        return self._replace(row=self.row * e, col=self.col * d)

    def dense(self):
        """(m, n) entries (tests, debugging)."""
        return jax.vmap(self.mv, in_axes=1, out_axes=1)(jnp.eye(self.shape[1], dtype=self.Pr.dtype))
