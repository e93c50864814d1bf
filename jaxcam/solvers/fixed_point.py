"""The fixed-point driver of Algorithm 1 (lines 8-21), batched and differentiable.

Algorithm 1 iterates the eCMP offsets: delta_e_{k+1} = T(delta_e_k; theta)
(DCM plan -> IK and CMM at every waypoint -> swing QP -> CAM rate -> eq. 10)
until |delta_e_{k+1} - delta_e_k|_inf <= tol or a maximum count.
:class:`FixedPointIteration` runs any such map ``fun(x, theta) -> (x_new, aux)``
for one problem; under ``jax.vmap`` every element keeps its own convergence
flag and iteration count (a finished element is frozen while the slowest one
runs on). Under ``vmap`` the loop's body runs for every element as long as
one runs on, and the finished ones' results are discarded; with
``pass_active`` the map is told which (``fun(x, theta, active)``), so that a
map with loops of its own (IK, QPs) can skip their iterations for a finished
element instead of holding the batch at them.

Differentiation (``diff=``):
  * ``"none"``: a ``lax.while_loop`` (forward-mode only), the fastest;
  * ``"unroll"``: ``max_iter`` masked steps in a ``lax.scan``, differentiated
    step by step;
  * ``"implicit"``: the implicit function theorem at the fixed point x* =
    T(x*; theta), in forward and reverse mode
    (:func:`jaxcam.solvers.implicit.fixed_point`, as jaxopt's
    ``custom_fixed_point``): dx* = (dT/dx) dx* + (dT/dtheta) dtheta is
    solved by its own fixed-point iteration (it converges where the forward
    map contracts), and reverse mode by the transposed iteration.
    ``aux`` carries no derivative in this mode: evaluate ``fun(x*, theta)``
    once more for differentiable outputs.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxcam.solvers import implicit


class FixedPointResult(NamedTuple):
    x: Any  # the last iterate (pytree like x0)
    aux: Any  # fun's aux output at the last evaluation
    iterations: jax.Array  # evaluations of fun done
    converged: jax.Array  # bool: |x_{k+1} - x_k|_inf <= tol
    delta: jax.Array  # (max_iter,) |x_{k+1} - x_k|_inf per iteration, NaN after the last
    history: Any = None  # with keep_history: x_1 .. x_max_iter stacked (leading axis max_iter), x_k frozen after the last


@dataclasses.dataclass(frozen=True)
class FixedPointIteration:
    """``fun(x, theta) -> (x_new, aux)``; static: max_iter, diff, adjoint_iters.
    With ``pass_active``, ``fun(x, theta, active)``: ``active`` (traced bool) is
    False where the result will be discarded (a finished element of a vmapped
    batch, or one :meth:`run` was told is inactive)."""

    fun: Callable
    max_iter: int = 10
    distance: Callable | None = None  # (x_new, x) -> scalar; default: inf-norm over all leaves
    diff: str = "none"
    adjoint_iters: int = 100
    adjoint_tol: float = 1e-12
    keep_history: bool = False  # record every iterate (Fig. 3 of the paper: offsets per iteration)
    pass_active: bool = False

    def __post_init__(self):
        if self.diff not in ("none", "unroll", "implicit"):
            raise ValueError(f"FixedPointIteration.diff = {self.diff!r}: allowed 'none', 'unroll', 'implicit'")
        if int(self.max_iter) < 0:
            raise ValueError(f"FixedPointIteration.max_iter = {self.max_iter}: must be >= 0")

    def _dist(self, a, b):
        return implicit.tree_inf_norm(a, b) if self.distance is None else self.distance(a, b)

    def _call(self, fun, x, theta, active):
        return fun(x, theta, active) if self.pass_active else fun(x, theta)

    def _aux_zeros(self, fun, x0, theta):
        """Zeros shaped as fun's aux. ``fun`` is the jitted map the loop calls too:
        its trace here is the loop's (JAX keeps it), so the map is traced once."""
        shapes = jax.eval_shape(lambda x, th: self._call(fun, x, th, jnp.asarray(True)), x0, theta)[1]
        return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    def _loop(self, x0, theta, tol, active=None, budget=None):
        """while_loop version (forward only); ``active`` False: no iterations;
        ``budget`` (traced int): at most that many (and ``max_iter``)."""
        fun = jax.jit(self.fun)
        n = max(self.max_iter, 1)
        hist0 = jnp.full((n,), jnp.nan)
        xs0 = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), x0) if self.keep_history else ()
        aux0 = self._aux_zeros(fun, x0, theta)
        if self.max_iter == 0:  # nothing to iterate: no loop to compile
            return FixedPointResult(x0, aux0, jnp.zeros((), jnp.int32), jnp.asarray(False), hist0[:0],
                                    jax.tree_util.tree_map(lambda h: h[:0], xs0) if self.keep_history else None)

        on = jnp.asarray(True) if active is None else active
        cap = self.max_iter if budget is None else jnp.minimum(budget, self.max_iter)

        def cond(c):
            _, _, it, done, _, _ = c
            return (~done) & (it < cap) & on

        def body(c):
            x, _, it, _, hist, xs = c
            x_new, aux = self._call(fun, x, theta, cond(c))  # cond False: a vmapped element's discarded step
            d = self._dist(x_new, x)
            if self.keep_history:
                later = jnp.arange(n) >= it  # this and the later rows: frozen at the last iterate

                def put(h, v):
                    mask = later.reshape((n,) + (1,) * jnp.ndim(v))
                    return jnp.where(mask, v[None], h)

                xs = jax.tree_util.tree_map(put, xs, x_new)
            return x_new, aux, it + 1, d <= tol, hist.at[it].set(d), xs

        init = (x0, aux0, jnp.zeros((), jnp.int32), jnp.asarray(False), hist0, xs0)
        x, aux, it, done, hist, xs = jax.lax.while_loop(cond, body, init)
        history = jax.tree_util.tree_map(lambda h: h[: self.max_iter], xs) if self.keep_history else None
        return FixedPointResult(x, aux, it, done, hist[: self.max_iter], history)

    def _scan(self, x0, theta, tol):
        """Masked lax.scan over max_iter steps (reverse-differentiable)."""

        fun = jax.jit(self.fun)

        def step(c, k):
            x, aux, it, done = c
            x_new, aux_new = self._call(fun, x, theta, ~done)
            d = self._dist(x_new, x)
            keep = lambda new, old: jax.tree_util.tree_map(lambda a, b: jnp.where(done, b, a), new, old)  # noqa: E731
            x_out = keep(x_new, x)
            aux_out = keep(aux_new, aux)
            return (x_out, aux_out, jnp.where(done, it, it + 1), done | (d <= tol)), jnp.where(done, jnp.nan, d)

        init = (x0, self._aux_zeros(fun, x0, theta), jnp.zeros((), jnp.int32), jnp.asarray(False))
        (x, aux, it, done), hist = jax.lax.scan(step, init, jnp.arange(self.max_iter))
        return FixedPointResult(x, aux, it, done, hist, None)

    def run(self, x0, theta, tol=1e-6, active=None, budget=None) -> FixedPointResult:
        """Iterate from x0. ``active`` (traced bool, ``diff="none"`` only): where
        False, no iteration at all (x0 comes back, not converged): an element
        of a vmapped batch whose result the caller discards. ``budget``
        (traced int, ``diff="none"`` only): this element's iteration cap, at
        most the static ``max_iter`` (the history's length)."""
        tol = jnp.asarray(tol)
        if active is not None or budget is not None:
            if self.diff != "none":
                raise ValueError(f"FixedPointIteration.run(active=..., budget=...): only with diff='none', "
                                 f"not {self.diff!r}")
            return self._loop(x0, theta, tol, active, budget)
        if self.diff == "unroll":
            return self._scan(x0, theta, tol)
        if self.diff == "implicit":
            return _implicit_run(self, x0, theta, tol)
        return self._loop(x0, theta, tol)


def _implicit_run(solver: FixedPointIteration, x0, theta, tol) -> FixedPointResult:
    """:meth:`FixedPointIteration.run` with ``diff="implicit"``: the loop, its
    solution differentiated at x* = T(x*; theta) by
    :func:`jaxcam.solvers.implicit.fixed_point` in both modes (the linear
    solve iterates with dT/dx to ``adjoint_tol``, at most ``adjoint_iters``)."""
    on = jnp.asarray(True)

    def loop(init, theta):
        x0, tol = init
        res = solver._loop(x0, theta, tol)
        return res.x, res._replace(x=())

    def T(x, theta, aux):
        return solver._call(solver.fun, x, theta, on)[0]

    solve = implicit.richardson(solver.adjoint_tol, solver.adjoint_iters)
    x, rest = implicit.fixed_point(loop, T, solve)((x0, tol), theta)
    return rest._replace(x=x)
