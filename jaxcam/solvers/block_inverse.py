"""Inverse of the square task Jacobian by its block structure (a Schur complement).

Order the rows of the planner's task Jacobian J (eq. 17, square for two
6-DoF legs) as [left sole (6), right sole (6) | the rest: CoM, base
orientation, free joints] and its columns as [left leg (6), right leg (6) |
the rest: the floating base, the free joints]. Then

    J = [[D, C],        D = diag(D_1, D_2): a sole moves with its own leg
         [E, F]]        only (the other leg is not in its kinematic chain),

and with the Schur complement S = F - E D^-1 C (r x r, r = 6 + n_f)

    J^-1 = [[D^-1 + D^-1 C S^-1 E D^-1,  -D^-1 C S^-1],
            [-S^-1 E D^-1,                 S^-1       ]].

Two 6 x 6 inverses and one r x r replace the (12 + r) LU. The small ones
are Gauss-Jordan with partial pivoting in elementwise operations
(:func:`small_inverse`), not LAPACK: on XLA:CPU (jaxlib 0.10.2) a batched
LAPACK 18 x 18 inverse takes ~6 us a matrix and a 6 x 6 one ~0.9 us, the
elementwise 6 x 6 ~0.55 us; and two independent batched LAPACK calls side
by side can deadlock the intra-op pool (see ``jaxcam/__init__.py``).

The :class:`BlockPattern` is static (index tuples, found at parse time from
the tree's chains by :func:`jaxcam.solvers.ik.task_block_pattern`); a robot
whose structure does not fit gets ``None`` and the dense inverse.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class BlockPattern(NamedTuple):
    """Static row and column indices of the blocks of a square matrix."""

    diag_rows: tuple[tuple[int, ...], ...]  # rows of D_1, D_2, ...
    diag_cols: tuple[tuple[int, ...], ...]  # their columns
    rest_rows: tuple[int, ...]
    rest_cols: tuple[int, ...]

    @property
    def row_order(self) -> np.ndarray:
        return np.concatenate([np.asarray(r, dtype=int) for r in self.diag_rows] + [np.asarray(self.rest_rows, int)])

    @property
    def col_order(self) -> np.ndarray:
        return np.concatenate([np.asarray(c, dtype=int) for c in self.diag_cols] + [np.asarray(self.rest_cols, int)])


def check_pattern(pattern: BlockPattern, n: int) -> None:
    """Raise ValueError unless the pattern's rows and columns each partition range(n)
    and every diagonal block is square."""
    for name, order in (("rows", pattern.row_order), ("columns", pattern.col_order)):
        if sorted(order.tolist()) != list(range(n)):
            raise ValueError(f"BlockPattern {name} = {order.tolist()}: must be a permutation of range({n})")
    for r, c in zip(pattern.diag_rows, pattern.diag_cols):
        if len(r) != len(c):
            raise ValueError(f"BlockPattern diagonal block {len(r)} x {len(c)}: must be square")


SMALL = 8
"""Largest size :func:`small_inverse` handles; above it, LAPACK."""


def take(x: jax.Array, idx, axis: int = 0) -> jax.Array:
    """x[idx] along ``axis`` for a static index array, as a concatenation of
    the slices of its contiguous runs: XLA:CPU copies a slice at memory
    speed, where a vmapped gather with the same indices gets a transposed
    layout (the task Jacobian's permutations, the planner's Talos, batch 32:
    28 us of the 467 us of :func:`jaxcam.planner.rates_and_cmm`, which
    falls to 444)."""
    idx = np.asarray(idx, dtype=int)
    cuts = np.flatnonzero(np.diff(idx) != 1) + 1
    runs = np.split(idx, cuts)
    parts = [jax.lax.slice_in_dim(x, int(r[0]), int(r[-1]) + 1, axis=axis) for r in runs]
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=axis)


def small_inverse(M: jax.Array) -> jax.Array:
    """M^-1 (n, n) by Gauss-Jordan elimination with partial pivoting, unrolled
    over the n pivots in elementwise operations (no LAPACK call). An exactly
    singular M gives inf or NaN entries, a numerically singular one huge
    entries, as LAPACK's inverse does."""
    n = M.shape[-1]
    if n > SMALL:
        return jnp.linalg.inv(M)
    A = jnp.concatenate([M, jnp.eye(n, dtype=M.dtype)], axis=1)  # [M | I] -> [I | M^-1]
    idx = jnp.arange(n)
    for k in range(n):
        p = jnp.argmax(jnp.where(idx >= k, jnp.abs(A[:, k]), -1.0))  # pivot row among k..n-1
        e_p, e_k = (idx == p).astype(M.dtype), (idx == k).astype(M.dtype)
        row_p = e_p @ A
        A = A + jnp.outer(e_k - e_p, row_p - A[k])  # swap rows k and p
        row_k = A[k] / A[k, k]
        A = (A - jnp.outer(A[:, k], row_k)).at[k].set(row_k)
    return A[:, n:]


def _schur(pattern: BlockPattern, Jp: jax.Array):
    """The pieces both :func:`block_inverse` and :func:`block_solve` use, from
    the permuted Jp = [[D, C], [E, F]]: (the spans of D's blocks, their
    inverses, D^-1 C, E, S^-1 with S = F - E D^-1 C)."""
    sizes = [len(r) for r in pattern.diag_rows]
    ends = np.cumsum(sizes)
    spans = list(zip(ends - np.asarray(sizes), ends))
    nd = int(ends[-1])
    D_inv = [small_inverse(Jp[a:c, a:c]) for a, c in spans]
    C, E, F = Jp[:nd, nd:], Jp[nd:, :nd], Jp[nd:, nd:]
    DiC = jnp.concatenate([Di @ C[a:c] for Di, (a, c) in zip(D_inv, spans)])  # D^-1 C
    return spans, D_inv, DiC, E, small_inverse(F - E @ DiC)


def block_inverse(pattern: BlockPattern | None, J: jax.Array) -> jax.Array:
    """J^-1 by the Schur complement of the block-diagonal D (module docstring);
    ``pattern`` None: the dense inverse. J must be square."""
    if pattern is None:
        return jnp.linalg.inv(J)
    rows, cols = pattern.row_order, pattern.col_order
    spans, D_inv, DiC, E, S_inv = _schur(pattern, take(take(J, rows, 0), cols, 1))
    EDi = jnp.concatenate([E[:, a:c] @ Di for Di, (a, c) in zip(D_inv, spans)], axis=1)  # E D^-1
    top_right = -DiC @ S_inv
    top_left = -top_right @ EDi
    for Di, (a, c) in zip(D_inv, spans):
        top_left = top_left.at[a:c, a:c].add(Di)
    Xp = jnp.block([[top_left, top_right], [-S_inv @ EDi, S_inv]])  # (J_p)^-1: rows = cols of J, permuted
    inv_r, inv_c = np.argsort(rows), np.argsort(cols)
    return take(take(Xp, inv_c, 0), inv_r, 1)


def block_solve(pattern: BlockPattern | None, J: jax.Array, b: jax.Array) -> jax.Array:
    """J^-1 b (b (n,)) by the same blocks: with J_p [u; v] = [b_1; b_2],
    S v = b_2 - E D^-1 b_1 and u = D^-1 (b_1 - C v). ``pattern`` None: LAPACK."""
    if pattern is None:
        return jnp.linalg.solve(J, b)
    rows, cols = pattern.row_order, pattern.col_order
    bp = take(b, rows)
    spans, D_inv, DiC, E, S_inv = _schur(pattern, take(take(J, rows, 0), cols, 1))
    nd = spans[-1][1]
    Dib = jnp.concatenate([Di @ bp[a:c] for Di, (a, c) in zip(D_inv, spans)])
    v = S_inv @ (bp[nd:] - E @ Dib)
    u = Dib - DiC @ v
    return take(jnp.concatenate([u, v]), np.argsort(cols))
