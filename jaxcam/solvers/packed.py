"""A while loop whose finished members stop holding a vmapped batch.

``jax.lax.while_loop`` under ``jax.vmap`` runs its body for every member of
the batch until the last one is done (the finished ones are frozen by a
select). Where most members need a few iterations and one needs many (the
swing QPs of a chunk of gaits: most are solved in tens of ADMM steps and a
few polish passes, an infeasible one runs ADMM to its cap and every pass),
the batch pays the longest member's count at full width.

:func:`packed_while_loop` is ``lax.while_loop`` for one problem. Under
``vmap``, of any nesting (a chunk of gaits, each with its swing phases), its
batching rule (``jax.custom_batching.custom_vmap``) runs one loop over all
the batch's members, flattened: at full width N while more than N / ``PACK``
members are running, then on those alone, packed into a batch of width
N / ``PACK`` (finished members fill it up and stay as they are), and puts
them back. Each member goes through the same iterations as in the plain
vmapped loop, so the results are the same (tests/test_packed.py checks them
bit for bit; XLA may round a narrower batch differently in the last bit);
only the work on finished members is saved.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

PACK = 8
"""A batch of N runs at full width until at most N // PACK members are running."""


def packed_while_loop(cond_fun: Callable[[Any, Any], jax.Array], body_fun: Callable[[Any, Any], Any],
                      data: Any, init_val: Any) -> Any:
    """``lax.while_loop(lambda c: cond_fun(data, c), lambda c: body_fun(data, c), init_val)``
    whose vmapped form packs the members that are still running (module docstring).

    ``data``: what the loop reads and does not change (the problem), an
    explicit argument so that the batching rule sees which of it is batched;
    ``cond_fun`` and ``body_fun`` must not close over batched values."""

    def single(data, c):
        return jax.lax.while_loop(lambda c: cond_fun(data, c), lambda c: body_fun(data, c), c)

    def packed(data, c):
        return _packed_batch(cond_fun, body_fun, data, c)

    one, batch = custom_vmap(single), custom_vmap(packed)

    def broadcast(axis_size, in_batched, args):
        return jax.tree_util.tree_map(
            lambda b, a: a if b else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a)), tuple(in_batched), args)

    def all_batched(c):
        return jax.tree_util.tree_map(lambda _: True, c)

    @one.def_vmap
    def _one_batched(axis_size, in_batched, data, c):
        data, c = broadcast(axis_size, in_batched, (data, c))
        return batch(data, c), all_batched(c)

    @batch.def_vmap
    def _batch_batched(axis_size, in_batched, data, c):
        # a batch of batches (nested vmap): one batch of all their members
        data, c = broadcast(axis_size, in_batched, (data, c))
        merge = lambda a: a.reshape((-1,) + a.shape[2:])  # noqa: E731
        out = batch(*jax.tree_util.tree_map(merge, (data, c)))
        split = lambda a: a.reshape((axis_size, -1) + a.shape[1:])  # noqa: E731
        return jax.tree_util.tree_map(split, out), all_batched(c)

    return one(data, init_val)


def _packed_batch(cond_fun, body_fun, data, c):
    """The loop of a batch (leading axis N on every leaf of ``data`` and ``c``)."""
    n = jax.tree_util.tree_leaves(c)[0].shape[0]
    running = jax.vmap(cond_fun)
    step = jax.vmap(body_fun)

    def advance(data, c):
        """One iteration of every running member; the others stay as they are."""
        on = running(data, c)
        new = step(data, c)
        return jax.tree_util.tree_map(
            lambda a, b: jnp.where(on.reshape(on.shape + (1,) * (a.ndim - 1)), a, b), new, c)

    def run_while(data, c, more_than):
        return jax.lax.while_loop(lambda c: jnp.sum(running(data, c)) > more_than, lambda c: advance(data, c), c)

    narrow = n // PACK
    if narrow < 1:
        return run_while(data, c, 0)
    c = run_while(data, c, narrow)
    # the running members first (a stable order), then finished ones to fill the width
    idx = jnp.argsort(~running(data, c), stable=True)[:narrow]
    take = lambda a: a[idx]  # noqa: E731
    sub = run_while(jax.tree_util.tree_map(take, data), jax.tree_util.tree_map(take, c), 0)
    return jax.tree_util.tree_map(lambda a, b: a.at[idx].set(b), c, sub)
