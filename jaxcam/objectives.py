"""Differentiable outputs of a converged plan: what a gradient reads (issue 20).

:func:`plan_outputs` runs Algorithm 1 to its fixed point with the implicit
derivative (:func:`jaxcam.planner.plan_cam`, ``diff="implicit"``), tracks the
planned motion at dense samples by IK (:func:`jaxcam.validate.dense_motion_of`;
each IK differentiated by its own implicit rule) and returns the offsets, the
swing waypoints, the CAM and its rate, the CoP error and a smooth margin for
each limit of the sweep's feasibility check (:func:`jaxcam.sweep.verdict`).
``jax.grad``, ``jax.jacfwd`` and ``jax.vmap`` of any of them go through the
whole plan, with respect to the gait parameters and the traced settings
(QP weights, limit scales).

A margin is at or above zero where its limit holds. The hard margins take
the maximum of a ratio (or the minimum of a distance) over samples, which
is not differentiable where the argmax moves. The smooth ones replace the
maximum by the log-sum-exp soft maximum at a temperature T (:func:`soft_max`),

    max_i x_i  <=  T log sum_i exp(x_i / T)  <=  max_i x_i + T log n,

so a smooth margin is never above its hard margin, and falls short of it by
at most T log n (n the entries reduced; in practice by T log of the number
of entries within a few T of the maximum). A smooth margin at or above zero
therefore means that the hard check holds at the same samples: what a
constrained optimizer (:mod:`jaxcam.optimize`) needs. The temperatures are
traced (:class:`SmoothSettings`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from jaxcam import gait, planner, validate
from jaxcam.solvers import Status


def soft_max(x: jax.Array, temperature, where: jax.Array | None = None) -> jax.Array:
    """T log sum exp(x / T) over the entries of ``x`` where ``where`` (all by
    default): at least max(x) and at most max(x) + T log n (module
    docstring). Entries outside ``where`` may be anything, inf and NaN
    included: they take no part, in value or derivative. No entry: -inf."""
    x = jnp.asarray(x)
    w = jnp.ones(x.shape, bool) if where is None else jnp.broadcast_to(where, x.shape)
    safe = jnp.where(w, x, 0.0)  # a masked entry's inf or NaN reaches neither value nor derivative
    return temperature * logsumexp(safe / temperature, b=w.astype(x.dtype))


def soft_min(x: jax.Array, temperature, where: jax.Array | None = None) -> jax.Array:
    """-:func:`soft_max` (-x): at most min(x), at least min(x) - T log n."""
    return -soft_max(-jnp.asarray(x), temperature, where)


class SmoothSettings(NamedTuple):
    """Temperatures of the soft maxima (traced: a change does not recompile)."""

    ratio: float = 2e-3  # of the joint and friction ratios (dimensionless)
    cop: float = 1e-4  # m, of the CoP's distance to the sole's edge


LIMITS = ("qdot", "qddot", "torque", "friction", "cop")
"""The limits with a margin, in the order of the sweep's reasons
(:data:`jaxcam.sweep.REASONS`): joint velocity, acceleration and torque
ratio at most 1, friction ratio at most 1, the CoP at least ``cop_margin``
inside the stance sole in single support."""


class Margins(NamedTuple):
    """One number per limit (:data:`LIMITS`), at or above zero where it holds."""

    qdot: jax.Array  # 1 - max |q_dot| / q_dot_max over the leg joints and samples
    qddot: jax.Array  # 1 - max |q_ddot| / q_ddot_max
    torque: jax.Array  # 1 - max |tau| / tau_max over the motors
    friction: jax.Array  # 1 - max |f_xy| / (mu f_z) over the loaded soles
    cop: jax.Array  # m, min distance of the CoP to the stance sole's edge (single support) - cop_margin

    def min(self) -> jax.Array:
        """The smallest margin (the CoP's in metres, the others dimensionless)."""
        return jnp.min(jnp.stack(list(self)), axis=0)


class PlanOutputs(NamedTuple):
    """A converged plan's differentiable outputs (:func:`plan_outputs`)."""

    delta_e_xy: jax.Array  # (n_w, 2) eCMP offsets, eq. (10)
    W: jax.Array  # (n_steps, 3 n_sw, 6) swing waypoints
    t: jax.Array  # (N,) the dense samples
    cam: jax.Array  # (N, 3) CAM of the multi-body motion, eq. (19)
    cam_rate: jax.Array  # (N, 3) its rate, eq. (20)
    cop_error: jax.Array  # (N, 2) multi-body CoP (eq. 6) - desired CoP, zero outside single support
    cop_error_rms: jax.Array  # m, RMS of |cop_error| over single support
    speed: jax.Array  # m/s, mean step length / (t_ss + t_ds + t_flight)
    margins: Margins  # smooth (soft maxima)
    hard: Margins  # the same limits by the hard maxima (the sweep's checks)
    converged: jax.Array  # bool: Algorithm 1 reached its tolerance (always, for the baseline)
    qp_solved: jax.Array  # bool: every swing QP of the last iteration solved
    reached: jax.Array  # bool: the IK converged at every waypoint and dense sample
    derivative_ok: jax.Array  # bool: all three; elsewhere the derivative is finite but not the plan's


def speed(p: gait.GaitParams) -> jax.Array:
    """The walking speed of a gait, m/s: its mean step length over the step duration."""
    return jnp.mean(p.step_length) / p.step_period


def _ratio(x, limit, where=None):
    """|x| / limit, zero where ``where`` is False (rows of samples)."""
    r = jnp.abs(x) / limit
    return r if where is None else jnp.where(where[:, None], r, 0.0)


def plan_outputs(model: planner.PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, method: str = "cam",
                 settings: planner.PlannerSettings | None = None, max_iter: int = 30, per_interval: int = 4,
                 cop_margin=0.0, smooth: SmoothSettings | None = None, midpoints: bool = True) -> PlanOutputs:
    """Algorithm 1 for one gait to its fixed point, differentiable in both modes,
    and the outputs a gradient reads (module docstring). Single-instance,
    jittable; vmap it over gaits. ``method``, ``max_iter``, ``per_interval``
    (dense samples per waypoint interval, the sweep's) and ``midpoints``
    (:func:`jaxcam.planner.plan_cam`'s) are static; ``p``,
    ``settings``, ``cop_margin`` and ``smooth`` are traced. The limits are the
    robot's times ``settings``' scales (``qd_scale``, ``qdd_scale``,
    ``tau_scale``, ``mu_scale``), as the sweep's check.

    Where the plan did not converge, a QP was not solved or the IK did not
    reach the motion, the outputs and their derivatives are finite (the last
    iterate's) and ``derivative_ok`` is False."""
    s = planner.PlannerSettings() if settings is None else settings
    sm = SmoothSettings() if smooth is None else smooth
    cp = planner.plan_cam(model, p, st, method=method, settings=s, max_iter=max_iter, midpoints=midpoints,
                          diff="implicit")
    times = validate.interval_times(cp.plan.t, per_interval)
    m = validate.dense_motion_of(model, p, st, cp.plan, cp.W, cp.dyn.q[0], times)
    md = validate.motion_dynamics(model, m)

    # the samples where the motion is finite (as validate.metrics: a motion the IK
    # lost keeps finite margins, and derivative_ok says so)
    ok = (validate.finite_dynamics(md) & jnp.all(jnp.isfinite(m.qvel), axis=1)
          & jnp.all(jnp.isfinite(m.qacc), axis=1))
    legs = model.leg_dofs_full
    ratios = {
        "qdot": _ratio(m.qvel[:, legs], model.qd_max * s.qd_scale, ok),
        "qddot": _ratio(m.qacc[:, legs], model.qdd_max * s.qdd_scale, ok),
        "torque": _ratio(md.tau[:, 6:], model.tau_max[6:] * s.tau_scale, ok),
    }
    loaded = md.wrench.share > 0.0  # (N, 2)
    fric = jnp.where(loaded & ok[:, None], md.friction, 0.0) / s.mu_scale

    ss = (m.support == gait.SUPPORT_LEFT) | (m.support == gait.SUPPORT_RIGHT)
    local = validate.cop_in_stance_sole(p, st, m)
    half = model.sole_half[jnp.where(m.support == gait.SUPPORT_RIGHT, 1, 0)]  # (N, 2) the stance sole's
    edge = half - jnp.abs(local)  # (N, 2) distance to the nearer edge along the sole and across it
    inside = (ss & ok)[:, None] & jnp.ones(edge.shape, bool)

    soft = Margins(*(1.0 - soft_max(ratios[k], sm.ratio) for k in ("qdot", "qddot", "torque")),
                   1.0 - soft_max(fric, sm.ratio), soft_min(edge, sm.cop, inside) - cop_margin)
    hard = Margins(*(1.0 - jnp.max(ratios[k]) for k in ("qdot", "qddot", "torque")), 1.0 - jnp.max(fric),
                   jnp.min(jnp.where(inside, edge, jnp.inf)) - cop_margin)

    err = jnp.where(ss[:, None], m.cop[:, :2] - m.cop_ref[:, :2], 0.0)
    n_ss = jnp.maximum(jnp.sum(ss), 1)
    rms = jnp.sqrt(jnp.sum(err**2) / n_ss)

    converged = cp.converged | (method == "baseline")
    qp_solved = jnp.all(cp.qp_status == Status.SOLVED) if method in ("swing", "cam") else jnp.asarray(True)
    reached = jnp.all(cp.dyn.ik_converged) & jnp.all(m.ik_converged) & jnp.all(ok)
    return PlanOutputs(cp.delta_e_xy, cp.W, m.t, m.cam, m.cam_rate, err, rms, speed(p), soft, hard,
                       converged, qp_solved, reached, converged & qp_solved & reached)


def margin_names() -> list[str]:
    """The margins' names as reported (``margin_qdot`` ...)."""
    return [f"margin_{k}" for k in LIMITS]

