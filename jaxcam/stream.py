"""Continuous batching of Algorithm 1: fixed slots, one iteration per call.

A vmapped ``while_loop`` runs until its slowest member is done, so a batch of
gaits planned in one program (:func:`jaxcam.validate.plan_within_limits` under
``vmap``) pays for its hardest gait's iterations and limit rounds with every
member. Here a batch of ``S`` *slots* takes one step of Algorithm 1's map
(:func:`jaxcam.planner.algorithm1_map`) per call of a compiled program
(:func:`step`); a gait whose fixed point has converged (or reached
``max_iter``) leaves its slot, which the next gait of the queue takes. The
finished gaits are validated ``S`` at a time by a second program (the
caller's ``finish``: the final plan, the dense motion, the limit overshoot and
the verdict), and a gait whose swing overshoots a joint limit between the
QP's samples goes back into the queue for another round with its bounds
scaled (the rule of :func:`jaxcam.validate.plan_within_limits`, which this
reproduces gait by gait). A method without iterations (the baseline) is
``finish`` alone.

The slots live on the host between calls (numpy); each gait's path through
the map is the one :func:`jaxcam.planner.plan_cam` takes, so its plan is the
same whatever its slot's neighbours are doing.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import gait, planner

tree_map = jax.tree_util.tree_map


class Slots(NamedTuple):
    """``S`` gaits in the middle of Algorithm 1 (every leaf has a leading slot axis)."""

    p: gait.GaitParams
    scale: jax.Array  # (S, n_steps, 2, n_leg) the factors on each phase's joint bounds (this round's)
    x: tuple  # tuple(PlanStart): the iterate
    aux: tuple  # the last iteration's (cam_rate, qp_status, qp_iterations)
    it: jax.Array  # (S,) int32: iterations in this round
    done: jax.Array  # (S,) bool: the last iteration moved the offsets by at most tol (line 21)
    live: jax.Array  # (S,) bool: the slot holds a gait


def step(model: planner.PlannerModel, st: gait.GaitStructure, method: str, settings: planner.PlannerSettings,
         max_iter: jax.Array, slots: Slots) -> Slots:
    """One iteration of Algorithm 1 in every slot whose gait is still iterating
    (live, not converged, below ``max_iter``, traced); the other slots come
    back as they were and solve nothing (the map's ``on``)."""

    def one(p, scale, x, aux, it, done, live):
        T, distance = planner.algorithm1_map(model, p, st, method, settings, True, scale)
        on = live & ~done & (it < max_iter)
        x_new, aux_new = T(x, None, on)
        d = distance(x_new, x)
        keep = lambda new, old: tree_map(lambda a, b: jnp.where(on, a, b), new, old)  # noqa: E731
        return keep(x_new, x), keep(aux_new, aux), jnp.where(on, it + 1, it), jnp.where(on, d <= settings.tol, done)

    x, aux, it, done = jax.vmap(one)(slots.p, slots.scale, slots.x, slots.aux, slots.it, slots.done, slots.live)
    return slots._replace(x=x, aux=aux, it=it, done=done)


def empty_slots(model: planner.PlannerModel, st: gait.GaitStructure, method: str, p: gait.GaitParams) -> Slots:
    """Zeros shaped as the slots of the batch ``p`` (numpy, writable)."""
    n_leg = model.leg_dofs.shape[0] // 2

    def one(p):
        start = tuple(planner.PlanStart.cold(model, p, st))
        scale = jnp.ones((st.n_steps, 2, n_leg))
        T, _ = planner.algorithm1_map(model, p, st, method, planner.PlannerSettings(), True, scale)
        aux = jax.eval_shape(lambda x: T(x, None, jnp.asarray(True))[1], start)
        return p, scale, start, aux

    shapes = jax.eval_shape(jax.vmap(one), p)
    n = jax.tree_util.tree_leaves(p)[0].shape[0]
    zeros = tree_map(lambda a: np.zeros(a.shape, a.dtype), shapes)
    return Slots(*zeros, np.zeros(n, np.int32), np.zeros(n, bool), np.zeros(n, bool))


@dataclasses.dataclass
class Gait:
    """One gait on its way through the stream (host side, unbatched numpy leaves)."""

    key: Any  # the caller's handle
    p: Any  # gait.GaitParams
    x: Any  # tuple(PlanStart): where this round starts
    scale: np.ndarray
    round: int = 0
    iterations: int = 0  # of the rounds before this one
    seconds: float = 0.0  # its share of the calls' time so far


def _get(tree, j):
    """Slot ``j`` of a batch, copied (the slots are written in place)."""
    return tree_map(lambda a: np.array(a[j]), tree)


def _put(tree, j, item) -> None:
    jax.tree_util.tree_map(lambda a, v: a.__setitem__(j, v), tree, item)


def _host(tree):
    """Device results as writable numpy."""
    return tree_map(lambda a: np.array(a), jax.device_get(tree))


def run(gaits: list[Gait], slots: Slots, step_fn: Callable | None, finish_fn: Callable, max_iter: int,
        rounds: int, done: Callable[[Gait, dict, Any], None]) -> dict:
    """Plan and validate ``gaits`` through ``slots`` (:func:`empty_slots`).

    ``step_fn(slots) -> slots``: the compiled :func:`step` with ``max_iter``
    (None: the method does not iterate, every gait goes straight to
    ``finish_fn``).
    ``finish_fn(p, scale, x, aux, it, done) -> (out, need, new_scale, x_end,
    extra)`` on a batch of ``S`` finished gaits: ``out`` the verdict (a dict
    of (S,) arrays, its ``iterations`` this round's), ``need`` (S,) another
    round (with ``new_scale``, from ``x_end``, the plan's state), ``extra``
    what the caller keeps of each gait. A gait needing another round after
    ``rounds`` further ones is final. ``done(gait, out_row, extra_row)`` is
    called once per gait, as it finishes (``out_row['iterations']`` counts
    every round). Returns the calls' counts and seconds."""
    S = slots.it.shape[0]
    queue = collections.deque(gaits)
    held: list[Gait | None] = [None] * S
    finished: list[tuple[Gait, Any, Any, int, bool]] = []
    stats = {"steps": 0, "step_seconds": 0.0, "finishes": 0, "finish_seconds": 0.0, "slot_steps": 0}
    aux0 = tree_map(lambda a: np.zeros_like(a[0]), slots.aux)

    def validate(batch):
        pad = batch + [batch[0]] * (S - len(batch))
        stack = lambda xs: tree_map(lambda *a: np.stack(a), *xs)  # noqa: E731
        args = (stack([g.p for g, *_ in pad]), np.stack([g.scale for g, *_ in pad]), stack([x for _, x, *_ in pad]),
                stack([a for _, _, a, _, _ in pad]), np.asarray([i for *_, i, _ in pad], np.int32),
                np.asarray([d for *_, d in pad], bool))
        t0 = time.perf_counter()
        out, need, new_scale, x_end, extra = _host(finish_fn(*args))
        dt = time.perf_counter() - t0
        stats["finishes"] += 1
        stats["finish_seconds"] += dt
        for i, (g, _, _, it, _) in enumerate(batch):
            g.seconds += dt / len(batch)
            if bool(need[i]) and g.round < rounds:
                queue.appendleft(Gait(g.key, g.p, _get(x_end, i), new_scale[i], g.round + 1, g.iterations + it,
                                      g.seconds))
            else:
                row = {k: v[i] for k, v in out.items()}
                row["iterations"] = g.iterations + it
                g.iterations += it
                done(g, row, _get(extra, i))

    while queue or any(h is not None for h in held) or finished:
        for j in range(S):  # refill
            if held[j] is None and queue:
                g = queue.popleft()
                held[j] = g
                _put(slots.p, j, g.p)
                slots.scale[j] = g.scale
                _put(slots.x, j, g.x)
                _put(slots.aux, j, aux0)
                slots.it[j], slots.done[j], slots.live[j] = 0, False, True
        n_live = sum(h is not None for h in held)
        if step_fn is not None and n_live:
            t0 = time.perf_counter()
            new = _host(step_fn(slots))
            dt = time.perf_counter() - t0
            stats["steps"] += 1
            stats["step_seconds"] += dt
            stats["slot_steps"] += n_live
            slots = slots._replace(x=new.x, aux=new.aux, it=new.it, done=new.done)
        for j, g in enumerate(held):
            if g is None:
                continue
            if step_fn is not None:
                g.seconds += dt / n_live
                if not (slots.done[j] or slots.it[j] >= max_iter):
                    continue
            finished.append((g, _get(slots.x, j), _get(slots.aux, j), int(slots.it[j]), bool(slots.done[j])))
            held[j] = None
            slots.live[j] = False
        idle = not queue and not any(h is not None for h in held)
        while len(finished) >= S or (idle and finished):
            batch, finished = finished[:S], finished[S:]
            validate(batch)
            idle = not queue and not any(h is not None for h in held)
    return stats
