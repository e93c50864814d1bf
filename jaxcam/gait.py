"""Gait parameters, footsteps, contact schedule and the desired CoP (paper Sec. III).

Two kinds of input, kept apart:

* :class:`GaitStructure` (static, hashable): number of steps, waypoint
  intervals per phase, which foot swings first. A change recompiles.
* :class:`GaitParams` (a pytree of traced float64 arrays): step lengths,
  widths, lateral offsets, turn angles and step heights per step, timings,
  swing apex height, CoM height Delta z, heel-to-toe CoP shift. New values
  never recompile; every field can be batched with ``vmap`` and
  differentiated.

Timeline (every gait starts and ends at rest in double support):

    settle hold | shift to stance | SS_1 | DS_1 | SS_2 | ... | SS_n | shift to middle | settle hold
      t_settle      t_settle        t_ss   t_ds                t_ss     t_settle          t_settle

A run (``structure.mode: run``) has a flight phase FL_k of t_flight between
its stances instead of the double support, and no double support between
steps: SS_1 | FL_1 | SS_2 | ... | FL_{n-1} | SS_n. Its first stance starts
from the shift to stance (the run starts from standing) and its last ends in
the shift to the middle (it stops there). In a stance between two flights
the foot touches down at its start and takes off at its end; the speed of a
straight run is L / (t_ss + t_flight).

Footholds: F_-1 (initial right, or left if the left foot swings first) and
F_0 (initial stance foot) at y = -+ w/2. Step k (1..n) moves the foot that
stood on F_{k-2} to F_k = c_k + R(theta_k) (0, +-w/2, 0), with the centre
line c_k = c_{k-1} + R(theta_k) (L_k, d_k, 0) + (0, 0, h_k) and heading
theta_k = theta_{k-1} + turn_k; the last step's L_n is scaled by
last_step_scale (0 brings the feet side by side at the end). The speed of a
straight walk is L / (t_ss + t_ds) (``GaitParams.step_period``); a paper
"stride" is two steps.

Desired CoP (Sec. III): it stays on the stance foot in single support
(moving heel to toe by +-heel_toe along the foot if asked) and moves
linearly from foot to foot in double support. A flight has no CoP: its
waypoints carry the line from the take-off toe to the touch-down heel only so
that every waypoint has a contact plane (:mod:`jaxcam.dcm` sets the eCMP to
the CoM there, and nothing reads a CoP in flight).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import yaml

SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT, SUPPORT_FLIGHT = 0, 1, 2, 3
MODES = ("walk", "run")
GRAVITY = 9.81  # m/s^2, MuJoCo's default |gravity|
NO_FORCE = 1e-6
"""N: a planned contact force smaller than this is none (a run's flight, and
its take-off and touch-down, where the closed form's force is zero to
round-off, ~1e-10 N): no sole carries it and it has no CoP. A larger force
with f_z <= 0 is a sole that would pull."""


def no_contact_force(f):
    """(...,) whether the planned contact force f (..., 3) is none (``NO_FORCE``)."""
    return jnp.linalg.norm(f, axis=-1) <= NO_FORCE


@dataclasses.dataclass(frozen=True)
class GaitStructure:
    """Static structure of a gait: counts only (a change recompiles)."""

    n_steps: int = 4
    n_ss: int = 20  # waypoint intervals per single-support phase
    n_ds: int = 6  # per double-support phase
    n_settle: int = 10  # per settle phase (hold and shift, at start and end)
    first_swing: str = "right"
    mode: str = "walk"  # "walk" (double support between steps) or "run" (flight between steps)
    n_fl: int = 6  # waypoint intervals per flight phase (a run)

    def __post_init__(self):
        for f in ("n_steps", "n_ss", "n_ds", "n_settle", "n_fl"):
            v = getattr(self, f)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{f}: {v!r} must be an integer >= 1")
        if self.first_swing not in ("left", "right"):
            raise ValueError(f"first_swing: {self.first_swing!r} must be 'left' or 'right'")
        if self.mode not in MODES:
            raise ValueError(f"mode: {self.mode!r} must be one of {', '.join(MODES)}")
        if self.running and self.n_steps < 2:
            raise ValueError(f"n_steps: {self.n_steps} is too few for mode 'run' (a flight needs 2 steps or more)")

    @property
    def running(self) -> bool:
        return self.mode == "run"

    @property
    def phases(self) -> tuple[tuple[str, int], ...]:
        """(kind, step index) of each phase in order."""
        ph = [("hold", 0), ("shift_in", 0)]
        for k in range(1, self.n_steps + 1):
            ph.append(("ss", k))
            if k < self.n_steps:
                ph.append(("fl" if self.running else "ds", k))
        ph += [("shift_out", self.n_steps), ("hold", self.n_steps)]
        return tuple(ph)

    def intervals(self, kind: str) -> int:
        return {"hold": self.n_settle, "shift_in": self.n_settle, "shift_out": self.n_settle, "ss": self.n_ss, "ds": self.n_ds,
                "fl": self.n_fl}[kind]

    @property
    def n_waypoints(self) -> int:
        return 1 + sum(self.intervals(k) for k, _ in self.phases)

    def swing_side(self, k: int) -> str:
        """Side of the foot that swings in step k (1-based)."""
        other = "left" if self.first_swing == "right" else "right"
        return self.first_swing if k % 2 == 1 else other


PER_STEP = ("step_length", "lateral_offset", "turn", "step_height")
SCALARS = ("step_width", "t_ss", "t_ds", "t_settle", "swing_height", "com_height", "heel_toe", "last_step_scale",
           "t_flight")


@functools.partial(jax.tree_util.register_dataclass, data_fields=list(PER_STEP + SCALARS), meta_fields=[])
@dataclasses.dataclass(frozen=True)
class GaitParams:
    """Traced gait numbers (SI units). Per-step fields have shape (n_steps,)."""

    step_length: jax.Array  # m, forward advance of the centre line per step
    lateral_offset: jax.Array  # m, sideways advance of the centre line per step
    turn: jax.Array  # rad, heading change per step
    step_height: jax.Array  # m, terrain up (+) or down (-) per step
    step_width: jax.Array  # m, distance between the feet's centre lines
    t_ss: jax.Array  # s, single-support time
    t_ds: jax.Array  # s, double-support time (>= 0)
    t_settle: jax.Array  # s, each settle phase at start and end
    swing_height: jax.Array  # m, swing apex above the higher foothold
    com_height: jax.Array  # m, Delta z: VRP height above the eCMP, b = sqrt(Delta z / g)
    heel_toe: jax.Array  # m, CoP shift from heel to toe in single support (+-)
    last_step_scale: jax.Array  # the last step's length is step_length x this (0: it closes the feet)
    t_flight: jax.Array  # s, flight time between stances (a run; 0 in a walk)

    @property
    def step_period(self):
        """s, the time from one step's lift-off to the next's: t_ss + t_ds in a
        walk, t_ss + t_flight in a run (the other is 0)."""
        return self.t_ss + self.t_ds + self.t_flight

    @property
    def b(self):
        """DCM time constant b = sqrt(Delta z / g) (Sec. II-B)."""
        return jnp.sqrt(self.com_height / GRAVITY)


DEFAULTS: dict[str, float] = {
    "step_length": 0.15,
    "lateral_offset": 0.0,
    "turn": 0.0,
    "step_height": 0.0,
    "step_width": 0.17,
    "t_ss": 0.7,
    "t_ds": 0.2,
    "t_settle": 1.0,
    "swing_height": 0.05,
    "com_height": 0.82,
    "heel_toe": 0.0,
    "last_step_scale": 1.0,
    "t_flight": 0.0,
}

# (low, high, inclusive-low) allowed ranges, SI units
RANGES: dict[str, tuple[float, float, bool]] = {
    "step_length": (-1.5, 1.5, True),
    "lateral_offset": (-1.0, 1.0, True),
    "turn": (-math.pi / 2, math.pi / 2, True),
    "step_height": (-0.5, 0.5, True),
    "step_width": (0.0, 1.0, False),
    "t_ss": (0.0, 10.0, False),
    "t_ds": (0.0, 10.0, True),
    "t_settle": (0.0, 10.0, False),
    "swing_height": (0.0, 1.0, True),
    "com_height": (0.0, 3.0, False),
    "heel_toe": (0.0, 0.2, True),
    "last_step_scale": (0.0, 1.0, True),
    "t_flight": (0.0, 2.0, True),
}


def make_params(structure: GaitStructure, **values: Any) -> GaitParams:
    """GaitParams from scalars or per-step lists, checked at the boundary.

    Per-step fields accept a scalar (broadcast to every step) or a list of
    n_steps numbers. Raises ValueError naming the field and its allowed range.
    """
    return GaitParams(**{k: jnp.asarray(v) for k, v in check_params(structure, **values).items()})


def check_params(structure: GaitStructure, **values: Any) -> dict[str, np.ndarray]:
    """:func:`make_params`' checks and values as host arrays, one per field (no
    JAX arrays made: what a sweep runs on each of its thousands of rows)."""
    unknown = set(values) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"{sorted(unknown)[0]}: unknown gait parameter (known: {', '.join(DEFAULTS)})")
    out = {}
    for name, default in DEFAULTS.items():
        v = values.get(name, default)
        try:
            arr = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}: {v!r} is not a number") from e
        if name in PER_STEP:
            if arr.ndim == 0:
                arr = np.full(structure.n_steps, float(arr))
            if arr.shape != (structure.n_steps,):
                raise ValueError(f"{name}: needs a number or {structure.n_steps} numbers (one per step), got shape {arr.shape}")
        elif arr.ndim != 0:
            raise ValueError(f"{name}: must be one number, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: {v!r} must be finite")
        lo, hi, incl = RANGES[name]
        bad = (arr < lo) | (arr > hi) if incl else (arr <= lo) | (arr > hi)
        if np.any(bad):
            rng = f"[{lo}, {hi}]" if incl else f"({lo}, {hi}]"
            raise ValueError(f"{name}: {v!r} is outside the allowed range {rng}")
        out[name] = arr
    if structure.running:
        if not out["t_flight"] > 0.0:
            raise ValueError(f"t_flight: {float(out['t_flight'])!r} must be > 0 in a run (structure.mode: run); "
                             "allowed (0.0, 2.0]")
        if "t_ds" in values and out["t_ds"] != 0.0:
            raise ValueError(f"t_ds: {float(out['t_ds'])!r}: a run has no double support between steps "
                             "(structure.mode: run); its stances are t_ss and its flights t_flight")
        out["t_ds"] = np.asarray(0.0)  # so that a step lasts t_ss + t_ds + t_flight in both modes
    elif out["t_flight"] != 0.0:
        raise ValueError(f"t_flight: {float(out['t_flight'])!r} must be 0 in a walk; set structure.mode: run for flight")
    return out


def load_gait(path: str | Path, overrides: dict[str, Any] | None = None) -> tuple[GaitStructure, GaitParams, dict]:
    """Read a gait YAML: ``structure:`` (static counts) and ``params:`` (numbers)."""
    cfg = yaml.safe_load(Path(path).read_text()) or {}
    st_cfg = dict(cfg.get("structure", {}) or {})
    par = dict(cfg.get("params", {}) or {})
    for k, v in (overrides or {}).items():
        if k in GaitStructure.__dataclass_fields__:
            st_cfg[k] = v
        else:
            par[k] = v
    bad = set(st_cfg) - set(GaitStructure.__dataclass_fields__)
    if bad:
        raise ValueError(f"structure.{sorted(bad)[0]}: unknown (known: {', '.join(GaitStructure.__dataclass_fields__)})")
    st = GaitStructure(**st_cfg)
    return st, make_params(st, **par), cfg


# ----------------------------------------------------------------------------
# Footsteps, phases, waypoint times, CoP
# ----------------------------------------------------------------------------


class Footsteps(NamedTuple):
    """Footholds F_-1 .. F_n (index k + 1): sole centres on the ground, world."""

    pos: jax.Array  # (n + 2, 3)
    yaw: jax.Array  # (n + 2,)
    is_left: np.ndarray  # (n + 2,) static bool


def _rot2(theta):
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[c, -s], [s, c]])


def footsteps(p: GaitParams, st: GaitStructure) -> Footsteps:
    """Footholds from the parameters (see the module docstring)."""
    half = 0.5 * p.step_width
    first_left = st.first_swing == "right"  # F_0 is the stance foot
    side0 = 1.0 if first_left else -1.0
    zero = jnp.zeros((), p.t_ss.dtype)
    pos = [jnp.array([zero, -side0 * half, zero]), jnp.array([zero, side0 * half, zero])]
    yaw = [zero, zero]
    is_left = [not first_left, first_left]
    c = jnp.zeros(3, p.t_ss.dtype)
    theta = zero
    for k in range(1, st.n_steps + 1):
        theta = theta + p.turn[k - 1]
        R = _rot2(theta)
        L = p.step_length[k - 1] * (p.last_step_scale if k == st.n_steps else 1.0)
        adv = R @ jnp.stack([L, p.lateral_offset[k - 1]])
        c = c + jnp.concatenate([adv, p.step_height[k - 1][None]])
        left = st.swing_side(k) == "left"
        off = R @ jnp.stack([zero, half if left else -half])
        pos.append(c + jnp.concatenate([off, zero[None]]))
        yaw.append(theta)
        is_left.append(left)
    return Footsteps(jnp.stack(pos), jnp.stack(yaw), np.array(is_left))


class Phase(NamedTuple):
    kind: str
    step: int
    start: jax.Array
    duration: jax.Array
    n: int  # waypoint intervals


def phase_table(p: GaitParams, st: GaitStructure) -> list[Phase]:
    dur = {"hold": p.t_settle, "shift_in": p.t_settle, "shift_out": p.t_settle, "ss": p.t_ss, "ds": p.t_ds,
           "fl": p.t_flight}
    out, t = [], jnp.zeros((), p.t_ss.dtype)
    for kind, k in st.phases:
        out.append(Phase(kind, k, t, dur[kind], st.intervals(kind)))
        t = t + dur[kind]
    return out


def phase_starts(st: GaitStructure) -> dict[tuple[str, int], int]:
    """Static index of each phase's first waypoint, by (kind, step index)."""
    out, i = {}, 0
    for kind, k in st.phases:
        out[kind, k] = i
        i += st.intervals(kind)
    return out


def waypoint_times(p: GaitParams, st: GaitStructure) -> jax.Array:
    """(n_w,) waypoint times t (Sec. IV): a fixed count per phase, evenly spaced."""
    ts = [jnp.zeros((1,), p.t_ss.dtype)]
    for ph in phase_table(p, st):
        ts.append(ph.start + ph.duration * jnp.arange(1, ph.n + 1) / ph.n)
    return jnp.concatenate(ts)


def _per_segment(st: GaitStructure, value) -> np.ndarray:
    """(n_w - 1,) int32: ``value(kind, k)`` of each phase, once per waypoint segment in it."""
    return np.array([value(kind, k) for kind, k in st.phases for _ in range(st.intervals(kind))], dtype=np.int32)


def support_of_segments(st: GaitStructure) -> np.ndarray:
    """(n_w - 1,) static support code of each waypoint segment."""
    def code(kind, k):
        if kind == "fl":
            return SUPPORT_FLIGHT
        if kind != "ss":
            return SUPPORT_DOUBLE
        return SUPPORT_LEFT if st.swing_side(k) == "right" else SUPPORT_RIGHT  # the stance foot is the other

    return _per_segment(st, code)


WAYPOINT_WALK, WAYPOINT_FREE, WAYPOINT_PUSH = 0, 1, 2


def waypoint_rules(st: GaitStructure) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Static rule of each waypoint's eCMP for :mod:`jaxcam.dcm`, (n_w,) each:
    (rule, s, k). ``WAYPOINT_WALK``: the eCMP is the desired CoP (every
    waypoint of a walk; a run's holds and shifts, their ends included).
    ``WAYPOINT_FREE``: no contact force, the eCMP is the CoM (a run's flight
    waypoints, take-off and touch-down included). ``WAYPOINT_PUSH``: inside a
    run's stance k (1-based), at fraction s of it. k is 0 where not a push."""
    rule, frac, step = [WAYPOINT_WALK], [0.0], [0]
    for kind, k in st.phases:
        n = st.intervals(kind)
        for j in range(1, n + 1):
            s = j / n
            if kind == "fl" or (kind == "ss" and st.running and j == n and k < st.n_steps):
                r = WAYPOINT_FREE  # flight, and the take-off that ends a stance before one
            elif kind == "ss" and st.running and j < n:
                r = WAYPOINT_PUSH
            else:
                r = WAYPOINT_WALK
            rule.append(r)
            frac.append(s)
            step.append(k if r == WAYPOINT_PUSH else 0)
    return np.array(rule, np.int32), np.array(frac), np.array(step, np.int32)


def stance_of_segments(st: GaitStructure) -> np.ndarray:
    """(n_w - 1,) static index into :func:`footsteps`' ``pos`` of the stance
    foothold of each waypoint segment in single support (step k stands on
    F_{k-1} = pos[k]); 0 elsewhere (no single stance). With
    :func:`support_of_segments` it labels a segment, so that a sample's
    support and its stance sole come from the same segment index."""
    return _per_segment(st, lambda kind, k: k if kind == "ss" else 0)


def cop_waypoints(p: GaitParams, st: GaitStructure, fs: Footsteps | None = None) -> jax.Array:
    """(n_w, 3) desired CoP at the waypoint times, P of eq. (8)."""
    fs = footsteps(p, st) if fs is None else fs
    F = fs.pos  # F[k + 1] is foothold F_k
    mid0 = 0.5 * (F[0] + F[1])
    n = st.n_steps
    mid_end = 0.5 * (F[n] + F[n + 1])

    def heading(k):
        return jnp.stack([jnp.cos(fs.yaw[k + 1]), jnp.sin(fs.yaw[k + 1]), 0.0 * fs.yaw[k + 1]])

    heel = lambda k: F[k + 1] - p.heel_toe * heading(k)  # noqa: E731
    toe = lambda k: F[k + 1] + p.heel_toe * heading(k)  # noqa: E731
    pts = [mid0[None]]
    for kind, k in st.phases:
        m = st.intervals(kind)
        s = (jnp.arange(1, m + 1) / m)[:, None]
        if kind == "hold":
            a = b = mid0 if k == 0 else mid_end
        elif kind == "shift_in":
            a, b = mid0, heel(0)
        elif kind == "ss":  # stance on F_{k-1}
            a, b = heel(k - 1), toe(k - 1)
        elif kind in ("ds", "fl"):  # from F_{k-1} to the foot just placed, F_k (in flight: no CoP, see below)
            a, b = toe(k - 1), heel(k)
        else:  # shift_out: from the last stance foot to the middle
            a, b = toe(n - 1), mid_end
        pts.append(a[None] + s * (b - a)[None])
    return jnp.concatenate(pts)


def cam_waypoints(st: GaitStructure, values=None) -> tuple[jax.Array, jax.Array]:
    """Desired CAM L_c^d and its rate at the waypoints (Sec. III): zero by default.

    ``values`` may be a user's (n_w, 3) CAM (kg m^2/s) or a pair (L, L_dot)
    of such arrays.
    """
    n = st.n_waypoints
    if values is None:
        z = jnp.zeros((n, 3))
        return z, z
    L, Ld = values if isinstance(values, tuple) else (values, None)
    L = jnp.asarray(L, dtype=jnp.float64)
    if L.shape != (n, 3):
        raise ValueError(f"cam: needs shape ({n}, 3) (one row per waypoint), got {L.shape}")
    Ld = jnp.zeros_like(L) if Ld is None else jnp.asarray(Ld, dtype=jnp.float64)
    if Ld.shape != (n, 3):
        raise ValueError(f"cam_rate: needs shape ({n}, 3), got {Ld.shape}")
    return L, Ld
