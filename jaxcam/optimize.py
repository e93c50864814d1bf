"""Gait design by gradient (issue 20): the best gait of a gait YAML's family
under the robot's limits, off the sweep's grid.

A :class:`Design` names the gait numbers to vary (:data:`VARIABLES`: gait
parameters, the derived ``step_duration`` and ``ds_share``, and factors on
the swing QP's weights ``Q1`` to ``Q4``), their box, an objective
(:data:`OBJECTIVES`) and the planner. Its :meth:`Design.fun` is the
problem of :class:`jaxcam.solvers.box.AugmentedLagrangian`:

    minimise  objective(x)  subject to  the smooth margins of the converged
    CAM-aware plan >= 0 (jaxcam.objectives), lo <= x <= hi,

each evaluation one converged plan with its implicit derivative
(:func:`jaxcam.objectives.plan_outputs`). A trial point whose plan did not
converge, whose QPs were not solved or whose motion the IK did not reach
counts as not finite (the search backs off). Since a smooth margin never
exceeds its hard one, the optimum passes the sweep's hard checks at the
same samples; :func:`hard_check` confirms it with the sweep's own planner
and verdict (its limit rounds included).

Units of the problem: the objective ``speed`` is -speed in m/s,
``cop_error`` the RMS CoP error in cm; the constraints are the
dimensionless margins and the CoP margin in cm.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import gait, objectives, planner, validate
from jaxcam.solvers.box import AugmentedLagrangian, BoxSettings, BoxStatus, violation

QP_WEIGHTS = ("Q1", "Q2", "Q3", "Q4")
VARIABLES: dict[str, tuple[float, float]] = {
    "step_length": (0.05, 0.70),
    "step_width": (0.12, 0.26),
    "com_height": (0.70, 0.88),
    "swing_height": (0.02, 0.12),
    "heel_toe": (0.0, 0.05),
    "t_ss": (0.3, 1.5),
    "t_ds": (0.02, 0.6),
    "step_duration": (0.4, 1.8),
    "ds_share": (0.05, 0.45),
    "Q1": (0.1, 10.0),
    "Q2": (0.1, 10.0),
    "Q3": (0.1, 10.0),
    "Q4": (0.1, 10.0),
}
"""What a design may vary, with its default box (SI units; sized for Talos-like
humanoids: a different robot passes its own). ``step_length`` sets every
step's length; ``step_duration`` (t_ss + t_ds) and ``ds_share`` (t_ds /
step_duration) replace t_ss and t_ds; ``Q1`` to ``Q4`` are factors on the
swing QP's default weights (:class:`jaxcam.swing_qp.SwingWeights`)."""
OBJECTIVES = ("speed", "cop_error")
"""``speed``: maximise the walking speed (mean step length / step duration);
``cop_error``: minimise the RMS multi-body CoP error in single support."""
COP_UNIT = 0.01
"""m: the CoP margin and error enter the problem in cm (comparable with the
dimensionless ratio margins)."""


class DesignTheta(NamedTuple):
    """The traced numbers of a design (a change does not recompile; batch them
    with the start to optimize several gaits in one vmap)."""

    gait: gait.GaitParams  # the gait's numbers that are not varied
    settings: planner.PlannerSettings
    cop_margin: jax.Array  # m, as a sweep's cop_margin
    smooth: objectives.SmoothSettings


@dataclasses.dataclass(frozen=True)
class Design:
    """A gait design problem (static: a change recompiles); its numbers are a
    :class:`DesignTheta`."""

    model: planner.PlannerModel
    st: gait.GaitStructure
    vary: tuple[str, ...]
    objective: str = "speed"
    method: str = "cam"
    max_iter: int = 30
    per_interval: int = 4
    midpoints: bool = True  # the swing QP's limits at the single-support midpoints too (plan_cam)

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective = {self.objective!r}: allowed {', '.join(OBJECTIVES)}")
        if self.method not in planner.METHODS:
            raise ValueError(f"method = {self.method!r}: allowed {', '.join(planner.METHODS)}")
        if not self.vary:
            raise ValueError("vary: name at least one of " + ", ".join(VARIABLES))
        for k in self.vary:
            if k not in VARIABLES:
                raise ValueError(f"vary: {k!r} is not a design variable (allowed: {', '.join(VARIABLES)})")
        if len(set(self.vary)) != len(self.vary):
            raise ValueError(f"vary: {list(self.vary)} names a variable twice")
        derived = {"step_duration", "ds_share"} & set(self.vary)
        direct = {"t_ss", "t_ds"} & set(self.vary)
        if derived and direct:
            raise ValueError(f"vary: {sorted(derived)[0]} and {sorted(direct)[0]} together: "
                             "vary step_duration / ds_share or t_ss / t_ds")

    def start(self, p: gait.GaitParams) -> np.ndarray:
        """The varied numbers of gait ``p`` (a start)."""
        b = {k: np.asarray(v) for k, v in dataclasses.asdict(p).items()}
        T = float(b["t_ss"] + b["t_ds"])
        now = {"step_duration": T, "ds_share": float(b["t_ds"]) / T, "Q1": 1.0, "Q2": 1.0, "Q3": 1.0, "Q4": 1.0,
               "step_length": float(np.mean(b["step_length"]))}
        return np.array([now[k] if k in now else float(b[k]) for k in self.vary])

    def gait_and_settings(self, x, theta: DesignTheta):
        """(GaitParams, PlannerSettings) at the design point ``x`` (traced)."""
        val = dict(zip(self.vary, [x[i] for i in range(len(self.vary))]))
        base = dataclasses.asdict(theta.gait)
        fields = dict(base)
        for k in ("step_width", "com_height", "swing_height", "heel_toe", "t_ss", "t_ds"):
            if k in val:
                fields[k] = val[k]
        if "step_length" in val:
            fields["step_length"] = jnp.full((self.st.n_steps,), val["step_length"])
        if {"step_duration", "ds_share"} & set(val):
            T0 = base["t_ss"] + base["t_ds"]
            T = val.get("step_duration", T0)
            ds = val.get("ds_share", base["t_ds"] / T0)
            fields["t_ss"], fields["t_ds"] = T * (1.0 - ds), T * ds
        w = theta.settings.weights
        w = w._replace(**{q: val[q] * jnp.asarray(getattr(w, q)) for q in QP_WEIGHTS if q in val})
        return gait.GaitParams(**fields), theta.settings._replace(weights=w)

    def outputs(self, x, theta: DesignTheta) -> objectives.PlanOutputs:
        p, s = self.gait_and_settings(x, theta)
        return objectives.plan_outputs(self.model, p, self.st, self.method, s, self.max_iter, self.per_interval,
                                       theta.cop_margin, theta.smooth, self.midpoints)

    def fun(self, x, theta: DesignTheta):
        """(f, c) of the box solver: the objective and the margins (module docstring)."""
        o = self.outputs(x, theta)
        f = -o.speed if self.objective == "speed" else o.cop_error_rms / COP_UNIT
        c = constraints(o.margins)
        bad = jnp.where(o.derivative_ok, 0.0, jnp.nan)  # a trial the search must back off from
        return f + bad, c + bad


def constraints(m: objectives.Margins) -> jax.Array:
    """(5,) the margins as the problem's constraints (the CoP's in cm)."""
    return jnp.stack([m.qdot, m.qddot, m.torque, m.friction, m.cop / COP_UNIT])


def bounds(design: Design, given: dict[str, tuple[float, float]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the design's variables: :data:`VARIABLES`' defaults, ``given`` overriding."""
    given = given or {}
    for k in given:
        if k not in design.vary:
            raise ValueError(f"bounds: {k!r} is not varied (varied: {', '.join(design.vary)})")
    lo, hi = zip(*(given.get(k, VARIABLES[k]) for k in design.vary))
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    for k, a, b in zip(design.vary, lo, hi):
        if not (np.isfinite(a) and np.isfinite(b) and a < b):
            raise ValueError(f"bounds: {k} = [{a}, {b}]: need finite lo < hi")
    return lo, hi


def theta_of(p: gait.GaitParams, settings: planner.PlannerSettings | None = None, cop_margin: float = 0.0,
             smooth: objectives.SmoothSettings | None = None) -> DesignTheta:
    """A :class:`DesignTheta` of gait ``p`` with the planner's ``settings``."""
    return DesignTheta(p, planner.PlannerSettings() if settings is None else settings, jnp.asarray(cop_margin),
                       objectives.SmoothSettings() if smooth is None else smooth)


def optimize(design: Design, lo, hi, x0, theta: DesignTheta, settings: BoxSettings | None = None,
             batched: bool = False):
    """Run the design's problem from ``x0`` on the box [lo, hi] (:func:`bounds`).
    ``batched``: ``x0``, ``lo``, ``hi`` and ``theta.gait`` have a leading axis,
    one problem each, solved in one vmap (the rest of ``theta`` shared).
    Returns the solver's :class:`jaxcam.solvers.box.BoxResult` and the wall
    times (compile, run) in seconds.

    The solver holds the margins at ``constraint_tol`` or more (an augmented
    Lagrangian ends up to ``constraint_tol`` on the violating side of a
    constraint it converges to), so that a result within its tolerance has
    every margin >= 0; the result's ``c`` and ``violation`` are the margins'
    own."""
    s = BoxSettings(tol=1e-4, constraint_tol=1e-4, max_evals=60) if settings is None else settings

    def run(x0, lo, hi, theta, s):
        def backed_off(x, theta):
            f, c = design.fun(x, theta)
            return f, c - s.constraint_tol

        r = AugmentedLagrangian(backed_off).run(x0, lo, hi, theta, s)
        c = r.c + s.constraint_tol
        return r._replace(c=c, violation=violation(c))

    if batched:
        run = jax.vmap(run, in_axes=(0, 0, 0, DesignTheta(0, None, None, None), None))
    args = (jnp.asarray(x0, float), jnp.asarray(lo, float), jnp.asarray(hi, float), theta, s)
    t0 = time.perf_counter()
    exe = _compiled(design, ("optimize", batched), run, args)
    t1 = time.perf_counter()
    r = jax.block_until_ready(exe(*args))
    return r, {"compile_seconds": t1 - t0, "run_seconds": time.perf_counter() - t1}


def _compiled(design: Design, key, fn, args):
    """``jax.jit(fn)`` compiled for ``args``, kept on ``design`` by ``key`` and
    the arguments' shapes: a second call with new numbers (another start,
    gait or settings) does not compile again."""
    shapes = jax.tree_util.tree_map(lambda a: (jnp.shape(a), jnp.result_type(a)), args)
    full = (key, jax.tree_util.tree_structure(args), tuple(jax.tree_util.tree_leaves(shapes)))
    cache = design.__dict__.setdefault("_executables", {})  # a frozen dataclass: not through setattr
    if full not in cache:
        cache[full] = jax.jit(fn).lower(*args).compile()
    return cache[full]


def hard_check(robot, design: Design, x, theta: DesignTheta, batched: bool = False):
    """The sweep's verdict on the gait at ``x``: its planner (the limit rounds
    held at the same dense samples) and its hard checks
    (:func:`jaxcam.sweep.verdict`, ``theta.cop_margin``). Returns the reason
    and the hard margins, a list of them with ``batched`` (``x`` and
    ``theta.gait`` with a leading axis, as :func:`optimize`)."""
    from jaxcam.pipeline import sole_half_sizes
    from jaxcam.sweep import REASONS, plan_gaits, verdict

    half = sole_half_sizes(robot)

    def check(x, theta):
        p, s = design.gait_and_settings(x, theta)
        cp, m = plan_gaits(design.model, p, design.st, design.method, s, design.max_iter, design.per_interval,
                           midpoints=design.midpoints)
        met = validate.metrics(design.model, p, design.st, m, half)
        return verdict(design.method, design.st, s, cp, m, met, theta.cop_margin)

    fn = jax.vmap(check, in_axes=(0, DesignTheta(0, None, None, None))) if batched else check
    args = (jnp.asarray(x, float), theta)
    v = jax.device_get(_compiled(design, ("hard_check", batched, tuple(half.tolist())), fn, args)(*args))
    n = len(np.asarray(v["reason"]).reshape(-1))
    out = []
    for i in range(n):
        vi = {k: np.asarray(a).reshape(n, -1)[i] for k, a in v.items()}
        out.append({"reason": REASONS[int(vi["reason"][0])],
                    **{k: float(a[0]) for k, a in vi.items() if a.size == 1 and k != "reason"}})
    return out if batched else out[0]


def answer(r) -> tuple[np.ndarray | None, str]:
    """The design point a run answers, and which it is: its last point where
    that meets every margin (``"last"``: a solved run, or one stalled at the
    edge of reach), else the best point it evaluated that meets them all
    (``"best_feasible"``: a run cut short by its budget while the
    multipliers still let a margin be violated), else none (``"none"``)."""
    if float(r.violation) == 0.0:
        return np.asarray(r.x), "last"
    if bool(r.feasible_found):
        return np.asarray(r.x_feasible), "best_feasible"
    return None, "none"


def summary(design: Design, r, times: dict) -> dict:
    """A JSON-able account of a run: status, the design point, objective and constraints."""
    x = np.asarray(r.x)
    return {
        "status": BoxStatus(int(r.status)).name.lower(),
        "x": dict(zip(design.vary, x.tolist())),
        "objective": design.objective,
        "f": float(r.f),
        "constraints": dict(zip(objectives.margin_names(), np.asarray(r.c).tolist())),
        "violation": float(r.violation),
        "stationarity": float(r.stationarity),
        "evaluations": int(r.evaluations),
        "multiplier_updates": int(r.outer),
        "start_feasible": bool(r.start_feasible),
        "x_feasible": dict(zip(design.vary, np.asarray(r.x_feasible).tolist())) if bool(r.feasible_found) else None,
        "f_feasible": float(r.f_feasible) if bool(r.feasible_found) else None,
        "answer": answer(r)[1],
        **times,
    }
