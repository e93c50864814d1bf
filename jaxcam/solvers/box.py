"""An augmented Lagrangian with projected quasi-Newton steps, for small
smooth problems on a box: gait design by gradient (issue 20).

    minimise f(x)  subject to  c(x) >= 0 (m smooth constraints),  lo <= x <= hi.

The constraints are held by the augmented Lagrangian of Powell, Hestenes
and Rockafellar for inequalities (Nocedal and Wright, Numerical
Optimization, 2nd ed., eq. 17.65),

    L_A(x; lambda, rho) = f(x) + sum_i psi(c_i(x), lambda_i, rho),
    psi(c, l, rho) = -l c + rho c^2 / 2   if c <= l / rho,   -l^2 / (2 rho) otherwise,

with the multiplier update lambda <- max(0, lambda - rho c(x)) (eq. 17.66)
and rho grown where the violation did not shrink by a quarter. The box is
held exactly: L_A is minimised by projected quasi-Newton steps (a Newton
direction on the variables that are free of their bounds, Bertsekas'
projected Newton rule of identifying the bound-active set, then an Armijo
backtracking search along the projected path), in box-normalised variables
u = (x - lo) / (hi - lo), so that variables of different units (metres,
seconds, QP weights) take comparable steps. The Hessian of L_A is
structured: B + rho sum_i grad c_i grad c_i' over the constraints in
psi's quadratic branch (the Gauss-Newton part, exact from the Jacobian,
which a linear objective would leave a plain BFGS without), B a damped
BFGS approximation of the rest (Powell's damping, Nocedal and Wright
Procedure 18.2) from the gradient changes less that known part.

One ``lax.while_loop`` holds the whole run, each pass one evaluation of
(f, c) and its Jacobian (``jax.jacfwd``: the planner's outputs are few and its
variables fewer): a trial point is accepted or backtracked, and an accepted
one either steps on or, where the projected gradient of L_A is below
``tol``, updates the multipliers. So ``fun`` is traced once, ``run`` is
jittable and vmappable (the batched form: one problem per gait), and every
number of :class:`BoxSettings` is traced (a change does not recompile).
Outcomes are :class:`BoxStatus` codes, never exceptions: a trial point where
f or c is not finite is backtracked like one that does not decrease L_A, and
the step radius (the largest move of a step) follows the steps taken, so
that a search bounded by such a region (a gait the IK cannot reach, beyond
the last reachable one) closes in on its edge instead of trying the same
long step again and again.
A line search that backtracks below ``step_tol`` has collapsed: L_A does not
decrease along its direction at any step the trials resolve, at the edge of
no values or at a kink (the plan is smooth only piecewise: on the short
walk's frontier the acceleration margin's slope changes from about -27 to
-200 per box width within 1e-4 of it). Where the last trial had values, the
search starts again, once per point, along the two-gradient direction of
:func:`_bundle`, a descent direction on both sides of the kink. A search
that collapses otherwise, or after ``max_bundles`` such restarts since the
last multiplier update, ends the inner minimisation: the outer step
(multipliers and penalty) is taken there, with B and the radius reset, and
where the point meets every constraint and the outer step would change
nothing, the run ends ``STALLED``. (Session 25's solver stopped only at the
edge of no values; at a kink its accepted steps shrank to round-off and the
run spent its budget at one point.)
A run cut short (``MAX_ITER``, ``STALLED``) may end where the augmented
Lagrangian still lets the constraints be violated; ``BoxResult.x_feasible``
is the best point evaluated that meets every constraint (c >= 0 exactly).
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class BoxStatus(enum.IntEnum):
    """Outcome of :meth:`AugmentedLagrangian.run` (int32 in :class:`BoxResult`)."""

    RUNNING = 0
    SOLVED = 1  # feasible to constraint_tol and stationary to tol
    MAX_ITER = 2  # max_evals evaluations spent first
    INFEASIBLE = 3  # rho reached rho_max with the constraints still violated
    NUMERICAL_ERROR = 4  # f or c not finite at the start
    LINE_SEARCH_FAILED = 5  # no decrease along a descent direction (a non-smooth or noisy f)
    STALLED = 6  # a line search fell below step_tol where the constraints are met (a kink, the edge of no values)


class BoxSettings(NamedTuple):
    """Numeric settings, all traced (batchable, never recompile)."""

    tol: float = 1e-6  # projected gradient of the Lagrangian, inf norm, box-normalised variables
    constraint_tol: float = 1e-6  # largest violation max(0, -c_i) that counts as feasible
    max_evals: int = 200  # evaluations of (f, c) and its Jacobian
    rho: float = 10.0  # the initial penalty
    rho_growth: float = 10.0  # where the violation did not fall by a quarter
    rho_max: float = 1e8
    armijo: float = 1e-4  # sufficient decrease
    backtrack: float = 0.5  # step factor per backtracking trial
    max_backtrack: int = 30
    radius: float = 0.1  # the first step's largest move, a share of the box (then doubled or cut, below)
    step_tol: float = 1e-6  # a line search backtracked below this (inf norm, share of the box) has collapsed
    max_bundles: int = 3  # two-gradient searches (_bundle) between multiplier updates


class BoxResult(NamedTuple):
    x: jax.Array  # (n,) the last accepted point
    f: jax.Array  # f(x)
    c: jax.Array  # (m,) c(x)
    multipliers: jax.Array  # (m,) lambda >= 0 of c >= 0
    status: jax.Array  # BoxStatus
    evaluations: jax.Array  # of (f, c) with its Jacobian
    outer: jax.Array  # multiplier updates
    violation: jax.Array  # max(0, -min c)
    stationarity: jax.Array  # inf norm of the projected gradient of the Lagrangian (normalised)
    start_feasible: jax.Array  # bool: c(x0) >= -constraint_tol (x0 projected onto the box)
    x_feasible: jax.Array  # (n,) the evaluated point of least f with every c_i >= 0 (x0 if there is none)
    f_feasible: jax.Array  # its f (inf if there is none)
    feasible_found: jax.Array  # bool: some evaluated point had every c_i >= 0


def _psi(c, lam, rho):
    """The PHR term of one constraint c >= 0 and its derivative in c."""
    inner = c <= lam / rho
    val = jnp.where(inner, -lam * c + 0.5 * rho * c * c, -0.5 * lam * lam / rho)
    return val, jnp.where(inner, -lam + rho * c, 0.0)


def _lagrangian(f, df, c, dc, lam, rho):
    """L_A and its gradient from f, c and their gradients (no evaluation)."""
    val, dpsi = _psi(c, lam, rho)
    return f + jnp.sum(val), df + dpsi @ dc


def _projected_gradient(u, g):
    """u - P(u - g) on [0, 1]^n: zero exactly at a stationary point of the box problem."""
    return u - jnp.clip(u - g, 0.0, 1.0)


class _State(NamedTuple):
    u: jax.Array  # accepted point (normalised)
    f: jax.Array
    df: jax.Array  # gradient in u
    c: jax.Array
    dc: jax.Array  # (m, n) Jacobian in u
    L: jax.Array  # L_A at u
    g: jax.Array  # its gradient
    B: jax.Array  # BFGS approximation of L_A's Hessian less its Gauss-Newton part (normalised)
    fresh: jax.Array  # bool: B is the identity (no curvature pair yet)
    lam: jax.Array
    rho: jax.Array
    viol_last: jax.Array  # the violation at the last multiplier update
    ut: jax.Array  # the next trial point
    d: jax.Array  # the search direction
    alpha: jax.Array  # the trial's step along d
    radius: jax.Array  # the largest move of a step (inf norm, normalised)
    backtracks: jax.Array
    bundled: jax.Array  # bool: d is the two-gradient direction of a collapsed search (_bundle)
    bundles: jax.Array  # two-gradient searches since the last multiplier update
    evaluations: jax.Array
    outer: jax.Array
    status: jax.Array
    start_feasible: jax.Array
    u_feasible: jax.Array  # the best strictly feasible point evaluated (BoxResult.x_feasible)
    f_feasible: jax.Array


@dataclasses.dataclass(frozen=True)
class AugmentedLagrangian:
    """``fun(x, theta) -> (f, c)``: a scalar objective and an (m,) array of
    constraints c >= 0, both differentiable in x (``jax.jacfwd``)."""

    fun: Callable[[jax.Array, Any], tuple[jax.Array, jax.Array]]

    def run(self, x0, lo, hi, theta: Any = None, settings: BoxSettings | None = None) -> BoxResult:
        """Minimise from ``x0`` (projected onto the box) on [lo, hi] (finite,
        lo < hi). Jittable and vmappable; checks the box's shapes and, where
        its values are concrete, that it is finite and not empty."""
        s = BoxSettings() if settings is None else settings
        x0, lo, hi = (jnp.asarray(a, float) for a in (x0, lo, hi))
        if not (x0.ndim == 1 and lo.shape == x0.shape and hi.shape == x0.shape):
            raise ValueError(f"x0, lo, hi: need three (n,) arrays, got {x0.shape}, {lo.shape}, {hi.shape}")
        _check_box(lo, hi)
        width = hi - lo
        to_x = lambda u: lo + width * u  # noqa: E731

        def evaluate(u):
            (f, c), (df, dc) = _value_and_jacobian(lambda u: self.fun(to_x(u), theta), u)
            ok = jnp.isfinite(f) & jnp.all(jnp.isfinite(c)) & jnp.all(jnp.isfinite(df)) & jnp.all(jnp.isfinite(dc))
            return f, df, c, dc, ok

        u0 = jnp.clip((x0 - lo) / width, 0.0, 1.0)
        n = u0.shape[0]
        m = jax.eval_shape(lambda u: self.fun(to_x(u), theta), u0)[1].shape[0]
        z = jnp.zeros((), u0.dtype)
        # the start is the loop's first trial: ``fun`` and its Jacobian appear once
        # in the program (they are all of its compile time)
        st = _State(u0, z, jnp.zeros(n, u0.dtype), jnp.zeros(m, u0.dtype), jnp.zeros((m, n), u0.dtype), z,
                    jnp.zeros(n, u0.dtype), jnp.eye(n, dtype=u0.dtype), jnp.asarray(True), jnp.zeros(m, u0.dtype),
                    jnp.asarray(s.rho, u0.dtype), z, u0, jnp.zeros_like(u0), jnp.ones((), u0.dtype),
                    jnp.asarray(s.radius, u0.dtype), jnp.zeros((), jnp.int32), jnp.asarray(False),
                    jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32),
                    jnp.zeros((), jnp.int32), jnp.asarray(BoxStatus.RUNNING, jnp.int32), jnp.asarray(False),
                    u0, jnp.asarray(jnp.inf, u0.dtype))

        def start(st, f, df, c, dc, ok):
            L, g = _lagrangian(f, df, c, dc, st.lam, st.rho)
            viol = violation(c)
            st = st._replace(f=f, df=df, c=c, dc=dc, L=L, g=g, viol_last=viol, evaluations=st.evaluations + 1,
                             status=jnp.where(ok, BoxStatus.RUNNING, BoxStatus.NUMERICAL_ERROR).astype(jnp.int32),
                             start_feasible=viol <= s.constraint_tol)
            return jax.lax.cond(st.status == BoxStatus.RUNNING, lambda st: _next(st, s), lambda st: st, st)

        def body(st):
            f, df, c, dc, ok = evaluate(st.ut)
            # whatever the search does with it, a trial that meets every constraint and
            # lowers f is the best feasible point so far (the answer of a run cut short)
            better = ok & jnp.all(c >= 0.0) & (f < st.f_feasible)
            st = st._replace(u_feasible=jnp.where(better, st.ut, st.u_feasible),
                             f_feasible=jnp.where(better, f, st.f_feasible))
            return jax.lax.cond(st.evaluations == 0, start, lambda st, *a: _after_trial(st, s, *a),
                                st, f, df, c, dc, ok)

        def running(st):
            return (st.status == BoxStatus.RUNNING) & (st.evaluations < jnp.maximum(s.max_evals, 1))

        st = jax.lax.while_loop(running, body, st)
        status = jnp.where(st.status == BoxStatus.RUNNING, BoxStatus.MAX_ITER, st.status).astype(jnp.int32)
        return BoxResult(to_x(st.u), st.f, st.c, st.lam, status, st.evaluations, st.outer, violation(st.c),
                         _stationarity(st), st.start_feasible, to_x(st.u_feasible), st.f_feasible,
                         jnp.isfinite(st.f_feasible))


def _value_and_jacobian(fun, u):
    """((f, c), (df, dc)) of ``fun(u) -> (f, c)``, forward mode (one evaluation)."""
    def stacked(u):
        f, c = fun(u)
        y = jnp.concatenate([jnp.reshape(f, (1,)), jnp.reshape(c, (-1,))])
        return y, y

    J, y = jax.jacfwd(stacked, has_aux=True)(u)
    return (y[0], y[1:]), (J[0], J[1:])


def violation(c):
    """max(0, -min c): how far the constraints c >= 0 are violated (0 for none)."""
    return jnp.maximum(0.0, -jnp.min(c, initial=jnp.inf))


def _stationarity(st: _State):
    """The projected gradient of the Lagrangian f - lambda' c, where lambda is
    the updated multiplier max(0, lambda - rho c) (what the next outer pass would use)."""
    lam = jnp.maximum(0.0, st.lam - st.rho * st.c)
    return jnp.max(jnp.abs(_projected_gradient(st.u, st.df - lam @ st.dc)), initial=0.0)


def _gauss_newton(dc, c, lam, rho):
    """rho sum_i grad c_i grad c_i' over the constraints in psi's quadratic
    branch (c_i <= lambda_i / rho): L_A's Hessian less the objective's and
    the constraints' own curvature."""
    on = (c <= lam / rho).astype(dc.dtype)
    return rho * (dc * on[:, None]).T @ dc


def _direction(st: _State):
    """The projected Newton direction at st.u with the structured Hessian
    B + :func:`_gauss_newton`, solved on the free variables (those not held at
    a bound by the gradient), zero on the rest."""
    u, g = st.u, st.g
    held = ((u <= 0.0) & (g > 0.0)) | ((u >= 1.0) & (g < 0.0))
    free = (~held).astype(u.dtype)
    M = st.B + _gauss_newton(st.dc, st.c, st.lam, st.rho)
    M = M * free[:, None] * free[None, :] + jnp.diag(1.0 - free)
    d = -jnp.linalg.solve(M, g * free) * free
    return jnp.where(jnp.dot(d, g) < 0.0, d, -g * free)  # M is positive definite; this guards round-off


def _next(st: _State, s: BoxSettings, collapsed=False) -> _State:
    """From an accepted point: update the multipliers where L_A is stationary,
    stop where the problem is solved or infeasible, else the next trial.

    ``collapsed``: the line search from st.u shrank below step_tol without a
    decrease of L_A (module docstring): the inner minimisation has gone as
    far as it can, and the outer step is taken as if L_A were stationary,
    with B and the radius reset; where that would change nothing (the
    constraints met to constraint_tol and their multipliers complementary)
    the run ends STALLED."""
    pg = jnp.max(jnp.abs(_projected_gradient(st.u, st.g)), initial=0.0)
    inner_done = (pg <= s.tol) | collapsed
    viol = violation(st.c)
    complementary = jnp.max(jnp.abs(jnp.minimum(st.lam, jnp.maximum(st.c, 0.0))), initial=0.0) <= s.constraint_tol
    solved = inner_done & (viol <= s.constraint_tol) & (_stationarity(st) <= s.tol) & complementary
    stalled = collapsed & ~solved & (viol <= s.constraint_tol) & complementary
    # multipliers and penalty (only where L_A is stationary and the problem not solved)
    upd = inner_done & ~solved & ~stalled
    lam = jnp.where(upd, jnp.maximum(0.0, st.lam - st.rho * st.c), st.lam)
    grow = upd & (viol > 0.25 * st.viol_last) & (viol > s.constraint_tol)
    rho = jnp.where(grow, st.rho * s.rho_growth, st.rho)
    infeasible = grow & (st.rho >= s.rho_max)
    L, g = _lagrangian(st.f, st.df, st.c, st.dc, lam, rho)
    eye = jnp.eye(st.u.shape[0], dtype=st.u.dtype)
    st = st._replace(lam=lam, rho=rho, L=L, g=g, viol_last=jnp.where(upd, viol, st.viol_last),
                     outer=st.outer + upd.astype(jnp.int32),
                     B=jnp.where(collapsed, eye, st.B), fresh=st.fresh | collapsed, bundled=jnp.asarray(False),
                     radius=jnp.where(collapsed, jnp.maximum(st.radius, s.radius), st.radius),
                     bundles=jnp.where(upd, 0, st.bundles))
    status = jnp.where(solved, BoxStatus.SOLVED,
                       jnp.where(infeasible, BoxStatus.INFEASIBLE,
                                 jnp.where(stalled, BoxStatus.STALLED, st.status)))
    return _search(st)._replace(status=status.astype(jnp.int32))


def _search(st: _State, d=None) -> _State:
    """A new line search from st.u along ``d`` (default :func:`_direction`),
    cut to the step radius, full step first."""
    d = _direction(st) if d is None else d
    size = jnp.max(jnp.abs(d), initial=0.0)
    d = d * jnp.minimum(1.0, st.radius / jnp.where(size > 0.0, size, 1.0))
    return st._replace(d=d, ut=jnp.clip(st.u + d, 0.0, 1.0), alpha=jnp.ones_like(st.alpha),
                       backtracks=jnp.zeros_like(st.backtracks))


def _bundle(u, g, g_trial):
    """The direction of a search that collapsed at u: minus the least-norm
    convex combination w of L_A's gradient g at u and g_trial at the last
    trial, within step_tol of u (across a kink where the two differ), with
    the variables that w holds at a bound fixed. Since g'w >= |w|^2 and
    g_trial'w >= |w|^2, it is a descent direction on both sides of the kink
    (the two-sample case of gradient sampling; Burke, Lewis and Overton,
    SIAM J. Optim. 15, 2005)."""
    dg = g_trial - g
    dd = jnp.dot(dg, dg)
    tau = jnp.clip(-jnp.dot(g, dg) / jnp.where(dd > 0.0, dd, 1.0), 0.0, 1.0)
    w = g + tau * dg
    held = ((u <= 0.0) & (w > 0.0)) | ((u >= 1.0) & (w < 0.0))
    return jnp.where(held, 0.0, -w)


def _after_trial(st: _State, s: BoxSettings, f, df, c, dc, ok) -> _State:
    """Accept the trial point (Armijo along the projected path, BFGS update) or backtrack."""
    L, g = _lagrangian(f, df, c, dc, st.lam, st.rho)
    step = st.ut - st.u
    accept = ok & (L <= st.L + s.armijo * jnp.dot(st.g, step))
    evaluations = st.evaluations + 1

    def accepted(st):
        # the curvature pair on the variables that moved freely (a variable held at
        # its bound has no step, and its gradient's change says nothing of B's),
        # less the Gauss-Newton part that the direction adds exactly
        moved = (step != 0.0).astype(step.dtype)
        y = (g - st.g - _gauss_newton(dc, c, st.lam, st.rho) @ step) * moved
        B = _damped_bfgs(st.B, step, y, st.fresh)
        curved = jnp.dot(step, step) > 0.0
        # the step radius: doubled after a full step that it held back, else the step taken
        # (a quasi-Newton step of a nearly linear L_A, as far from the optimum as the
        # box, would otherwise be tried and backtracked at every iteration)
        moved_by = jnp.max(jnp.abs(step), initial=0.0)
        held = (st.backtracks == 0) & (jnp.max(jnp.abs(st.d), initial=0.0) >= st.radius * (1.0 - 1e-12))
        radius = jnp.where(held, jnp.minimum(2.0 * st.radius, 1.0),
                           jnp.where(st.backtracks == 0, st.radius, jnp.maximum(moved_by, 1e-12)))
        new = st._replace(u=st.ut, f=f, df=df, c=c, dc=dc, L=L, g=g, B=jnp.where(curved, B, st.B),
                          fresh=st.fresh & ~curved, evaluations=evaluations, radius=radius,
                          bundled=jnp.asarray(False))
        return _next(new, s)

    def backtracked(st):
        # the minimiser of the quadratic through L_A(u), its slope and L_A(trial),
        # kept within [0.1, 0.5] of the step (a quarter where the trial is not finite)
        slope = jnp.dot(st.g, step)
        curv = L - st.L - slope
        shrink = jnp.where(ok & (curv > 0.0), -slope / jnp.where(curv > 0.0, 2.0 * curv, 1.0), 0.25)
        alpha = st.alpha * jnp.clip(shrink, 0.1, 0.5)
        failed = st.backtracks + 1 > s.max_backtrack
        # the next trial would move less than step_tol: the search has collapsed (module
        # docstring). Once per point, where the last trial had values, it starts again
        # along the two-gradient direction (_bundle); else the outer step (_next)
        collapsed = ~failed & (alpha * jnp.max(jnp.abs(st.d), initial=0.0) < s.step_tol)
        d_bundle = _bundle(st.u, st.g, g)
        bundle = collapsed & ok & ~st.bundled & (st.bundles < s.max_bundles) & \
            (jnp.max(jnp.abs(d_bundle), initial=0.0) > s.tol)
        back = st._replace(alpha=alpha, backtracks=st.backtracks + 1, evaluations=evaluations,
                           ut=jnp.clip(st.u + alpha * st.d, 0.0, 1.0))
        # a failed search along a quasi-Newton direction starts again from B = I;
        # one from B = I is the end
        eye = jnp.eye(st.u.shape[0], dtype=st.u.dtype)
        restart = _search(st._replace(B=eye, fresh=jnp.asarray(True), evaluations=evaluations,
                                      bundled=jnp.asarray(False)))
        along = _search(st._replace(evaluations=evaluations, bundled=jnp.asarray(True), bundles=st.bundles + 1),
                        d_bundle)
        outer = _next(st._replace(evaluations=evaluations), s, collapsed=True)
        out = jax.tree_util.tree_map(
            lambda r, b, o, k: jnp.where(failed, r, jnp.where(bundle, b, jnp.where(collapsed, o, k))),
            restart, along, outer, back)
        status = jnp.where(failed & st.fresh, BoxStatus.LINE_SEARCH_FAILED, out.status)
        return out._replace(status=status.astype(jnp.int32))

    return jax.lax.cond(accept, accepted, backtracked, st)


def _damped_bfgs(B, s, y, fresh):
    """The BFGS update of the Hessian approximation B with the step s and the
    gradient change y, damped (Nocedal and Wright Procedure 18.2: y moved
    towards B s where s'y < 0.2 s'B s, so that B stays positive definite), B
    first scaled to y'y / s'y (their eq. 6.20, for B) where it is the identity."""
    n = B.shape[0]
    sy0, yy = jnp.dot(s, y), jnp.dot(y, y)
    B = jnp.where(fresh & (sy0 > 0.0), yy / jnp.where(sy0 > 0.0, sy0, 1.0) * jnp.eye(n, dtype=B.dtype), B)
    Bs = B @ s
    sBs = jnp.dot(s, Bs)
    sy = jnp.dot(s, y)
    theta = jnp.where(sy >= 0.2 * sBs, 1.0, 0.8 * sBs / jnp.where(sBs - sy != 0.0, sBs - sy, 1.0))
    r = theta * y + (1.0 - theta) * Bs
    sr = jnp.dot(s, r)
    ok = (sBs > 0.0) & (sr > 0.0)
    new = B - jnp.outer(Bs, Bs) / jnp.where(ok, sBs, 1.0) + jnp.outer(r, r) / jnp.where(ok, sr, 1.0)
    return jnp.where(ok, new, B)


def _check_box(lo, hi):
    """lo < hi, both finite, where the values are concrete (outside jit)."""
    try:
        lo_v, hi_v = np.asarray(lo), np.asarray(hi)
    except jax.errors.TracerArrayConversionError:
        return
    bad = ~np.isfinite(lo_v) | ~np.isfinite(hi_v) | (lo_v >= hi_v)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"bounds[{i}] = [{lo_v[i]}, {hi_v[i]}]: need finite lo < hi")
