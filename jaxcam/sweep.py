"""Gait-grid sweeps: which walking speeds a robot reaches, baseline against CAM-aware.

A sweep YAML (``configs/sweeps/default.yaml``) names a gait YAML, the robot,
the methods and a grid over that gait's parameters. Every gait runs through
Algorithm 1 (:func:`jaxcam.planner.plan_cam`) and the multi-body validation
(:mod:`jaxcam.validate`, sampled ``per_interval`` times per waypoint
interval) for each method, in fixed-size chunks: one compile per method,
bounded memory. Each finished chunk is written at once (``parts/``, an
atomic rename), so an interrupted sweep loses nothing it finished and
``--resume`` skips it; the chunks are the same with or without resume, so
the table is too.

A ``refine: {stride: S}`` block plans a two-axis grid only where the
verdict changes (:mod:`jaxcam.refine`): per method the lattice of every
S-th point first, then level by level the cells whose corners differ, down
to the grid's own spacing. The rest is inferred from the uniform cell
around it; the table's ``evaluation`` column says which rows were planned
(``evaluated``) and which were ``inferred`` (their margins empty), and
summary.json counts them (``grid_size``, ``evaluated``).

Feasibility, one reason code per gait and method (the first that applies,
in this order, :data:`REASONS`):

  flight_out_of_reach       the first IK solve that did not converge is in a run's flight
                            (take-off to touch-down): the legs cannot reach the footholds
                            from the ballistic CoM
  ik_unreachable            an IK solve at a waypoint or dense sample did not converge
  numerical_error           a non-finite number in the plan or its validation
  sole_below_floor          a swinging sole's lowest corner more than ``SOLE_TOLERANCE``
                            below the floor (dense samples, lift-off to touch-down)
  joint_velocity_limit      max |q_dot| / q_dot_max > 1 on a leg joint (dense samples)
  joint_acceleration_limit  max |q_ddot| / q_ddot_max > 1
  joint_torque_limit        max |tau| / tau_max > 1 on a motor: the inverse dynamics of the
                            full model with the contact wrenches the plan implies
                            (:func:`jaxcam.validate.motion_dynamics`), against the effort limits
  contact_force             a loaded sole would slip (|f_xy| > mu f_z) or pull (f_z <= 0)
  cop_outside_sole          the multi-body CoP (eq. 6) closer than ``cop_margin`` to a
                            stance-sole edge in single support (or outside it)
  qp_infeasible             a swing QP (eq. 21) certified primal or dual infeasible
  not_converged             Algorithm 1 did not reach its tolerance, or a QP hit max_iter

Parameter columns use the gait YAML's key names, so any row is planned again
with ``jaxcam plan GAIT_YAML --set step_length=... --set t_ss=... --set t_ds=...``.
A grid may also name ``step_duration`` (t_ss + t_ds) and ``ds_share``
(t_ds / step_duration); they are turned into t_ss and t_ds.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import hashlib
import itertools
import json
import os
import re
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from jaxcam import gait, planner, refine, validate
from jaxcam.pipeline import sole_half_sizes
from jaxcam.solvers import Status
from jaxcam.workers import resolve_workers, worker_pool

REASONS = ("feasible", "flight_out_of_reach", "ik_unreachable", "numerical_error", "sole_below_floor",
           "joint_velocity_limit", "joint_acceleration_limit", "joint_torque_limit", "contact_force",
           "cop_outside_sole", "qp_infeasible", "not_converged")
SOLE_TOLERANCE = 1e-3
"""m: how far a swinging sole's corner may go below the floor before the gait
is ``sole_below_floor`` (a scrape the soles' rubber takes; the IK holds the
lift-off and touch-down poses on the floor to ~1e-9 m)."""
DERIVED = ("step_duration", "ds_share")
LIMIT_SCALES = ("qd_scale", "qdd_scale", "tau_scale", "mu_scale", "limit_backoff")
"""``limits:`` of a sweep YAML: factors on the robot's joint velocity, acceleration
and torque limits and its friction coefficient, and the share of the joint limits
the swing QP is given at its samples (``limit_backoff``, default 0.98); all traced:
no recompile."""
SWEEP_KEYS = {"gait", "robot", "methods", "max_iter", "chunk", "per_interval", "cop_margin", "limits", "grid",
              "points", "tol", "refine", "upper_body"}
REFINE_KEYS = {"stride", "continuation"}
"""``refine:`` of a sweep YAML (:mod:`jaxcam.refine`): ``stride``, the coarse
lattice's spacing in grid points, a power of two; ``continuation`` (default
true): each gait a finer level plans starts Algorithm 1 from the converged
state of its nearest gait planned at a coarser level (:func:`neighbour_starts`):
fewer iterations to the cold start's plan (the same fixed point, to the
tolerance: tests/test_planner.py, tests/test_sweep.py)."""


class SweepConfigError(ValueError):
    """A sweep YAML that cannot run; the message names the field."""


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    path: str
    gait: str  # resolved gait YAML path
    robot: str
    methods: tuple[str, ...]
    max_iter: int
    chunk: int
    per_interval: int
    cop_margin: float  # m
    qd_scale: float
    qdd_scale: float
    tau_scale: float
    mu_scale: float
    limit_backoff: float
    tol: float
    rows: tuple[dict, ...]  # one dict of gait-YAML keys per gait (t_ss, t_ds resolved)
    raw: dict  # the YAML as read
    grid_shape: tuple[int, ...] | None = None  # points per grid axis, in the YAML's order (None: a points list)
    refine_stride: int | None = None  # frontier refinement (None: every gait planned)
    continuation: bool = True  # refined: start from a planned neighbour's converged state
    upper_body: str = "fixed"  # the dense motion's upper body (jaxcam.planner.UPPER_BODY)

    def grid_point(self, g: int) -> tuple[int, int]:
        """Gait ``g``'s index pair on the two varying axes of a refined grid."""
        full = np.unravel_index(g, self.grid_shape)
        return tuple(int(full[a]) for a in self.refine_axes())

    def gait_at(self, point: tuple[int, int]) -> int:
        full = [0] * len(self.grid_shape)
        for a, i in zip(self.refine_axes(), point):
            full[a] = i
        return int(np.ravel_multi_index(full, self.grid_shape))

    def refine_axes(self) -> tuple[int, int]:
        """The positions of the two axes that vary (load_sweep checks there are two)."""
        return tuple(a for a, n in enumerate(self.grid_shape) if n > 1)

    def refine_shape(self) -> tuple[int, int]:
        return tuple(self.grid_shape[a] for a in self.refine_axes())

    @functools.cached_property
    def varied(self) -> tuple[str, ...]:
        """The gait-YAML keys the sweep varies (t_ss and t_ds always), in
        ``gait.DEFAULTS``' order: found once (every table row asks)."""
        keys = {k for r in self.rows for k in r} | {"t_ss", "t_ds"}
        return tuple(k for k in gait.DEFAULTS if k in keys)

    def resolved(self) -> dict:
        """What summary.json records (and what --resume compares)."""
        d = dataclasses.asdict(self)
        d.pop("rows")
        d["n_gaits"] = len(self.rows)
        d["param_columns"] = param_columns(self)
        return d

    def digest(self) -> str:
        payload = json.dumps({"cfg": self.resolved() | {"path": None}, "rows": self.rows}, sort_keys=True, default=str)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _values(name: str, spec) -> list[float]:
    """A grid axis: a number, a list, or {start, stop, num} (inclusive, linear)."""
    if isinstance(spec, dict):
        bad = set(spec) - {"start", "stop", "num"}
        if bad or not {"start", "stop", "num"} <= set(spec):
            raise SweepConfigError(f"grid.{name}: needs start, stop and num (got {sorted(spec)})")
        num = spec["num"]
        if not isinstance(num, int) or num < 1:
            raise SweepConfigError(f"grid.{name}.num: {num!r} must be an integer >= 1")
        return [float(v) for v in np.linspace(float(spec["start"]), float(spec["stop"]), num)]
    vals = spec if isinstance(spec, list) else [spec]
    try:
        out = [float(v) for v in vals]
    except (TypeError, ValueError) as e:
        raise SweepConfigError(f"grid.{name}: {spec!r} is not a number, a list or {{start, stop, num}}") from e
    if not out:
        raise SweepConfigError(f"grid.{name}: empty")
    return out


def _resolve_row(row: dict, base: dict, st: gait.GaitStructure, where: str) -> dict:
    """Derived keys to t_ss / t_ds; every value checked against the gait's ranges."""
    row = dict(row)
    unknown = set(row) - set(gait.DEFAULTS) - set(DERIVED)
    if unknown:
        raise SweepConfigError(f"{where}.{sorted(unknown)[0]}: not a gait parameter "
                               f"(known: {', '.join(list(gait.DEFAULTS) + list(DERIVED))})")
    if set(DERIVED) & set(row) and {"t_ss", "t_ds"} & set(row):
        raise SweepConfigError(f"{where}: give step_duration / ds_share or t_ss / t_ds, not both")
    T = row.pop("step_duration", None)
    share = row.pop("ds_share", None)
    if T is not None or share is not None:
        T0 = float(base.get("t_ss", gait.DEFAULTS["t_ss"])) + float(base.get("t_ds", gait.DEFAULTS["t_ds"]))
        T = T0 if T is None else float(T)
        share = float(base.get("t_ds", gait.DEFAULTS["t_ds"])) / T0 if share is None else float(share)
        if not 0.0 <= share < 1.0:
            raise SweepConfigError(f"{where}.ds_share: {share} is outside the allowed range [0, 1)")
        row["t_ss"], row["t_ds"] = T * (1.0 - share), T * share
    try:
        gait.check_params(st, **(base | row))
    except ValueError as e:
        raise SweepConfigError(f"{where}: {e}") from e
    return {k: float(v) for k, v in row.items()}


def load_sweep(path: str | os.PathLike) -> SweepConfig:
    """Read and check a sweep YAML (every gait is checked before anything runs)."""
    path = Path(path)
    cfg = yaml.safe_load(path.read_text()) or {}
    if not isinstance(cfg, dict):
        raise SweepConfigError(f"{path}: not a YAML mapping")
    bad = set(cfg) - SWEEP_KEYS
    if bad:
        raise SweepConfigError(f"{sorted(bad)[0]}: unknown sweep field (known: {', '.join(sorted(SWEEP_KEYS))})")
    if "gait" not in cfg:
        raise SweepConfigError("gait: missing (a gait YAML, relative to the sweep file or the working directory)")
    gp = Path(cfg["gait"])
    if not gp.is_absolute():
        gp = (path.parent / gp) if (path.parent / gp).is_file() else gp
    if not gp.is_file():
        raise SweepConfigError(f"gait: {cfg['gait']!r} not found")
    st, _, gcfg = gait.load_gait(gp)
    base = dict(gcfg.get("params", {}) or {})
    methods = tuple(cfg.get("methods", ["baseline", "cam"]))
    for m in methods:
        if m not in planner.METHODS:
            raise SweepConfigError(f"methods: {m!r} is not a method (allowed {', '.join(planner.METHODS)})")

    def integer(name, default, lo):
        v = cfg.get(name, default)
        if not isinstance(v, int) or v < lo:
            raise SweepConfigError(f"{name}: {v!r} must be an integer >= {lo}")
        return v

    def number(d, name, default, lo, where=""):
        v = d.get(name, default)
        try:
            v = float(v)
        except (TypeError, ValueError) as e:
            raise SweepConfigError(f"{where}{name}: {v!r} is not a number") from e
        if not (np.isfinite(v) and v >= lo):
            raise SweepConfigError(f"{where}{name}: {v} must be >= {lo}")
        return v

    limits = cfg.get("limits", {}) or {}
    if set(limits) - set(LIMIT_SCALES):
        raise SweepConfigError(f"limits.{sorted(set(limits) - set(LIMIT_SCALES))[0]}: unknown "
                               f"(known: {', '.join(LIMIT_SCALES)})")
    scales = {k: number(limits, k, getattr(planner.PlannerSettings(), k), 1e-6, "limits.") for k in LIMIT_SCALES}
    if scales["limit_backoff"] > 1.0:
        raise SweepConfigError(f"limits.limit_backoff: {scales['limit_backoff']} is outside the allowed range (0, 1]")

    if ("grid" in cfg) == ("points" in cfg):
        raise SweepConfigError("grid / points: give exactly one (a product grid, or an explicit list of gaits)")
    if "grid" in cfg:
        grid = cfg["grid"] or {}
        if not isinstance(grid, dict) or not grid:
            raise SweepConfigError("grid: needs at least one parameter, e.g. step_length: {start, stop, num}")
        axes = {k: _values(k, v) for k, v in grid.items()}
        raw_rows = [dict(zip(axes, combo)) for combo in itertools.product(*axes.values())]
        grid_shape = tuple(len(v) for v in axes.values())
    else:
        pts = cfg["points"]
        if not isinstance(pts, list) or not pts or not all(isinstance(r, dict) for r in pts):
            raise SweepConfigError("points: needs a list of {parameter: value} mappings")
        raw_rows = pts
        grid_shape = None
    refine_stride, continuation = None, False
    if "refine" in cfg:
        ref = cfg["refine"]
        if not isinstance(ref, dict) or set(ref) - REFINE_KEYS or "stride" not in ref:
            raise SweepConfigError(f"refine: {ref!r} must be a mapping with stride and optionally continuation "
                                   f"(e.g. refine: {{stride: 8}})")
        try:
            refine_stride = refine.check_stride(ref["stride"])
        except ValueError as e:
            raise SweepConfigError(str(e)) from e
        continuation = ref.get("continuation", True)
        if not isinstance(continuation, bool):
            raise SweepConfigError(f"refine.continuation: {continuation!r} must be true or false")
        varying = [n for n in (grid_shape or ()) if n > 1]
        if len(varying) != 2:
            raise SweepConfigError(f"refine: needs a grid with exactly two axes of more than one value (this "
                                   f"{'grid has ' + str(len(varying)) if grid_shape else 'sweep is a points list'})")
    rows = tuple(_resolve_row(r, base, st, f"grid[{i}]" if "grid" in cfg else f"points[{i}]")
                 for i, r in enumerate(raw_rows))
    upper = cfg.get("upper_body", "fixed")
    if upper not in planner.UPPER_BODY:
        raise SweepConfigError(f"upper_body: {upper!r} (allowed {', '.join(planner.UPPER_BODY)})")
    return SweepConfig(
        path=str(path), gait=str(gp), robot=str(cfg.get("robot", "talos")), methods=methods,
        max_iter=integer("max_iter", 5, 1), chunk=integer("chunk", 32, 1), per_interval=integer("per_interval", 8, 1),
        cop_margin=number(cfg, "cop_margin", 0.0, 0.0), **scales,
        tol=number(cfg, "tol", 1e-5, 0.0), rows=rows, raw=cfg, grid_shape=grid_shape, refine_stride=refine_stride,
        continuation=continuation, upper_body=upper,
    )


def param_columns(cfg: SweepConfig) -> list[str]:
    """The gait-YAML keys the sweep varies (:attr:`SweepConfig.varied`)."""
    return list(cfg.varied)


def gait_batch(st: gait.GaitStructure, base: dict, rows: list[dict]) -> gait.GaitParams:
    """Stack the rows' GaitParams (host side, checked) into one batched pytree."""
    ps = [gait.check_params(st, **(base | r)) for r in rows]
    return gait.GaitParams(**{k: jnp.asarray(np.stack([p[k] for p in ps])) for k in ps[0]})


# --- per-gait evaluation (jittable, vmapped over a chunk) ----------------------


def plan_gaits(model: planner.PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, method: str,
               settings: planner.PlannerSettings, max_iter: int, per_interval: int, batched: bool = False,
               start: planner.PlanStart | None = None, continued: jax.Array | bool = True, midpoints: bool = True):
    """Algorithm 1 for one gait (a chunk with ``batched``), the limits held at the
    ``per_interval`` dense samples (:func:`jaxcam.validate.plan_within_limits`),
    from ``start`` (default cold; ``continued`` False where it is cold, so
    that its iteration 0 is not checked twice, :func:`jaxcam.planner.plan_cam`):
    (plan, dense motion). The dense IK of an
    unreachable gait gives up (``give_up``): its reason is ``ik_unreachable``
    whatever the rest of its motion is. One program (the MJX validation's
    replan of a gait); a sweep's chunks run the same in pieces
    (:func:`chunk_pieces`)."""
    return validate.plan_within_limits(model, p, st, method, settings, max_iter,
                                       lambda p, cp: validate.interval_times(cp.plan.t, per_interval),
                                       midpoints=midpoints, batched=batched, start=start, give_up=True,
                                       check_start=continued)


def continued_starts(model: planner.PlannerModel, pb: gait.GaitParams, st: gait.GaitStructure,
                     neighbour: planner.PlanStart, has: jax.Array) -> planner.PlanStart:
    """Item 4 of the refinement: each gait of a chunk starts Algorithm 1 from its
    neighbour's converged state (``neighbour``, :meth:`PlanStart.relative`
    form, batched) where ``has``, else cold (iteration 0)."""
    def one(p, nb, h):
        cold = planner.PlanStart.cold(model, p, st)
        return jax.tree_util.tree_map(lambda w, c: jnp.where(h, w, c), nb.at(p, st), cold)

    return jax.vmap(one)(pb, neighbour, has)


def verdict(method: str, st: gait.GaitStructure, settings: planner.PlannerSettings, cp: planner.CAMPlan,
            m: validate.DenseMotion, met: dict[str, jax.Array], cop_margin) -> dict[str, jax.Array]:
    """One gait's reason code (:data:`REASONS`) and margins from its plan, dense
    motion and their metrics (:func:`jaxcam.validate.metrics`)."""
    ik_ok = jnp.all(cp.dyn.ik_converged) & jnp.all(m.ik_converged)
    flight_ok = ~validate.flight_unreached(st, m, cp.dyn.ik_converged) if st.running else jnp.asarray(True)
    floor_ok = met["sole_clearance_min"] >= -SOLE_TOLERANCE
    finite = jnp.all(jnp.isfinite(m.qpos)) & jnp.all(jnp.isfinite(m.cop)) & jnp.all(jnp.isfinite(cp.delta_e_xy))
    # the ratios against the limits the sweep asked for (the robot's x LIMIT_SCALES)
    qd_ratio = met["qdot_ratio_max"] / settings.qd_scale
    qdd_ratio = met["qddot_ratio_max"] / settings.qdd_scale
    qd_ok = qd_ratio <= 1.0
    qdd_ok = qdd_ratio <= 1.0
    tau_ratio = met["torque_ratio_max"] / settings.tau_scale
    mu_ratio = met["friction_ratio_max"] / settings.mu_scale
    tau_ok = tau_ratio <= 1.0
    contact_ok = (mu_ratio <= 1.0) & (met["normal_force_min"] > 0.0)
    cop_ok = met["cop_margin_min"] >= cop_margin
    status = cp.qp_status
    qp_infeasible = jnp.any((status == Status.PRIMAL_INFEASIBLE) | (status == Status.DUAL_INFEASIBLE))
    qp_stalled = jnp.any((status == Status.MAX_ITER) | (status == Status.NUMERICAL_ERROR))
    converged = (cp.converged | (method == "baseline")) & ~qp_stalled
    checks = [~flight_ok, ~ik_ok, ~finite, ~floor_ok, ~qd_ok, ~qdd_ok, ~tau_ok, ~contact_ok, ~cop_ok, qp_infeasible,
              ~converged]
    assert len(checks) == len(REASONS) - 1
    reason = jnp.int32(0)
    for code in range(len(checks), 0, -1):  # the first failing check wins
        reason = jnp.where(checks[code - 1], code, reason)
    clean = lambda x: jnp.where(jnp.isfinite(x), x, jnp.nan)  # noqa: E731  (inf margins of empty sets)
    return {
        "reason": reason,
        "cop_margin_min": clean(met["cop_margin_min"]),
        "qdot_ratio_max": qd_ratio,
        "qddot_ratio_max": qdd_ratio,
        "torque_ratio_max": tau_ratio,
        "friction_ratio_max": mu_ratio,
        "cop_err_mean_x": met["cop_err_mean_x"],
        "cop_err_mean_y": met["cop_err_mean_y"],
        "cop_err_max_x": met["cop_err_max_x"],
        "cop_err_max_y": met["cop_err_max_y"],
        "ik_residual_max": jnp.maximum(met["ik_residual_max"], validate.worst(cp.dyn.ik_residual)),
        "sole_clearance_min": clean(met["sole_clearance_min"]),
        "iterations": cp.iterations,
        # the least factor plan_within_limits put on a swing QP's joint bound (1: none needed)
        "limit_scale_min": jnp.min(cp.limit_scale),
        "converged": converged,  # the baseline has nothing to iterate
        "qp_status_max": jnp.max(status),
        # every swing QP of the last iteration at its exact solution (swing_qp.SWING_SOLVER);
        # an unpolished one is ADMM's iterate, which depends on its warm start
        "qp_polished": jnp.all(cp.qp.polished) if method in ("swing", "cam") else jnp.asarray(True),
    }


_COMPILED: dict = {}

PIECES = ("start", "plan", "dense", "update", "metrics", "final")
"""The programs of a chunk's evaluation (:func:`chunk_pieces`), in the order a worker builds them."""
SHARED = ("dense", "metrics")
"""The pieces that read no method: one program for every method of a sweep."""


def chunk_pieces(robot_name: str, st: gait.GaitStructure, method: str, cfg: SweepConfig) -> dict:
    """The jitted, vmapped programs that evaluate one chunk with ``method``, as
    :func:`plan_gaits` and :func:`verdict` do in one (their pieces, each its own
    executable, the limit rounds a host loop over them:
    :func:`jaxcam.validate.run_rounds`), so that the workers compile them side by
    side and both methods share the dense motion and its metrics
    (:data:`SHARED`). ``{name: (key, fn)}``:

    - ``start(pb, neighbour, has) -> (start, check, scale)``: where the first
      round starts (:func:`continued_starts`; the baseline: cold), which gaits
      check their iteration 0 first (the continued ones) and the first round's
      bounds (:func:`jaxcam.validate.unit_scale`);
    - ``plan(pb, settings, scale, start, need, check) -> cp``: a limit round's
      plans (:func:`jaxcam.validate.round_plan`);
    - ``dense(pb, plan, W, q, reached, need) -> m``: their dense motion, the IK
      given up where the plan is unreachable (``reached``: per waypoint);
    - ``update(pb, settings, c, cp, m) -> c``: :func:`jaxcam.validate.round_update`;
    - ``metrics(pb, m) -> met``: :func:`jaxcam.validate.metrics`;
    - ``final(pb, settings, margin, cp, m, met) -> (verdicts, states)``: the
      states (:meth:`PlanStart.relative` form) are the next level's starts.

    Limits, tolerances and the margin are traced arguments, so one compile
    serves every sweep with the same robot, gait structure, method and static
    sizes in this process, and the stored executables every later process
    (the keys name the gait's structure, not its file)."""
    from jaxcam.robot import resolve_config_path

    base = (robot_name, resolve_config_path(robot_name).read_text(), repr(st), cfg.max_iter, cfg.per_interval,
            cfg.upper_body)
    keys = {name: base + (name,) if name in SHARED else base + (method, name) for name in PIECES}
    if keys["plan"] not in _COMPILED:
        from jaxcam.robot import load_robot

        robot = load_robot(robot_name)
        # chunks of ~16: latency-bound (README)
        model = planner.planner_model(robot, structured=False, upper_body=cfg.upper_body)
        half = sole_half_sizes(robot)
        vm = jax.vmap

        def start(pb, neighbour, has):
            if method == "baseline":
                s0, check = vm(lambda p: planner.PlanStart.cold(model, p, st))(pb), jnp.zeros_like(has)
            else:
                s0, check = continued_starts(model, pb, st, neighbour, has), has
            return s0, check, validate.unit_scale(model, st, s0)

        def plan(pb, settings, scale, start, need, check):
            return vm(lambda p, sc, s0, n, c: validate.round_plan(model, p, st, method, settings, cfg.max_iter, sc, s0,
                                                                  n, c, give_up=True))(pb, scale, start, need, check)

        def dense(pb, plan, W, q, reached, need):
            def one(p, plan, W, q, reached, need):
                times = validate.interval_times(plan.t, cfg.per_interval)
                return validate.dense_motion_at(model, p, st, plan, W, q, reached, times, give_up=True, active=need)
            return vm(one)(pb, plan, W, q, reached, need)

        def update(pb, settings, c, cp, m):
            return validate.round_update(model, pb, st, settings, c, cp, m, validate.ROUNDS, batched=True)

        def metrics(pb, m):
            # gait by gait, each a vmap over its dense samples: the full model's frames
            # of a whole chunk's samples at once overflow the CPU's caches
            # (experiments/benchmarks/README.md)
            return jax.lax.map(lambda pm: validate.metrics(model, pm[0], st, pm[1], half), (pb, m))

        def final(pb, settings, margin, cp, m, met):
            out = vm(lambda cp, m, met: verdict(method, st, settings, cp, m, met, margin))(cp, m, met)
            return out, vm(lambda p, cp: planner.PlanStart.of(cp).relative(p, st))(pb, cp)

        fns = {"start": start, "plan": plan, "dense": dense, "update": update, "metrics": metrics, "final": final}
        for name, fn in fns.items():
            _COMPILED.setdefault(keys[name], jax.jit(fn))
    return {name: (keys[name], _COMPILED[keys[name]]) for name in PIECES}


def evaluate_chunk(exes: dict, method: str, pb, settings, margin, neighbour, has):
    """One chunk's verdicts and final states from the executables of
    :func:`chunk_pieces` (:func:`chunk_executables`), the limit rounds a host
    loop (:func:`jaxcam.validate.run_rounds`; no rounds for a method without
    a swing QP, as :func:`jaxcam.validate.plan_within_limits`)."""
    start, check, scale = exes["start"](pb, neighbour, has)

    def plan(scale, start, need, check):
        return exes["plan"](pb, settings, scale, start, need, check)

    def dense(cp, need):
        return exes["dense"](pb, cp.plan, cp.W, cp.dyn.q, cp.dyn.ik_converged, need)

    if method in ("swing", "cam"):
        c0 = validate.first_round(start, scale, _zeros(exes["plan"].out_info), _zeros(exes["dense"].out_info))
        c = validate.run_rounds(plan, dense, lambda c, cp, m: exes["update"](pb, settings, c, cp, m), c0, check,
                                on_host=True)
        cp, m = c.cp._replace(iterations=c.its), c.m
    else:  # no swing QP: nothing to hold, one round
        need = np.ones(scale.shape[:-3], bool)
        cp = plan(scale, start, need, check)
        m = dense(cp, need)
    return exes["final"](pb, settings, margin, cp, m, exes["metrics"](pb, m))


def _zeros(shapes):
    """Host zeros shaped as ``shapes`` (a pytree of arrays or ShapeDtypeStructs)."""
    return jax.tree_util.tree_map(lambda a: np.zeros(a.shape, a.dtype), shapes)


def _executable(key, fn, args):
    """AOT-compiled ``fn`` for these argument shapes, kept in this process
    (compile seconds spent now, 0 when kept) and on disk
    (:func:`jaxcam.cache.load_or_compile`: a later process loads it without
    tracing). Compiling holds a machine-wide lock on the program: a worker
    that needs an executable another is compiling waits and loads it."""
    from jaxcam.cache import load_or_compile

    shapes = jax.tree_util.tree_map(lambda a: (a.shape, str(a.dtype)), args)
    k = (key, str(shapes))
    if k in _COMPILED:
        return _COMPILED[k], 0.0
    _COMPILED[k], seconds, _ = load_or_compile(fn, args, repr(key))
    return _COMPILED[k], seconds


# --- the sweep runner ------------------------------------------------------------

RESULT_COLUMNS = ["reason", "feasible", "cop_margin_min", "qdot_ratio_max", "qddot_ratio_max", "torque_ratio_max",
                  "friction_ratio_max", "sole_clearance_min", "cop_err_mean_x",
                  "cop_err_mean_y", "cop_err_max_x", "cop_err_max_y", "ik_residual_max", "iterations", "converged",
                  "qp_status_max", "qp_polished", "limit_scale_min",
                  "start_gait"]  # the gait whose converged state Algorithm 1 started from (-1: cold, iteration 0)
TIMING_COLUMNS = ["seconds_per_gait"]


def table_columns(cfg: SweepConfig) -> list[str]:
    return ["gait_index", "method", "evaluation"] + param_columns(cfg) + ["step_duration", "speed"] + RESULT_COLUMNS + TIMING_COLUMNS


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v)).lower()
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, str):
        return v
    v = float(v)
    return "nan" if np.isnan(v) else repr(v)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _rows_text(cols: list[str], rows: list[dict]) -> str:
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_fmt(r[c]) for c in cols])
    return buf.getvalue()


def _inputs(cfg: SweepConfig):
    """(gait structure, base parameters, traced settings, traced margin) of a sweep."""
    st, _, gcfg = gait.load_gait(cfg.gait)
    base = dict(gcfg.get("params", {}) or {})
    settings = planner.PlannerSettings(tol=cfg.tol, **{k: getattr(cfg, k) for k in LIMIT_SCALES})
    settings = jax.tree_util.tree_map(jnp.asarray, settings)
    return st, base, settings, jnp.asarray(cfg.cop_margin)


def _chunk_indices(cfg: SweepConfig, c: int) -> list[int]:
    return list(range(c * cfg.chunk, min(len(cfg.rows), (c + 1) * cfg.chunk)))


PART_RE = re.compile(r"part_(?:r(\d{2})_)?(\d{5})_([a-z]+)\.csv")


def part_path(parts: str | os.PathLike, c: int, method: str, level: int | None = None) -> Path:
    """The file of one task of the sweep: chunk ``c`` planned by ``method``
    (a chunk of the gait list, or with ``level`` a chunk of that refinement
    level's points)."""
    return Path(parts) / (f"part_{c:05d}_{method}.csv" if level is None else f"part_r{level:02d}_{c:05d}_{method}.csv")


def _start_template(st: gait.GaitStructure, pb: gait.GaitParams) -> planner.PlanStart:
    """Zeros shaped as a chunk's batch of :class:`PlanStart` (no neighbour)."""
    return _zeros(jax.eval_shape(jax.vmap(lambda p: planner.PlanStart.cold(None, p, st)), pb))


def chunk_executables(cfg: SweepConfig, inputs, method: str) -> tuple[dict, float]:
    """The executables of :func:`chunk_pieces` for ``method`` at the sweep's chunk
    shape (each piece's example arguments from the output shapes of the ones
    before it), and the seconds spent compiling or loading them now."""
    st, base, settings, margin = inputs
    pieces = chunk_pieces(cfg.robot, st, method, cfg)
    pb = gait_batch(st, base, [cfg.rows[0]] * cfg.chunk)
    has = np.zeros(cfg.chunk, bool)
    exes, seconds = {}, 0.0

    def build(name, *args):
        nonlocal seconds
        exes[name], dt = _executable(*pieces[name], args)
        seconds += dt
        return _zeros(exes[name].out_info)

    start, check, scale = build("start", pb, _start_template(st, pb), has)
    need = np.ones(cfg.chunk, bool)
    cp = build("plan", pb, settings, scale, start, need, check)
    m = build("dense", pb, cp.plan, cp.W, cp.dyn.q, cp.dyn.ik_converged, need)
    if method in ("swing", "cam"):
        build("update", pb, settings, _zeros(validate.first_round(start, scale, cp, m)), cp, m)
    met = build("metrics", pb, m)
    build("final", pb, settings, margin, cp, m, met)
    return exes, seconds


STATE_FIELDS = ("delta_e_xy", "W", "qp_x", "qp_z", "qp_y")
"""What a state file (``part_*.npz`` beside each refined part) keeps of each gait's
final :class:`PlanStart` (relative form): the offsets, the swing and the QP iterates."""
REUSABLE = {"feasible", "sole_below_floor", "joint_velocity_limit", "joint_acceleration_limit", "joint_torque_limit",
            "contact_force", "cop_outside_sole"}
"""Reasons whose plans are converged fixed points (a start for a neighbour): the
plan is there, it is only the robot that cannot execute it."""


def state_path(part: str | os.PathLike) -> Path:
    return Path(part).with_suffix(".npz")


def _save_states(path: Path, idx: list[int], states: planner.PlanStart, usable: np.ndarray) -> None:
    n = len(idx)
    arrays = dict(zip(STATE_FIELDS, (states.delta_e_xy, states.W, states.qp.x, states.qp.z, states.qp.y)))
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, gait_index=np.asarray(idx), usable=usable[:n],
                        **{k: np.asarray(v)[:n] for k, v in arrays.items()})
    os.replace(tmp, path)


def _nearest(cfg: SweepConfig, points, gaits) -> np.ndarray:
    """For each grid point of ``points``, the index into ``gaits`` of the nearest
    one (Euclidean in grid points; ties: the first)."""
    at = np.asarray([cfg.grid_point(int(g)) for g in gaits], float)
    want = np.asarray(points, float)
    return np.argmin(((want[:, None, :] - at[None]) ** 2).sum(-1), axis=1)


def neighbour_starts(cfg: SweepConfig, part: Path, method: str, idx: list[int], template: planner.PlanStart):
    """Continuation (refined sweeps): for each gait of ``idx`` the converged state of
    its nearest gait (Euclidean in grid points) that a coarser level of ``method``
    planned with a :data:`REUSABLE` verdict. Returns (states like ``template``,
    has (len(template),) bool, the neighbours' gait indices or -1). Only coarser
    levels are read: they are complete before this level starts, so a resumed
    sweep chooses the same neighbours."""
    n = template.delta_e_xy.shape[0]
    none = (template, np.zeros(n, bool), np.full(n, -1))
    m = PART_RE.fullmatch(part.name)
    if not cfg.continuation or method == "baseline" or m is None or m.group(1) is None or int(m.group(1)) == 0:
        return none
    level = int(m.group(1))
    gaits, rows = [], []
    for f in sorted(part.parent.glob(f"part_r*_{method}.npz")):
        mf = PART_RE.fullmatch(f.with_suffix(".csv").name)
        if mf is None or int(mf.group(1)) >= level:
            continue
        with np.load(f) as z:
            keep = z["usable"]
            gaits += list(z["gait_index"][keep])
            rows.append({k: z[k][keep] for k in STATE_FIELDS})
    if not gaits:
        return none
    stack = {k: np.concatenate([r[k] for r in rows]) for k in STATE_FIELDS}
    pick = _nearest(cfg, [cfg.grid_point(i) for i in idx], gaits)
    pad = lambda a: np.concatenate([a, np.repeat(a[-1:], n - len(idx), 0)])  # noqa: E731
    take = {k: pad(v[pick]) for k, v in stack.items()}
    qp = template.qp._replace(x=take["qp_x"], z=take["qp_z"], y=take["qp_y"])
    states = template._replace(delta_e_xy=take["delta_e_xy"], W=take["W"], qp=qp)
    has = np.zeros(n, bool)
    has[:len(idx)] = True
    return states, has, np.asarray([int(gaits[k]) for k in pick] + [-1] * (n - len(idx)))


def _gait_columns(cfg: SweepConfig, st: gait.GaitStructure, base: dict, i: int) -> dict:
    """Gait ``i``'s parameter columns, step duration (the step period, lift-off
    to lift-off: t_ss + t_ds in a walk, t_ss + t_flight in a run) and speed."""
    full = gait.check_params(st, **(base | cfg.rows[i]))  # every key, a run's t_ds 0
    T = float(full["t_ss"]) + float(full["t_ds"]) + float(full["t_flight"])
    L = float(np.mean(np.asarray(full["step_length"], float)))
    r = {"gait_index": i, "step_duration": T, "speed": L / T}
    for k in param_columns(cfg):
        r[k] = float(np.mean(np.asarray(full[k], float)))
    return r


def compute_part(cfg: SweepConfig, idx: list[int], method: str, path: str | os.PathLike) -> tuple[str, int, float, float]:
    """Plan and validate the gaits ``idx`` (at most a chunk) with ``method``
    and write their part file ``path`` (atomically). Runs in this process or
    in a worker (:mod:`jaxcam.workers`); the executable is compiled (or
    loaded from the persistent cache) on first use in a process and kept.
    Returns (method, gaits, compute seconds, compile seconds spent)."""
    inputs = _inputs(cfg)
    st, base, settings, margin = inputs
    exes, compile_s = chunk_executables(cfg, inputs, method)
    rows_c = [cfg.rows[i] for i in idx]
    padded = rows_c + [rows_c[-1]] * (cfg.chunk - len(rows_c))  # fixed shape: one compile
    pb = gait_batch(st, base, padded)
    path = Path(path)
    neighbour, has, start_gait = neighbour_starts(cfg, path, method, idx, _start_template(st, pb))
    t0 = time.perf_counter()
    res, states = jax.device_get(jax.block_until_ready(evaluate_chunk(exes, method, pb, settings, margin, neighbour, has)))
    dt = time.perf_counter() - t0
    out_rows = []
    for j, i in enumerate(idx):
        r = _gait_columns(cfg, st, base, i) | {"method": method, "evaluation": "evaluated",
                                           "seconds_per_gait": dt / len(idx), "start_gait": int(start_gait[j])}
        for k, v in res.items():
            r[k] = v[j].item()
        r["reason"] = REASONS[int(res["reason"][j])]
        r["feasible"] = int(res["reason"][j]) == 0
        out_rows.append(r)
    if cfg.refine_stride is not None:  # the next level's starts, written before the part marks the task done
        usable = np.asarray([REASONS[int(c)] in REUSABLE for c in res["reason"]]) & np.asarray(res["converged"])
        _save_states(state_path(path), idx, states, usable)
    _write_atomic(path, _rows_text(table_columns(cfg), out_rows))
    return method, len(idx), dt, compile_s


METHOD_COST = {"baseline": 0, "ecmp": 1, "swing": 2, "cam": 3}
"""The methods' cost order (Algorithm 1's loop the costliest; a method not named: as ``cam``)."""


def _by_cost(methods) -> list[str]:
    """``methods``, the costliest first."""
    return sorted(methods, key=lambda m: -METHOD_COST.get(m, 3))


def next_method(queued: dict[str, list], running: dict[str, int], built: set) -> str | None:
    """Which method's task a free worker gets (:func:`run_sweep` over workers):
    of the methods with tasks ``queued``, the costliest that it can
    start at once, one whose executable is ``built`` (a task of it has
    finished) or that no worker is ``running`` (it compiles it, side by side
    with the others); only where none can start at once, the costliest (the
    worker waits for the executable another is building). None: no task."""
    live = [m for m in _by_cost(queued) if queued[m]]
    now = [m for m in live if m in built or running.get(m, 0) == 0]
    return (now or live)[0] if live else None


def _labels_of(cfg: SweepConfig, rows: list[dict]) -> dict[str, dict[tuple[int, int], str]]:
    """Per method, the reason of every planned row, by its grid point."""
    labels: dict[str, dict] = {m: {} for m in cfg.methods}
    for r in rows:
        if r["method"] in labels:
            labels[r["method"]][cfg.grid_point(int(r["gait_index"]))] = r["reason"]
    return labels


def read_parts(parts: str | os.PathLike, pattern: str = "part_*.csv") -> list[dict]:
    """The rows of the part files (as text), each with ``_level``: its refinement
    level (None for a brute-force part)."""
    rows = []
    for p in sorted(Path(parts).glob(pattern)):
        m = PART_RE.fullmatch(p.name)
        if m:
            with open(p, newline="") as f:
                rows += [r | {"_level": None if m.group(1) is None else int(m.group(1))} for r in csv.DictReader(f)]
    return rows


def refine_labels(cfg: SweepConfig, parts: str | os.PathLike) -> dict[str, dict[tuple[int, int], str]]:
    """Per method, the reason of every gait a refinement level planned (from its part files)."""
    return _labels_of(cfg, read_parts(parts, "part_r*.csv"))


def _cost(row: dict) -> int:
    """What a planned gait cost, in Algorithm 1 iterations (all rounds). An
    IK-unreachable gait is cheap: its IK gives up at the first failure. (A
    swing QP that runs ADMM and the polish to their caps no longer holds the
    rest of its chunk at them, :mod:`jaxcam.solvers.packed`: it counts as the
    iteration it is.)"""
    its = row.get("iterations", "0")
    return int(its) if its not in ("", "nan") else 0


def by_difficulty(cfg: SweepConfig, method: str, points: list, level: int, rows: list[dict]) -> list:
    """A level's points ordered by the cost of their nearest gait planned at a
    coarser level (:func:`_cost`), the costliest first (ties by grid order), so
    that each chunk holds gaits of like difficulty (a vmapped chunk runs its
    loops until its slowest member is done: hard gaits grouped together hold
    one chunk, not all) and the workers take the longest chunks first, the
    short ones last (longest processing time first: the level's last task is
    a short one, not the longest, while the other worker waits). Only coarser
    levels are read (complete before this one): a resumed sweep orders the
    same way."""
    known = [r for r in rows if r["method"] == method and r["_level"] is not None and r["_level"] < level]
    if not known:
        return list(points)
    near = _nearest(cfg, points, [r["gait_index"] for r in known])
    order = sorted(range(len(points)), key=lambda k: (-_cost(known[near[k]]), k))
    return [points[k] for k in order]


def _refine_tasks(cfg: SweepConfig, parts: Path, rows: list[dict] | None = None,
                  methods: tuple[str, ...] | None = None) -> dict[str, list]:
    """Per method (of ``methods``, default all), the missing tasks of its next
    refinement level (none: the method's refinement is done), its points
    :func:`by_difficulty`; ``rows``: :func:`read_parts` of the refinement's
    parts, when the caller has them."""
    rows = read_parts(parts, "part_r*.csv") if rows is None else rows
    labels = _labels_of(cfg, rows)
    by_method = {}
    for m in cfg.methods if methods is None else methods:
        nxt = refine.schedule(cfg.refine_shape(), cfg.refine_stride, labels[m])
        if nxt is None:
            continue
        level, points = nxt
        gaits = [cfg.gait_at(p) for p in by_difficulty(cfg, m, points, level, rows)]
        chunks = [gaits[k:k + cfg.chunk] for k in range(0, len(gaits), cfg.chunk)]
        by_method[m] = [(idx, m, str(part_path(parts, c, m, level))) for c, idx in enumerate(chunks)
                        if not part_path(parts, c, m, level).is_file()]
    return by_method


def run_sweep(cfg: SweepConfig, out: str | os.PathLike, resume: bool = False, progress: bool = True,
              max_chunks: int | None = None, workers: int = 1) -> dict:
    """Run (or resume) the sweep into ``out``; returns the summary (also summary.json).

    The work is one task per chunk and method, each
    written to its own part file when it finishes, so an interruption keeps
    every finished task and ``resume`` computes only the missing ones. With
    a ``refine:`` block the tasks come level by level (:mod:`jaxcam.refine`),
    each level's points in chunks, and resume replays the levels from the
    parts on disk. ``max_chunks`` computes the tasks of at most that many
    new chunks (refined: at most that many new tasks; an interruption on
    purpose, for tests); the table and summary then cover what exists.
    ``workers`` > 1 hands the tasks to that many worker processes, one
    pinned to each core (:mod:`jaxcam.workers`): the table is the same (a
    task to each free worker, the costliest it can start at once,
    :func:`next_method`; a refinement's levels go on per method).
    ``workers`` 0: one per core (at most one per task). Workers share the
    persistent compilation cache, and an executable is compiled by one of
    them while any other that needs it waits (:func:`_executable`).
    """
    out = Path(out)
    parts = out / "parts"
    manifest_path = out / "manifest.json"
    digest = cfg.digest()
    if resume and manifest_path.is_file():
        old = json.loads(manifest_path.read_text())
        if old.get("digest") != digest:
            raise SweepConfigError(f"--resume: {out} holds a different sweep (config digest {old.get('digest')}, "
                                   f"this one {digest}); use another --out or drop --resume")
    elif parts.is_dir():
        for f in [*parts.glob("part_*.csv"), *parts.glob("part_*.npz")]:
            f.unlink()
        for stale in ("mjx_table.csv", "mjx_summary.json", "mjx_agreement.json"):  # rollouts of the old sweep
            (out / stale).unlink(missing_ok=True)
    parts.mkdir(parents=True, exist_ok=True)
    _write_atomic(manifest_path, json.dumps({"digest": digest, "config": cfg.resolved()}, indent=2, default=str))

    n = len(cfg.rows)
    if cfg.refine_stride is None:
        n_chunks = -(-n // cfg.chunk)
        missing = [(c, m) for c in range(n_chunks) for m in cfg.methods
                   if not (resume and part_path(parts, c, m).is_file())]
        chunks = sorted({c for c, _ in missing})
        if max_chunks is not None:
            chunks = chunks[:max_chunks]
        missing_set = set(missing)
        by_method = {m: [(_chunk_indices(cfg, c), m, str(part_path(parts, c, m))) for c in chunks
                         if (c, m) in missing_set] for m in cfg.methods}
        todo = [t for m in cfg.methods for t in by_method[m]]
        workers = min(resolve_workers(workers), max(len(todo), 1))
        total = n * len(cfg.methods)
        initial = total - sum(len(_chunk_indices(cfg, c)) for c, _ in missing)
    else:
        todo = None  # level by level
        workers = resolve_workers(workers)
        total = initial = sum(len(v) for v in refine_labels(cfg, parts).values())
    t_start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=initial, unit="plan", dynamic_ncols=True,
                   desc=f"{Path(cfg.path).stem}: {' + '.join(cfg.methods)}"
                        + (" (refined)" if todo is None else "") + (f" ({workers} workers)" if workers > 1 else ""))
    stats = {"plans": 0, "compile": 0.0, "compute": 0.0}

    def finished(f):
        _, k, _, dt_compile = f.result()
        stats["compile"] = max(stats["compile"], dt_compile)  # the workers compile side by side
        stats["plans"] += k
        if bar is not None:
            bar.update(k)

    def run_tasks(tasks):
        """The tasks one after the other in this process."""
        if tasks:  # compile apart from the steady state (one compile per method: every chunk has one shape)
            inputs = _inputs(cfg)
            stats["compile"] += sum(chunk_executables(cfg, inputs, m)[1] for m in dict.fromkeys(m for _, m, _ in tasks))
        for idx, m, path in tasks:
            _, k, dt, _ = compute_part(cfg, idx, m, path)
            stats["compute"] += dt
            stats["plans"] += k
            if bar is not None:
                bar.update(k)

    def run_on_pool(pool, n_workers, budget, tasks=None):
        """The sweep's tasks in a pool of ``n_workers``: a brute-force sweep's
        ``tasks`` (per method), else the refinement's levels. A level depends
        on its own method's coarser levels only, so each method goes on to its
        next level as soon as its own is done. The host holds one task per worker and,
        when one finishes, gives that worker the next task of the costliest
        method it can start at once: one whose executable is built (a task of
        it has finished) or not yet being built elsewhere. So the workers
        compile the methods side by side, the cheap method's levels fill the
        time the costly one compiles (a worker handed a task whose executable
        another is compiling would wait for it), and its short tasks fill the
        costly levels' (or a brute-force sweep's costly tasks') last minutes.
        The table is the sequential one: each level's tasks are decided by the
        same parts."""
        import concurrent.futures as cf

        levels = tasks is None  # the refinement's: a method's next level is read from the parts when it is done
        queued = {m: list((tasks or {}).get(m, ())) for m in cfg.methods}  # the tasks not yet handed out
        left = {m: 0 for m in cfg.methods}  # ... handed out and not finished
        built: set = set()  # methods of which a task has finished
        running: dict = {}  # future -> its task (idx, method, path)
        refill = list(cfg.methods) if levels else []  # methods whose next level is to be read from the parts

        try:
            while True:
                if refill:
                    new = _refine_tasks(cfg, parts, methods=tuple(refill))
                    for m in refill:
                        queued[m] = list(new.get(m, []))
                    refill = []
                    if bar is not None:
                        waiting = [t for ts in queued.values() for t in ts] + list(running.values())
                        bar.total = bar.n + sum(len(idx) for idx, _, _ in waiting)
                        bar.refresh()
                while len(running) < n_workers and (budget is None or budget > 0):
                    m = next_method(queued, left, built)
                    if m is None:
                        break
                    task = queued[m].pop(0)
                    idx, _, path = task
                    running[pool.submit(compute_part, cfg, idx, m, path)] = task
                    left[m] += 1
                    budget = None if budget is None else budget - 1
                if not running:
                    return
                done, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
                for f in done:
                    m = running.pop(f)[1]
                    finished(f)
                    built.add(m)
                    left[m] -= 1
                    if levels and left[m] == 0 and not queued[m]:
                        refill.append(m)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)  # running tasks finish and are written
            raise

    with contextlib.ExitStack() as stack:
        pool = stack.enter_context(worker_pool(workers)) if workers > 1 else None
        if pool is not None:
            if todo is None:
                run_on_pool(pool, workers, max_chunks)
            else:  # max_chunks has chosen the chunks
                run_on_pool(pool, workers, None, by_method)
        elif todo is not None:
            run_tasks(todo)
        else:
            budget = max_chunks
            while budget is None or budget > 0:
                tasks = [t for ts in _refine_tasks(cfg, parts).values() for t in ts]
                if not tasks:
                    break
                if budget is not None:
                    tasks, budget = tasks[:budget], budget - min(budget, len(tasks))
                if bar is not None:
                    bar.total = bar.n + sum(len(idx) for idx, _, _ in tasks)
                    bar.refresh()
                run_tasks(tasks)
    if pool is not None:
        stats["compute"] = time.perf_counter() - t_start - stats["compile"]
    if bar is not None:
        bar.close()
    computed, compile_s, compute_s = stats["plans"], stats["compile"], stats["compute"]
    # `computed` counts plans: each task plans its gaits with one method
    timing = {
        "gaits_per_second": computed / len(cfg.methods) / compute_s if compute_s > 0 else None,  # all methods of a gait
        "plans_per_second": computed / compute_s if compute_s > 0 else None,
        "compile_seconds": compile_s, "wall_seconds": time.perf_counter() - t_start,
        "gaits_computed": computed // len(cfg.methods), "plans_computed": computed,
        "workers": workers,
        "anchor": "paper: 6.87 ms per plan (146 plans/s) on one i7-11700K core",
    }
    return collect(out, cfg, timing)


def read_table(path: str | os.PathLike) -> list[dict]:
    """table.csv (or a part) as a list of dicts with numbers parsed."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in r.items():
            if k in ("method", "reason", "evaluation"):
                continue
            if v in ("true", "false"):
                r[k] = v == "true"
            else:
                try:
                    r[k] = int(v) if k in ("gait_index", "iterations", "qp_status_max", "start_gait") and v != "nan" else float(v)
                except ValueError:
                    pass
    return rows


def collect(out: Path, cfg: SweepConfig, timing: dict | None = None) -> dict:
    """Join the finished parts into table.csv and write summary.json."""
    out = Path(out)
    rows = read_parts(out / "parts")
    if cfg.refine_stride is not None:  # the parts just read are the refinement's, all of them
        if not _refine_tasks(cfg, out / "parts", rows):
            rows += inferred_rows(cfg, _labels_of(cfg, rows))
    order = {m: i for i, m in enumerate(cfg.methods)}
    rows.sort(key=lambda r: (int(r["gait_index"]), order.get(r["method"], len(order))))
    _write_atomic(out / "table.csv", _rows_text(table_columns(cfg), rows))
    merge_mjx_columns(out)
    rows = read_table(out / "table.csv")
    summary = summarize(rows, cfg)
    evaluated = {m: sum(r["evaluation"] == "evaluated" for r in rows if r["method"] == m) for m in cfg.methods}
    summary["grid_size"] = len(cfg.rows)
    summary["evaluated"] = len({r["gait_index"] for r in rows if r["evaluation"] == "evaluated"})
    summary["evaluated_per_method"] = evaluated
    summary.update(timing or {"gaits_per_second": None})
    summary["complete"] = len(rows) == len(cfg.rows) * len(cfg.methods)
    _write_atomic(out / "summary.json", json.dumps(summary, indent=2, default=str))
    return summary


def inferred_rows(cfg: SweepConfig, labels_by_method: dict) -> list[dict]:
    """The rows a complete refinement did not plan (``labels_by_method``: the planned
    reasons, :func:`refine_labels`): each gait's reason inferred from the uniform cell
    around it (:func:`jaxcam.refine.infer`), its margins NaN."""
    st, _, gcfg = gait.load_gait(cfg.gait)
    base = dict(gcfg.get("params", {}) or {})
    rows = []
    for m, labels in labels_by_method.items():
        for point, reason in refine.infer(cfg.refine_shape(), cfg.refine_stride, labels).items():
            if point in labels:
                continue
            r = {c: "nan" for c in RESULT_COLUMNS + TIMING_COLUMNS}
            r |= _gait_columns(cfg, st, base, cfg.gait_at(point)) | {"method": m, "evaluation": "inferred",
                                                                  "reason": reason, "feasible": reason == "feasible"}
            rows.append({k: _fmt(v) for k, v in r.items()})
    return rows


def merge_mjx_columns(out: Path) -> None:
    """Add the ``mjx_*`` columns of ``mjx_table.csv`` (``jaxcam validate``) to
    table.csv, joined on (gait_index, method); rows not validated get them empty."""
    out = Path(out)
    extra_path = out / "mjx_table.csv"
    if not extra_path.is_file():
        return
    with open(extra_path, newline="") as f:
        extra = {(r["gait_index"], r["method"]): r for r in csv.DictReader(f)}
    with open(out / "table.csv", newline="") as f:
        reader = csv.DictReader(f)
        cols = [c for c in reader.fieldnames if not c.startswith("mjx_")]
        rows = list(reader)
    new = [c for c in next(iter(extra.values()), {}) if c.startswith("mjx_")]
    merged = [r | {c: extra.get((r["gait_index"], r["method"]), {}).get(c, "") for c in new} for r in rows]
    _write_atomic(out / "table.csv", _rows_text(cols + new, merged))


def summarize(rows: list[dict], cfg: SweepConfig) -> dict[str, Any]:
    best, counts, best_row = {}, {}, {}
    for m in cfg.methods:
        mine = [r for r in rows if r["method"] == m]
        ok = [r for r in mine if r["feasible"]]
        top = max(ok, key=lambda r: r["speed"]) if ok else None
        best[m] = top["speed"] if top else None
        best_row[m] = {k: top[k] for k in param_columns(cfg) + ["speed", "gait_index"]} if top else None
        counts[m] = {reason: sum(r["reason"] == reason for r in mine) for reason in REASONS}
    gain = None
    if best.get("baseline") and best.get("cam"):
        gain = best["cam"] / best["baseline"] - 1.0
    return {
        "max_feasible_speed": best,
        "max_feasible_gait": best_row,
        "cam_speed_gain": gain,
        "reason_counts": counts,
        "n_gaits": len(cfg.rows),
        "n_rows": len(rows),
        "gait_file": cfg.gait,
        "sweep_file": cfg.path,
        "config": cfg.resolved(),
    }
