"""OSQP-style ADMM for small dense convex QPs, with implicit differentiation.

    minimize 1/2 x'Px + q'x   subject to   l <= A x <= u        (equalities: l = u)

This is the algorithm of OSQP (Stellato et al., Math. Prog. Comp. 2020; cited
below as [OSQP eq. n] / [OSQP Alg. 1]) for dense problems of the swing-leg
size (tens of variables, hundreds to a thousand rows): Ruiz equilibration,
the reduced KKT matrix P + sigma I + A' diag(rho) A factored once by
Cholesky, over-relaxation alpha, optional adaptive rho with refactorisation,
termination on unscaled primal and dual residuals, and primal and dual
infeasibility certificates.

Shape of the code (in the manner of jaxopt): the problem :class:`QP` and the
numeric :class:`ADMMSettings` are pytrees of traced arrays (a new tolerance or
rho never recompiles, and both can be batched); the static options live on
the frozen :class:`ADMM` solver (how often residuals are checked, how many
scaling sweeps, adaptive rho on or off, how to differentiate). ``ADMM.run``
is a single-problem function: ``jax.vmap`` or ``jax.lax.map`` it over a batch.
Nothing raises under jit: every problem gets a :class:`Status` code and its
iteration count. Under ``vmap`` the ADMM loop and the polish's passes are
:func:`~jaxcam.solvers.packed.packed_while_loop`: once few problems of the
batch are left running, they run on alone, packed, and the finished ones no
longer pay for their iterations.

Differentiation (``ADMM(diff=...)``):
  * ``"implicit"`` (default): forward and reverse mode by the implicit
    function theorem on the KKT conditions of the solution's active set,
    :func:`active_set_optimality` (:func:`jaxcam.solvers.implicit.root`);
    the same function is what the tests check at the solution.
  * ``"unroll"``: exactly ``unroll_iters`` ADMM steps in a ``lax.scan`` that
    JAX differentiates step by step (no tolerance test).
"""

from __future__ import annotations

import dataclasses
import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

from jaxcam.solvers import implicit
from jaxcam.solvers.operators import as_operator
from jaxcam.solvers.packed import packed_while_loop


class Status(enum.IntEnum):
    """Per-problem outcome; stored as int32 in :class:`QPSolution`."""

    RUNNING = 0
    SOLVED = 1
    MAX_ITER = 2  # not converged within max_iter
    PRIMAL_INFEASIBLE = 3
    DUAL_INFEASIBLE = 4
    NUMERICAL_ERROR = 5  # a NaN or inf appeared in the iterates


class QP(NamedTuple):
    """A QP. ``P`` (n, n) symmetric PSD, ``q`` (n,), ``A`` (m, n): a dense
    array or a linear operator of :mod:`jaxcam.solvers.operators` (the solver
    uses only its products), ``l``, ``u`` (m,), entries of l / u may be -inf / +inf."""

    P: jax.Array
    q: jax.Array
    A: jax.Array
    l: jax.Array
    u: jax.Array


class ADMMSettings(NamedTuple):
    """Numeric settings, all traced (batchable, never recompile)."""

    rho: float = 0.01  # x rho_eq_scale on equality rows; 0.01 measured best in bench_qp.py
    sigma: float = 1e-6  # proximal term on x
    alpha: float = 1.6  # over-relaxation [OSQP eq. 20]
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    eps_pinf: float = 1e-6  # primal infeasibility certificate tolerance
    eps_dinf: float = 1e-6  # dual infeasibility certificate tolerance
    max_iter: int = 4000  # 0: no work wanted (one check after check_every steps, MAX_ITER, never polished)
    rho_eq_scale: float = 1e3
    rho_min: float = 1e-6  # rho on free rows (l = -inf, u = +inf)
    adaptive_rho_tolerance: float = 5.0  # refactor when rho moves by this factor
    eps_polish: float = 1e-9  # a polished solution's KKT tolerance (relative, ADMM(polish=True))


class QPSolution(NamedTuple):
    """Unscaled primal x (n,), constraint values z = A x (m,), duals y (m,)
    (y > 0: upper bound active, y < 0: lower), the active set (int8 per row:
    +1 on the upper bound, -1 on the lower, 0 strictly inside; equalities +1),
    status, iteration count, the unscaled infinity-norm residuals at exit and
    whether the solution is ADMM's iterate polished (``ADMM(polish=True)``)."""

    x: jax.Array
    z: jax.Array
    y: jax.Array
    active: jax.Array
    status: jax.Array
    iterations: jax.Array
    prim_res: jax.Array
    dual_res: jax.Array
    polished: jax.Array


class Scaling(NamedTuple):
    """Ruiz equilibration: P_s = c D P D, q_s = c D q, A_s = E A D,
    l_s = E l, u_s = E u; x = D x_s, z = z_s / E, y = E y_s / c."""

    D: jax.Array
    E: jax.Array
    c: jax.Array


class ADMMState(NamedTuple):
    """Iterates in the scaled space plus what the checks need."""

    x: jax.Array
    z: jax.Array
    y: jax.Array
    dx: jax.Array  # last step's x change (dual infeasibility certificate)
    dy: jax.Array  # last step's y change (primal infeasibility certificate)
    rho: jax.Array  # scalar (per-row factors are folded into the scaling)
    K_inv: jax.Array  # (P + sigma I + rho A'A)^-1, A row-scaled
    iterations: jax.Array
    status: jax.Array
    prim_res: jax.Array
    dual_res: jax.Array
    polished: jax.Array  # bool: the iterate was replaced by its polished solution


_BOUND_CLIP = 1e4  # scaling factors stay within [1/1e4, 1e4], as OSQP


def ruiz_equilibrate(qp: QP, sweeps: int) -> tuple[QP, Scaling]:
    """Modified Ruiz equilibration of the KKT matrix [P A'; A 0] [OSQP Sec. 5.1].

    Each sweep divides columns and rows by the square root of their infinity
    norms, then scales the cost by c so that the mean column norm of P (or
    |q|_inf) is one. The sweeps update the scale vectors only; A is scaled
    once at the end (``A.abs_max`` reads the norms of E A D without storing it).
    """
    A = as_operator(qp.A)
    n, m = qp.q.shape[0], qp.l.shape[0]

    def _safe(v):
        v = jnp.where(v < 1e-4, 1.0, v)
        return jnp.clip(v, 1.0 / _BOUND_CLIP, _BOUND_CLIP)

    def sweep(_, carry):
        P, q, D, E, c = carry
        row, col_a = A.abs_max(E, D)
        col = jnp.maximum(jnp.max(jnp.abs(P), axis=0), col_a)
        d = 1.0 / jnp.sqrt(_safe(col))
        e = 1.0 / jnp.sqrt(_safe(row))
        P = d[:, None] * P * d[None, :]
        q = d * q
        gamma = 1.0 / _safe(jnp.maximum(jnp.mean(jnp.max(jnp.abs(P), axis=0)), jnp.max(jnp.abs(q))))
        return P * gamma, q * gamma, D * d, E * e, c * gamma

    init = (qp.P, qp.q, jnp.ones(n, qp.q.dtype), jnp.ones(m, qp.q.dtype), jnp.ones((), qp.q.dtype))
    P, q, D, E, c = jax.lax.fori_loop(0, sweeps, sweep, init)
    return QP(P, q, A.scale(E, D), _scale_bound(E, qp.l), _scale_bound(E, qp.u)), Scaling(D, E, c)


def _scale_bound(E, b):
    """E * b with infinite entries kept infinite and out of the derivative
    (a bare E * inf would send inf * 0 = NaN into every cotangent)."""
    finite = jnp.isfinite(b)
    return jnp.where(finite, E * jnp.where(finite, b, 0.0), b)


def _fold_row_rho(qp_s: QP, sc: Scaling, s: ADMMSettings) -> tuple[QP, Scaling]:
    """Per-row rho (x rho_eq_scale on equalities, rho_min on free rows
    [OSQP Sec. 5.2]) folded into the row scaling.

    ADMM with rho_i = rho w_i^2 on the rows of A is the same iteration as ADMM
    with the scalar rho on the rows w_i A_i (z and the bounds times w_i, y
    over w_i): folding w into E leaves one scalar rho in the loop, which
    runs a third faster on CPU than a per-row rho vector.
    """
    ref = jax.lax.stop_gradient(qp_s)
    eq = _equality_rows(ref)
    free = jnp.isinf(ref.l) & jnp.isinf(ref.u)
    w2 = jnp.where(eq, s.rho_eq_scale, jnp.where(free, s.rho_min / s.rho, 1.0))
    w = jax.lax.stop_gradient(jnp.sqrt(w2))
    A = as_operator(qp_s.A).scale(w, jnp.ones_like(qp_s.q))
    qp_w = QP(qp_s.P, qp_s.q, A, _scale_bound(w, qp_s.l), _scale_bound(w, qp_s.u))
    return qp_w, sc._replace(E=sc.E * w)


def _factor(qp: QP, rho, sigma) -> jax.Array:
    """K^-1 for K = P + sigma I + rho A'A, from its Cholesky factor.

    Stored as the explicit (symmetric) inverse: for n ~ 50 one n x n matvec
    per iteration is ~30 % faster than two triangular solves on CPU, and its
    error (cond(K) eps, K equilibrated by Ruiz) stays far below the
    tolerances (the 1e-9 tests check it).
    """
    n = qp.q.shape[0]
    K = qp.P + sigma * jnp.eye(n, dtype=qp.P.dtype) + rho * qp.A.gram(jnp.ones_like(qp.l))
    K_inv = cho_solve(cho_factor(K, lower=True), jnp.eye(n, dtype=K.dtype))
    return 0.5 * (K_inv + K_inv.T)


def _admm_step(qp: QP, s: ADMMSettings, K_inv, rho, x, z, y):
    """One ADMM iteration in the reduced form of [OSQP Alg. 1, lines 3-6]."""
    rhs = s.sigma * x - qp.q + qp.A.rmv(rho * z - y)
    x_t = K_inv @ rhs  # line 3 (x tilde; nu eliminated)
    z_t = qp.A.mv(x_t)  # line 4
    x_new = s.alpha * x_t + (1.0 - s.alpha) * x  # line 5
    z_relax = s.alpha * z_t + (1.0 - s.alpha) * z
    z_new = jnp.clip(z_relax + y / rho, qp.l, qp.u)  # line 6 (projection onto [l, u])
    y_new = y + rho * (z_relax - z_new)  # line 7
    return x_new, z_new, y_new


def _inf_norm(v):
    return jnp.max(jnp.abs(v), initial=0.0)


def _residuals(qp: QP, sc: Scaling, x, z, y):
    """Unscaled residuals and their tolerance scales [OSQP eqs. 24-26]."""
    Ax = qp.A.mv(x)
    Px = qp.P @ x
    Aty = qp.A.rmv(y)
    e_inv, d_inv, c_inv = 1.0 / sc.E, 1.0 / sc.D, 1.0 / sc.c
    prim = _inf_norm(e_inv * (Ax - z))
    dual = c_inv * _inf_norm(d_inv * (Px + qp.q + Aty))
    prim_scale = jnp.maximum(_inf_norm(e_inv * Ax), _inf_norm(e_inv * z))
    dual_scale = c_inv * jnp.maximum(
        jnp.maximum(_inf_norm(d_inv * Px), _inf_norm(d_inv * Aty)), _inf_norm(d_inv * qp.q)
    )
    return prim, dual, prim_scale, dual_scale


def _primal_infeasible(qp: QP, sc: Scaling, dy, eps) -> jax.Array:
    """Farkas certificate from the last dual step [OSQP Sec. 3.4, eq. 29]."""
    dy_u = sc.E * dy / sc.c  # unscaled
    # project onto the polar of the recession cone of [l, u]: an infinite
    # bound admits no dual growth towards it (as OSQP does before the test)
    dy_u = jnp.where(jnp.isinf(qp.u), jnp.minimum(dy_u, 0.0), dy_u)
    dy_u = jnp.where(jnp.isinf(qp.l), jnp.maximum(dy_u, 0.0), dy_u)
    dy = dy_u * sc.c / sc.E
    norm = _inf_norm(dy_u)
    at_dy = _inf_norm(qp.A.rmv(dy) / sc.D / sc.c)  # A_u' dy_u
    upper = jnp.where(dy_u > 0, (qp.u / sc.E) * dy_u, 0.0)
    lower = jnp.where(dy_u < 0, (qp.l / sc.E) * dy_u, 0.0)
    support = jnp.sum(upper) + jnp.sum(lower)
    return (norm > 1e-30) & (at_dy <= eps * norm) & (support <= -eps * norm)


def _dual_infeasible(qp: QP, sc: Scaling, dx, eps) -> jax.Array:
    """Unbounded-direction certificate from the last primal step [OSQP eq. 30]."""
    dx_u = sc.D * dx
    norm = _inf_norm(dx_u)
    p_dx = _inf_norm((qp.P @ dx) / sc.D / sc.c)
    q_dx = jnp.dot(qp.q, dx) / sc.c
    a_dx = qp.A.mv(dx) / sc.E
    tol = eps * norm
    ok_rows = jnp.where(
        jnp.isinf(qp.u) & jnp.isinf(qp.l),
        True,
        jnp.where(
            jnp.isinf(qp.u),
            a_dx >= -tol,
            jnp.where(jnp.isinf(qp.l), a_dx <= tol, jnp.abs(a_dx) <= tol),
        ),
    )
    return (norm > 1e-30) & (p_dx <= tol) & (q_dx <= -tol) & jnp.all(ok_rows)


def _update_status(qp, sc, s, state_xzy, dx, dy, it):
    x, z, y = state_xzy
    prim, dual, prim_scale, dual_scale = _residuals(qp, sc, x, z, y)
    solved = (prim <= s.eps_abs + s.eps_rel * prim_scale) & (dual <= s.eps_abs + s.eps_rel * dual_scale)
    bad = ~(jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(y)))
    status = jnp.where(
        bad,
        Status.NUMERICAL_ERROR,
        jnp.where(
            solved,
            Status.SOLVED,
            jnp.where(
                _primal_infeasible(qp, sc, dy, s.eps_pinf),
                Status.PRIMAL_INFEASIBLE,
                jnp.where(_dual_infeasible(qp, sc, dx, s.eps_dinf), Status.DUAL_INFEASIBLE, Status.RUNNING),
            ),
        ),
    )
    status = jnp.where((status == Status.RUNNING) & (it >= s.max_iter), Status.MAX_ITER, status)
    return status.astype(jnp.int32), prim, dual


def _adapt_rho(qp: QP, s: ADMMSettings, state: ADMMState) -> tuple[jax.Array, jax.Array]:
    """rho <- rho sqrt(scaled primal / scaled dual residual) [OSQP eq. 33]."""
    Ax, Px, Aty = qp.A.mv(state.x), qp.P @ state.x, qp.A.rmv(state.y)
    prim = _inf_norm(Ax - state.z) / (jnp.maximum(_inf_norm(Ax), _inf_norm(state.z)) + 1e-30)
    dual = _inf_norm(Px + qp.q + Aty) / (
        jnp.maximum(jnp.maximum(_inf_norm(Px), _inf_norm(Aty)), _inf_norm(qp.q)) + 1e-30
    )
    base = state.rho
    new = jnp.clip(base * jnp.sqrt(prim / (dual + 1e-30)), 1e-6, 1e6)
    change = (new > s.adaptive_rho_tolerance * base) | (new < base / s.adaptive_rho_tolerance)
    rho = jnp.where(change, new, base)
    K_inv = jnp.where(change, _factor(qp, rho, s.sigma), state.K_inv)
    return rho, K_inv


@dataclasses.dataclass(frozen=True)
class ADMM:
    """The solver's static options (hashable; changing one recompiles).

    check_every: ADMM steps between residual checks (the notes measured 25
      to save a quarter of the time against 10).
    scaling_sweeps: Ruiz sweeps (10 made the badly conditioned QPs accurate).
    adaptive_rho: OSQP's rho update at each check, with refactorisation.
    diff: "implicit" (KKT of the active set) or "unroll" (``unroll_iters``
      steps, differentiated by JAX).
    polish: OSQP's solution polishing (:meth:`polished`): the active set of
      ADMM's iterate solved exactly and mended by up to ``polish_passes``
      active-set steps to the QP's exact solution (``eps_polish``).
    """

    check_every: int = 25
    scaling_sweeps: int = 10
    adaptive_rho: bool = False
    polish: bool = False
    polish_passes: int = 40
    diff: str = "implicit"
    unroll_iters: int = 200

    def __post_init__(self):
        if self.diff not in ("implicit", "unroll"):
            raise ValueError(f"ADMM.diff = {self.diff!r}: allowed 'implicit' or 'unroll'")
        for name in ("check_every", "unroll_iters"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ADMM.{name} = {getattr(self, name)}: must be >= 1")
        if int(self.scaling_sweeps) < 0:
            raise ValueError(f"ADMM.scaling_sweeps = {self.scaling_sweeps}: must be >= 0")
        if int(self.polish_passes) < 0:
            raise ValueError(f"ADMM.polish_passes = {self.polish_passes}: must be >= 0")

    # -- jaxopt-style pieces -------------------------------------------------
    def scale(self, qp: QP, s: ADMMSettings) -> tuple[QP, Scaling]:
        """Ruiz equilibration, then the per-row rho folded into the rows."""
        qp_s, sc = ruiz_equilibrate(qp, self.scaling_sweeps)
        return _fold_row_rho(qp_s, sc, s)

    def init_state(
        self, qp_s: QP, sc: Scaling, s: ADMMSettings, init: QPSolution | None = None
    ) -> ADMMState:
        """Scaled starting point: zeros, or a warm start (x, z, y) in unscaled units."""
        n, m = qp_s.q.shape[0], qp_s.l.shape[0]
        dt = qp_s.q.dtype
        if init is None:
            x, z, y = jnp.zeros(n, dt), jnp.zeros(m, dt), jnp.zeros(m, dt)
        else:
            x = init.x / sc.D
            z = jnp.clip(init.z * sc.E, qp_s.l, qp_s.u)
            y = sc.c * init.y / sc.E
        rho = jnp.asarray(s.rho, dt)
        return ADMMState(
            x=x, z=z, y=y, dx=jnp.zeros(n, dt), dy=jnp.zeros(m, dt), rho=rho,
            K_inv=_factor(qp_s, rho, s.sigma), iterations=jnp.zeros((), jnp.int32),
            status=jnp.asarray(Status.RUNNING, jnp.int32),
            prim_res=jnp.asarray(jnp.inf, dt), dual_res=jnp.asarray(jnp.inf, dt),
            polished=jnp.asarray(False),
        )

    def update(self, qp_s: QP, sc: Scaling, s: ADMMSettings, state: ADMMState) -> ADMMState:
        """``check_every`` ADMM steps, then the residual and certificate checks."""

        def step(_, c):
            return _admm_step(qp_s, s, state.K_inv, state.rho, *c)

        # check_every - 1 plain steps, then one that also keeps the deltas
        # the infeasibility certificates need
        x0, z0, y0 = jax.lax.fori_loop(0, self.check_every - 1, step, (state.x, state.z, state.y))
        x, z, y = step(0, (x0, z0, y0))
        dx, dy = x - x0, y - y0
        it = state.iterations + self.check_every
        status, prim, dual = _update_status(qp_s, sc, s, (x, z, y), dx, dy, it)
        state = state._replace(
            x=x, z=z, y=y, dx=dx, dy=dy, iterations=it, status=status, prim_res=prim, dual_res=dual
        )
        if self.adaptive_rho:
            rho, K_inv = _adapt_rho(qp_s, s, state)
            state = state._replace(rho=rho, K_inv=K_inv)
        return state

    def polished(self, qp_s: QP, sc: Scaling, s: ADMMSettings, state: ADMMState) -> ADMMState:
        """Solution polishing [OSQP Sec. 4.3], carried to the QP's exact solution.

        ADMM's iterate meets the tolerances but is accurate only to them (along
        the weak directions of an ill-conditioned P, to far less, and where it
        stops depends on its warm start). The rows its z sits on a bound of
        start an active set S, and each pass (:func:`_polish_pass`) solves the
        equality-constrained QP on S exactly and mends S, up to
        ``polish_passes`` times. The first solution that is a KKT point to
        ``eps_polish`` in the scaled problem is kept: a strictly convex QP has
        one, so a polished solution does not depend on where ADMM started. A
        problem stopped at max_iter is polished too, and SOLVED if a pass
        reaches that point (an infeasible one has none). If none does, ADMM's
        iterate stays (``QPSolution.polished`` False).

        Under ``vmap`` (any nesting) the passes run in a
        :func:`~jaxcam.solvers.packed.packed_while_loop`: an infeasible
        problem, which runs all the passes, does not make every problem of
        the batch pay for them."""
        eq = _equality_rows(qp_s)
        # a problem stopped at max_iter is polished too: the exact KKT point, if the
        # passes find one, is its solution (SOLVED); infeasible ones have none.
        # One given max_iter 0 is one the caller wants no work on (the planner's
        # QPs of an unreachable motion): it is not polished either
        tried = (state.status == Status.SOLVED) | ((state.status == Status.MAX_ITER) & (s.max_iter > 0))
        passes = self.polish_passes
        problem = _PolishProblem(qp_s, s.eps_polish, eq, tried, _kkt_scale(qp_s))
        last = packed_while_loop(lambda pr, c: _polish_running(pr, c, passes), _polish_pass, problem,
                                 _polish_start(qp_s, eq, state))
        prim, dual, _, _ = _residuals(qp_s, sc, last.x, last.z, last.y)
        keep = last.found & tried
        pick = lambda new, old: jnp.where(keep, new, old)  # noqa: E731
        return state._replace(x=pick(last.x, state.x), z=pick(last.z, state.z), y=pick(last.y, state.y),
                              prim_res=pick(prim, state.prim_res), dual_res=pick(dual, state.dual_res),
                              status=jnp.where(keep, Status.SOLVED, state.status).astype(jnp.int32), polished=keep)

    def _solve(self, qp: QP, s: ADMMSettings, init: QPSolution | None) -> QPSolution:
        qp_s, sc = self.scale(qp, s)
        state = self.init_state(qp_s, sc, s, init)
        state = packed_while_loop(lambda _, st: st.status == Status.RUNNING,
                                  lambda d, st: self.update(*d, st), (qp_s, sc, s), state)
        if self.polish:
            state = self.polished(qp_s, sc, s, state)
        return _unscale(qp_s, state, sc)

    def _solve_unrolled(self, qp: QP, s: ADMMSettings, init: QPSolution | None) -> QPSolution:
        qp_s, sc = self.scale(qp, s)
        st = self.init_state(qp_s, sc, s, init)

        def step(c, _):
            x, z, y, _, _ = c
            xn, zn, yn = _admm_step(qp_s, s, st.K_inv, st.rho, x, z, y)
            return (xn, zn, yn, xn - x, yn - y), None

        (x, z, y, dx, dy), _ = jax.lax.scan(step, (st.x, st.z, st.y, st.dx, st.dy), None, self.unroll_iters)
        it = jnp.asarray(self.unroll_iters, jnp.int32)
        status, prim, dual = _update_status(qp_s, sc, s._replace(max_iter=0), (x, z, y), dx, dy, it)
        return _unscale(
            qp_s, st._replace(x=x, z=z, y=y, iterations=it, status=status, prim_res=prim, dual_res=dual), sc
        )

    def run(self, qp: QP, settings: ADMMSettings | None = None, init: QPSolution | None = None) -> QPSolution:
        """Solve one QP. ``init``: a previous :class:`QPSolution` to warm start from."""
        s = ADMMSettings() if settings is None else settings
        s = jax.tree_util.tree_map(jnp.asarray, s)
        qp = qp._replace(A=as_operator(qp.A))
        if self.diff == "unroll":
            return self._solve_unrolled(qp, s, init)
        return _implicit_core(self, qp, s, init)


# --- solution polishing: the active-set passes ----------------------------------------


def _equality_rows(qp_s: QP) -> jax.Array:
    """Rows with l = u (one-sided rows: inf < inf is false): the equality rows of
    :func:`_fold_row_rho`'s rho and of the polish's active set."""
    return qp_s.u - qp_s.l < 1e-10 * (1.0 + jnp.abs(qp_s.u))


class _PolishProblem(NamedTuple):
    """What a polish pass reads: the scaled QP, its KKT tolerance, its equality
    rows, whether it is polished at all and its KKT matrix's scale
    (:func:`_kkt_scale`, the same at every pass)."""

    qp: QP
    eps: jax.Array
    eq: jax.Array
    tried: jax.Array
    kkt_scale: jax.Array


class _PolishCarry(NamedTuple):
    """The active-set method's state between passes. ``active`` (m,) int32 as
    :attr:`QPSolution.active`; ``p`` the row being added (-1: none), its sign
    and its multiplier so far ``t_p``; the last solution on S (x, z, y);
    ``found``: it is a KKT point; ``done``: found, or no step helps."""

    active: jax.Array
    p: jax.Array
    sign_p: jax.Array
    t_p: jax.Array
    x: jax.Array
    z: jax.Array
    y: jax.Array
    found: jax.Array
    done: jax.Array
    passes: jax.Array


def _polish_start(qp_s: QP, eq, state: ADMMState) -> _PolishCarry:
    """S from ADMM's iterate: the rows its z sits on a bound of (and the equalities)."""
    at_u, at_l = state.z >= qp_s.u, state.z <= qp_s.l
    active = jnp.where(eq | at_u, 1, jnp.where(at_l, -1, 0)).astype(jnp.int32)
    return _PolishCarry(active, jnp.asarray(-1), jnp.asarray(1, jnp.int32), jnp.zeros((), qp_s.q.dtype),
                        state.x, state.z, state.y, jnp.asarray(False), jnp.asarray(False), jnp.zeros((), jnp.int32))


def _polish_running(pr: _PolishProblem, c: _PolishCarry, passes: int) -> jax.Array:
    return ~c.done & (c.passes <= passes) & pr.tried


def _polish_pass(pr: _PolishProblem, c: _PolishCarry) -> _PolishCarry:
    """One pass of the polish (:meth:`ADMM.polished`) on one problem.

    Solves the equality-constrained QP on the active set S exactly (the KKT
    system of :func:`_kkt_solver`, regularised, with iterative refinement),
    with the multiplier of the row p being added held, and mends S:

    * rows whose duals have the wrong sign leave S (ADMM's set holds nearly
      active rows that the exact solution does not);
    * then, as the dual active-set method of Goldfarb and Idnani (Math. Prog.
      27, 1983) does, the most violated row p is added: its multiplier grows
      along the KKT direction, with S's multipliers kept non-negative (a row
      whose multiplier reaches zero first leaves S and the step goes on),
      until p's bound holds. The dual objective rises at every step, so no
      set comes back (adding and dropping by sign alone cycled on the
      planner's swing QPs)."""
    qp_s, eq = pr.qp, pr.eq
    A = qp_s.A
    m = qp_s.l.shape[0]
    dt = qp_s.q.dtype
    active, p, sign_p, t_p = c.active, c.p, c.sign_p, c.t_p

    def unit(i, sign):
        return jnp.zeros(m, dt).at[i].set(sign)

    solve = _kkt_solver(qp_s, active, refine=POLISH_REFINE, scale=pr.kkt_scale)
    b = jnp.where(active > 0, qp_s.u, jnp.where(active < 0, qp_s.l, 0.0))
    # the solution on S with row p's multiplier t_p held (p < 0: none)
    held = jnp.where(p >= 0, t_p, 0.0) * A.rmv(unit(jnp.maximum(p, 0), sign_p))
    x, y = solve(-qp_s.q - held, b)
    Ax = A.mv(x)
    tol_p = pr.eps * (1.0 + _inf_norm(Ax))
    tol_d = pr.eps * (1.0 + _inf_norm(y))
    u = jnp.where(active != 0, active * y, 0.0)  # S's multipliers, >= 0 when right
    wrong = ~eq & (active != 0) & (u < -tol_d)
    violation = jnp.where(active == 0, jnp.maximum(Ax - qp_s.u, qp_s.l - Ax), 0.0)
    worst = jnp.argmax(violation)
    ok = ((p < 0) & ~jnp.any(wrong) & (violation[worst] <= tol_p)
          & jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(y)))
    # no row being added and some of the wrong sign: drop them; else add p (chosen now or before)
    drop_wrong = (p < 0) & jnp.any(wrong)
    new_p = jnp.where(p >= 0, p, worst)
    new_sign = jnp.where(p >= 0, sign_p, jnp.where(Ax[worst] > qp_s.u[worst], 1, -1))
    # the step along p's multiplier t: x + t dx, S's multipliers u + t du
    n_p = A.rmv(unit(new_p, new_sign))
    dx, dy = solve(-n_p, jnp.zeros(m, dt))
    du = jnp.where(active != 0, active * dy, 0.0)
    slope = n_p @ dx  # d g_p / dt = -dx' P dx <= 0
    g_p = new_sign * (Ax[new_p] - jnp.where(new_sign > 0, qp_s.u[new_p], qp_s.l[new_p]))
    t_full = jnp.where(slope < 0, g_p / -jnp.where(slope < 0, slope, -1.0), jnp.inf)
    blocking = ~eq & (active != 0) & (du < 0)
    ratios = jnp.where(blocking, jnp.maximum(u, 0.0) / -jnp.where(blocking, du, -1.0), jnp.inf)
    j = jnp.argmin(ratios)
    t_drop = ratios[j]
    add = t_full <= t_drop
    stuck = ~drop_wrong & ~ok & ~jnp.isfinite(t_full) & ~jnp.isfinite(t_drop)  # no step helps: infeasible
    keep_p = ok | drop_wrong
    nxt_active = jnp.where(ok, active, jnp.where(drop_wrong, jnp.where(wrong, 0, active),
                                                 jnp.where(add, active.at[new_p].set(new_sign),
                                                           active.at[j].set(0))))
    nxt_p = jnp.where(keep_p, p, jnp.where(add, -1, new_p))
    nxt_sign = jnp.where(keep_p, sign_p, new_sign)
    nxt_t = jnp.where(keep_p, t_p, jnp.where(p >= 0, t_p, 0.0) + jnp.where(add, t_full, t_drop))
    # z on the active bounds exactly: the active set _unscale reads (and differentiates) is this one
    z = jnp.where(active > 0, qp_s.u, jnp.where(active < 0, qp_s.l, jnp.clip(Ax, qp_s.l, qp_s.u)))
    return _PolishCarry(nxt_active, nxt_p, nxt_sign, nxt_t, x, z, y, ok, ok | stuck, c.passes + 1)


def _unscale(qp_s: QP, state: ADMMState, sc: Scaling) -> QPSolution:
    # the projection leaves z exactly on a bound where it clipped: that is
    # the active set (ADMM's y on free rows is rounding noise, not zero)
    at_u = state.z >= qp_s.u
    at_l = state.z <= qp_s.l
    active = jnp.where(at_u, 1, jnp.where(at_l, -1, 0)).astype(jnp.int8)
    return QPSolution(
        x=sc.D * state.x, z=state.z / sc.E, y=sc.E * state.y / sc.c, active=active, status=state.status,
        iterations=state.iterations, prim_res=state.prim_res, dual_res=state.dual_res, polished=state.polished,
    )


# --- optimality conditions and implicit differentiation ----------------------


def kkt_residuals(qp: QP, x, y) -> dict[str, jax.Array]:
    """Infinity norms of the KKT conditions of the QP at (x, y).

    stationarity P x + q + A'y = 0; primal feasibility l <= A x <= u;
    dual sign (y >= 0 only where the upper bound is active, y <= 0 at the
    lower); complementarity y+ (u - Ax) = 0 and y- (Ax - l) = 0.
    """
    A = as_operator(qp.A)
    Ax = A.mv(x)
    y_pos, y_neg = jnp.maximum(y, 0.0), jnp.minimum(y, 0.0)
    comp_u = jnp.where(jnp.isinf(qp.u), y_pos, y_pos * (qp.u - Ax))
    comp_l = jnp.where(jnp.isinf(qp.l), y_neg, y_neg * (Ax - qp.l))
    return {
        "stationarity": _inf_norm(qp.P @ x + qp.q + A.rmv(y)),
        "primal": _inf_norm(jnp.maximum(Ax - qp.u, 0.0) + jnp.maximum(qp.l - Ax, 0.0)),
        "complementarity": jnp.maximum(_inf_norm(comp_u), _inf_norm(comp_l)),
    }


def active_set_optimality(x, y, qp: QP, active) -> tuple[jax.Array, jax.Array]:
    """F(x, y; qp) = 0 at the solution, for a fixed active set.

    ``active`` (m,) in {+1, -1, 0} as :attr:`QPSolution.active`; a = active != 0.
    F_x = P x + q + A'(a y)          (stationarity)
    F_y = a (A x - b),  b = u on +1 rows, l on -1 rows (the active bound)
    Implicit differentiation solves dF = 0 for (dx, dy); the tests check F = 0.
    """
    on = active != 0
    a = on.astype(x.dtype)
    b = jnp.where(active > 0, qp.u, qp.l)
    b = jnp.where(on, b, 0.0)
    A = as_operator(qp.A)
    return qp.P @ x + qp.q + A.rmv(a * y), a * (A.mv(x) - b)


POLISH_REFINE = 4
"""Iterative refinements of each polish pass's KKT solves. Each one cuts the
solve's error about a thousandfold on the planner's swing QPs (delta 1e-8), so
four leave the polished solution within 4e-13 (relative) of eight's with half
the solves' products (measured in experiments/benchmarks/README.md, issue 19,
session 22). The implicit derivative solves exactly (:func:`_kkt_exact_solver`)."""


def _kkt_scale(qp: QP) -> jax.Array:
    """The scale of the KKT matrix that the regularisation of :func:`_kkt_solver` is relative to."""
    A = as_operator(qp.A)
    return 1.0 + _inf_norm(qp.P) + _inf_norm(A.abs_max(jnp.ones_like(qp.l), jnp.ones_like(qp.q))[0]) ** 2


def _kkt_solver(qp: QP, active, delta=1e-8, refine=8, scale=None):
    """A solve of K [wx; wy] = [rx; ry] for the (symmetric) active-set KKT
    matrix K = [[P, A_a'], [A_a, 0]] with identity rows for inactive duals,
    factored once.

    Regularised quasi-definite form [[P + dI, A_a'], [A_a, -dI]] reduced to
    the n x n Schur system P + dI + A_a'A_a / d (Cholesky), then iterative
    refinement against the exact K, as OSQP's solution polishing does.
    ``scale``: :func:`_kkt_scale` of ``qp``, computed here if not given.
    """
    active = active != 0
    A = as_operator(qp.A)
    a = active.astype(qp.q.dtype)
    n = qp.q.shape[0]
    d = delta * (_kkt_scale(qp) if scale is None else scale)
    M = qp.P + d * jnp.eye(n, dtype=qp.q.dtype) + A.gram(a / d)
    L = cho_factor(M, lower=True)[0]

    def solve(rx, ry):
        ry = jnp.where(active, ry, 0.0)

        def body(_, w):
            # the residual (bx, by) = r - K w, then the regularised solve of it:
            # cx = M^-1 (bx + A_a' by / d), cy = (A_a cx - by) / d on the active rows
            # (by on the others), in one product with A' and one with A: A wx is
            # carried (the sum of the corrections' A cx), and A_a' (by / d - wy) is
            # the residual's and the correction's A' terms together
            wx, wy, Awx = w
            by = jnp.where(active, ry - Awx, ry - wy)
            cx = cho_solve((L, True), rx - qp.P @ wx + A.rmv(a * (by / d - wy)))
            Acx = A.mv(cx)
            cy = jnp.where(active, (Acx - by) / d, by)
            return wx + cx, wy + cy, Awx + Acx

        # from w = 0 the first pass is the regularised solve itself, then ``refine``
        # refinements (one copy of the solve in the program: a smaller compile)
        zero = (jnp.zeros_like(rx), jnp.zeros_like(ry), jnp.zeros_like(ry))
        wx, wy, _ = jax.lax.fori_loop(0, refine + 1, body, zero)
        return wx, wy

    return solve


def _kkt_exact_solver(qp: QP, active):
    """The solve with the active-set KKT matrix K = [[P, A_a'], [A_a, 0]]
    (identity rows for the inactive duals) that the implicit derivative
    needs, without :func:`_kkt_solver`'s regularisation: the Schur complement
    of the active rows, S = A_a M^-1 A_a' with M = P + rho A_a'A_a (positive
    definite where the QP's solution is strict on the active set, P only
    semidefinite included; adding rho A_a'(A_a w_x - r_y) = 0 to the first
    block row leaves the solution as it is), both by Cholesky. The swing QPs'
    K reaches a condition number of 1e11 (nearly dependent active rows),
    where the regularised solve's refinements contract by about
    1 - sigma_min / delta, next to nothing: the polish does not see it (its
    active-set passes check the KKT residual), a derivative would
    (experiments/benchmarks/README.md, issue 20). Formed once per
    differentiated QP."""
    A = as_operator(qp.A)
    n, dt = qp.q.shape[0], qp.q.dtype
    a = (active != 0).astype(dt)
    Ad = a[:, None] * jax.vmap(A.mv, in_axes=1, out_axes=1)(jnp.eye(n, dtype=dt))  # A_a, (m, n)
    AtA = Ad.T @ Ad
    rho = jnp.max(jnp.abs(qp.P)) / jnp.maximum(jnp.max(jnp.abs(AtA)), jnp.finfo(dt).tiny)
    LM = cho_factor(qp.P + rho * AtA, lower=True)
    MiAt = cho_solve(LM, Ad.T)  # M^-1 A_a'
    S = Ad @ MiAt
    S = 0.5 * (S + S.T) + jnp.diag(1.0 - a) + 1e-14 * jnp.max(jnp.abs(jnp.diag(S))) * jnp.eye(S.shape[0], dtype=dt)
    LS = cho_factor(S, lower=True)

    def solve(rx, ry):
        ry_a = a * ry
        t = cho_solve(LM, rx + rho * (Ad.T @ ry_a))
        u = cho_solve(LS, Ad @ t - ry_a)  # the active rows' duals, zero on the rest
        return t - MiAt @ u, u + (1.0 - a) * ry

    return solve


def _implicit_core(solver: ADMM, qp: QP, s: ADMMSettings, init) -> QPSolution:
    """:meth:`ADMM.run` with ``diff="implicit"``: the solve, its (x, y)
    differentiated in qp, in both modes, by the implicit function theorem on
    the KKT conditions of the solution's active set
    (:func:`active_set_optimality`, :func:`jaxcam.solvers.implicit.root`), each
    derivative one solve with the KKT matrix (:func:`_kkt_exact_solver`,
    symmetric; identity rows for the inactive duals, whose derivative is
    zero). z = A x takes its derivative from x and A."""

    def run(init, qp):
        s, warm = init
        sol = solver._solve(qp, s, warm)
        return (sol.x, sol.y), sol

    def optimality(xy, qp, sol):
        return active_set_optimality(*xy, qp, sol.active)

    def linear_solve(xy, qp, sol):
        kkt = _kkt_exact_solver(qp, sol.active)
        return (lambda matvec, b: kkt(*b)), None

    def z_jvp(xy, qp, sol, xy_dot, qp_dot):
        _, z_dot = jax.jvp(lambda x, A: A.mv(x), (xy[0], qp.A), (xy_dot[0], qp_dot.A))
        return implicit.zero_tangents(sol)._replace(z=z_dot)

    (x, y), sol = implicit.root(run, optimality, linear_solve, z_jvp)((s, init), qp)
    return sol._replace(x=x, y=y)
