"""One implicit-differentiation entry point for every solver, in both modes.

A solver finds x* with F(x*, theta) = 0 (its optimality function). By the
implicit function theorem

    (dF/dx) dx* = -(dF/dtheta) dtheta,

so x*'s derivative needs F and a solve with dF/dx at the solution, never the
iterations that found it. :func:`root` wraps a solver so that JAX
differentiates its solution by this rule: a custom JVP whose tangent is
linear in ``dtheta``, its linear solve a ``lax.custom_linear_solve`` that
carries its own transpose. JAX transposes the rule for reverse mode, so the
one rule gives ``jvp``, ``grad``, ``jacfwd``, ``jacrev`` and their vmaps, and
solvers nest: a solver called inside another's optimality function (the IK
and the swing QPs inside Algorithm 1's map) is differentiated by its own
rule in either mode. As jaxopt's ``implicit_diff.custom_root`` and
``custom_fixed_point`` under its ``IterativeSolver.run``, each solver
supplies its optimality function and its linear solve:

- :class:`jaxcam.solvers.admm.ADMM`: the KKT conditions of the QP on the
  solution's active set, solved by the polish's factorisation (symmetric);
- :class:`jaxcam.solvers.fixed_point.FixedPointIteration`:
  F = T(x, theta) - x (:func:`fixed_point`), solved by iterating
  v <- (dT/dx) v - b (:func:`richardson`), which converges where T contracts;
  Algorithm 1's fixed point (:func:`jaxcam.planner.plan_cam`) by restarted
  GMRES (:func:`gmres`), since its map contracts slowly along a few directions;
- :func:`jaxcam.solvers.ik.whole_body_ik`: the task residual in the tangent
  space of the solution, through the normal equations (symmetric).

The solver's ``init`` (warm start, settings) carries no derivative: the
solution does not depend on it. What else the solver returns (``aux``:
statuses, counts, the active set) gets zero tangents.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

LinearSolve = Callable[[Callable, Any], Any]
"""``solve(matvec, b) -> v`` with ``matvec(v) = b`` (``lax.custom_linear_solve``'s form)."""


def _zero_tangent(a):
    a = jnp.asarray(a)
    if jnp.issubdtype(a.dtype, jnp.inexact):
        return jnp.zeros_like(a)
    return np.zeros(a.shape, jax.dtypes.float0)


def zero_tangents(tree):
    """Zero tangents shaped as ``tree`` (``float0`` for its integer and bool leaves)."""
    return jax.tree_util.tree_map(_zero_tangent, tree)


def root(solver: Callable, optimality: Callable, linear_solve: Callable, aux_jvp: Callable | None = None) -> Callable:
    """``run(init, theta) -> (x, aux)``: ``solver(init, theta)``, with x's
    derivative in theta by the implicit function theorem (module docstring).

    ``solver(init, theta) -> (x, aux)``: x a pytree of float arrays;
    ``optimality(x, theta, aux) -> F``, the tree structure of x, zero at the
    solution (``aux`` fixes what it depends on discretely: an active set);
    ``linear_solve(x, theta, aux) -> (solve, transpose_solve)``: two
    :data:`LinearSolve` with dF/dx and its transpose at the solution
    (``transpose_solve`` None: dF/dx is symmetric);
    ``aux_jvp(x, theta, aux, x_dot, theta_dot) -> aux_dot`` (optional,
    linear in the tangents): the tangents of what in ``aux`` is a function
    of the solution (the QP's z = A x); without it aux carries none.
    """

    @jax.custom_jvp
    def run(init, theta):
        return solver(init, theta)

    @run.defjvp
    def run_jvp(primals, tangents):
        init, theta = primals
        theta_dot = tangents[1]
        x, aux = solver(init, theta)
        _, F_x = jax.linearize(lambda z: optimality(z, theta, aux), x)
        _, F_theta = jax.jvp(lambda th: optimality(x, th, aux), (theta,), (theta_dot,))
        solve, transpose_solve = linear_solve(x, theta, aux)
        b = jax.tree_util.tree_map(jnp.negative, F_theta)
        x_dot = jax.lax.custom_linear_solve(F_x, b, solve, transpose_solve=transpose_solve,
                                            symmetric=transpose_solve is None)
        aux_dot = zero_tangents(aux) if aux_jvp is None else aux_jvp(x, theta, aux, x_dot, theta_dot)
        return (x, aux), (x_dot, aux_dot)

    return run


def richardson(tol, max_iter) -> LinearSolve:
    """The :data:`LinearSolve` of ``F = T(x) - x``: v = (dT/dx) v - b by
    iteration from v = -b (the Neumann series of (I - dT/dx)^-1), until the
    step's infinity norm is at most ``tol`` or ``max_iter`` steps. It
    converges where the spectral radius of dT/dx is below 1, as the fixed
    point iteration itself does near x*; the transpose is the same iteration
    with the transposed map."""

    def solve(matvec, b):
        def step(c):
            v, _, k = c
            # matvec(v) = (dT/dx) v - v, so (dT/dx) v - b = v + matvec(v) - b
            v_new = jax.tree_util.tree_map(lambda vi, mi, bi: vi + mi - bi, v, matvec(v), b)
            return v_new, tree_inf_norm(v_new, v), k + 1

        v0 = jax.tree_util.tree_map(jnp.negative, b)
        v, _, _ = jax.lax.while_loop(lambda c: (c[1] > tol) & (c[2] < max_iter), step,
                                     (v0, jnp.asarray(jnp.inf), jnp.zeros((), jnp.int32)))
        return v

    return solve


def gmres(tol, restart: int, max_cycles) -> LinearSolve:
    """A :data:`LinearSolve` for any nonsingular operator: GMRES (Saad and
    Schultz 1986) restarted every ``restart`` (static) Krylov vectors, until
    the residual's 2-norm is at most ``tol`` times b's, or ``max_cycles``
    cycles. Where dT/dx has a few eigenvalues near 1 (a fixed point that
    contracts slowly along a few directions), :func:`richardson` needs
    log(tol) / log(rho) products for the slowest of them, while a Krylov space
    takes each such direction out in about one product. Arnoldi with
    classical Gram-Schmidt done twice (orthogonal to round-off), the small
    least-squares problem by ``jnp.linalg.lstsq``. A cycle always takes
    ``restart`` products (a fixed-length loop, so that vmapped solves share
    it); an exact solution found early (a zero Krylov vector) stays exact.
    Its transpose is the same method with the transposed operator."""

    def solve(matvec, b):
        b_flat, unravel = jax.flatten_util.ravel_pytree(b)
        A = lambda v: jax.flatten_util.ravel_pytree(matvec(unravel(v)))[0]  # noqa: E731
        n, m = b_flat.shape[0], restart
        b_norm = jnp.linalg.norm(b_flat)
        stop = tol * b_norm

        def cycle(c):
            x, _, k = c
            r = b_flat - A(x)
            beta = jnp.linalg.norm(r)
            V = jnp.zeros((m + 1, n), b_flat.dtype).at[0].set(r / jnp.where(beta > 0.0, beta, 1.0))
            H = jnp.zeros((m + 1, m), b_flat.dtype)

            def arnoldi(j, VH):
                V, H = VH
                w = A(V[j])
                before = (jnp.arange(m + 1) <= j).astype(w.dtype)
                h = (V @ w) * before
                w = w - h @ V
                h2 = (V @ w) * before  # the second pass: orthogonal to round-off
                w, h = w - h2 @ V, h + h2
                hn = jnp.linalg.norm(w)
                V = V.at[j + 1].set(w / jnp.where(hn > 0.0, hn, 1.0))
                return V, H.at[:, j].set(h.at[j + 1].set(hn))

            V, H = jax.lax.fori_loop(0, m, arnoldi, (V, H))
            e1 = jnp.zeros(m + 1, b_flat.dtype).at[0].set(beta)
            y = jnp.linalg.lstsq(H, e1)[0]
            x = x + jnp.where(beta > 0.0, y @ V[:m], 0.0)
            return x, jnp.linalg.norm(b_flat - A(x)), k + 1

        x0 = jnp.zeros_like(b_flat)
        x, _, _ = jax.lax.while_loop(lambda c: (c[1] > stop) & (c[2] < max_cycles), cycle,
                                     (x0, b_norm, jnp.zeros((), jnp.int32)))
        return unravel(x)

    return solve


def fixed_point(solver: Callable, T: Callable, solve: LinearSolve) -> Callable:
    """:func:`root` for a fixed point x* = T(x*, theta, aux): F = T - x,
    solved by ``solve`` (:func:`richardson` or :func:`gmres`) in both modes."""

    def optimality(x, theta, aux):
        return jax.tree_util.tree_map(jnp.subtract, T(x, theta, aux), x)

    return root(solver, optimality, lambda x, theta, aux: (solve, solve))


def tree_inf_norm(a, b) -> jax.Array:
    """max |a - b| over every leaf of two pytrees of one structure (0 for none)."""
    leaves = jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda u, v: jnp.max(jnp.abs(u - v), initial=0.0), a, b))
    return functools.reduce(jnp.maximum, leaves, jnp.zeros(()))
