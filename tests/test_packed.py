"""packed_while_loop: lax.while_loop for one problem; vmapped (any nesting), the
same results as the plain vmapped loop, with the finished members' work saved."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcam.solvers import packed
from jaxcam.solvers.packed import packed_while_loop

# Newton's iteration for sqrt(a) from x0 = a + 1, to a relative step of tol, at
# most cap steps: the step counts differ by member (a from 1e-6 to 1e8), and a
# member with a = -4 never converges (the real Newton map of x^2 = -4 is
# chaotic): it runs to the cap, as an infeasible QP does


def _cond(d, c):
    a, tol, cap = d
    x, step, k = c
    return (jnp.abs(step) > tol * jnp.abs(x)) & (k < cap)


def _body(d, c):
    a, _, _ = d
    x, _, k = c
    new = 0.5 * (x + a / x)
    return new, new - x, k + 1


def _start(a):
    return a + 1.0, jnp.asarray(jnp.inf, a.dtype), jnp.zeros((), jnp.int32)


def _packed(a, tol, cap):
    return packed_while_loop(_cond, _body, (a, tol, cap), _start(a))


def _plain(a, tol, cap):
    d = (a, tol, cap)
    return jax.lax.while_loop(lambda c: _cond(d, c), lambda c: _body(d, c), _start(a))


def _batch(n, seed=0):
    a = jnp.asarray(10.0 ** np.random.default_rng(seed).uniform(-6, 8, n))
    return a.at[3].set(-4.0)  # never converges: runs to the cap


def _equal(x, y):
    for u, v in zip(jax.tree_util.tree_leaves(x), jax.tree_util.tree_leaves(y)):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


def test_one_problem_is_the_while_loop():
    for a in (2.0, 1e-6, 1e8, -4.0):
        a = jnp.asarray(a)
        _equal(jax.jit(_packed)(a, 1e-15, 200), jax.jit(_plain)(a, 1e-15, 200))


@pytest.mark.parametrize("n", [5, 64])  # 5: narrower than PACK, no packing; 64: packed at 8
def test_vmap_equals_the_plain_vmapped_loop_and_the_looped_problems(n):
    a = _batch(n)
    got = jax.jit(jax.vmap(_packed, in_axes=(0, None, None)))(a, 1e-15, 200)
    _equal(got, jax.jit(jax.vmap(_plain, in_axes=(0, None, None)))(a, 1e-15, 200))
    one = jax.jit(_packed)
    for i in range(n):
        r = one(a[i], 1e-15, 200)
        np.testing.assert_allclose(got[0][i], r[0], rtol=1e-15, equal_nan=True)
        assert int(got[2][i]) == int(r[2])
    counts = np.asarray(got[2])
    assert counts[3] == 200 and np.median(counts) < 40  # one member runs to the cap, most stop early


def test_nested_vmap_with_batched_and_unbatched_data():
    """A chunk of gaits x their swing phases: vmap over vmap, the tolerance
    batched on the outer axis only, the cap not at all."""
    a = _batch(48).reshape(6, 8)
    tol = jnp.asarray([1e-15, 1e-12, 1e-9, 1e-6, 1e-3, 1e-15])
    inner = jax.vmap(_packed, in_axes=(0, None, None))
    got = jax.jit(jax.vmap(inner, in_axes=(0, 0, None)))(a, tol, 200)
    ref = jax.jit(jax.vmap(jax.vmap(_plain, in_axes=(0, None, None)), in_axes=(0, 0, None)))(a, tol, 200)
    _equal(got, ref)
    # inside a loop of its own (Algorithm 1's iterations), under jit
    def looped(a, tol):
        return jax.lax.fori_loop(0, 2, lambda i, s: s + inner(a + i, tol, 200)[0], jnp.zeros_like(a))
    _equal(jax.jit(jax.vmap(looped))(a, tol), jax.jit(jax.vmap(
        lambda a, t: jax.lax.fori_loop(0, 2, lambda i, s: s + jax.vmap(_plain, in_axes=(0, None, None))(
            a + i, t, 200)[0], jnp.zeros_like(a))))(a, tol))


def test_the_packed_loop_runs_fewer_full_width_iterations():
    """What packing buys: with one member at the cap, the full-width loop stops
    once at most N / PACK members run, and the rest runs at width N / PACK.
    Counted by the body's calls at each width (a host callback per call)."""
    evaluated = []

    def body(d, c):
        jax.debug.callback(lambda x: evaluated.append(np.size(x)), c[0])  # members evaluated
        return _body(d, c)

    n = 64
    a = _batch(n)
    f = jax.jit(jax.vmap(lambda a: packed_while_loop(_cond, body, (a, 1e-15, 200), _start(a))))
    counts = np.asarray(jax.block_until_ready(f(a))[2])
    narrow = n // packed.PACK
    k_full = int(np.sort(counts)[::-1][narrow])  # iterations until at most `narrow` members run
    assert sum(evaluated) == n * k_full + narrow * (int(counts.max()) - k_full)
    assert sum(evaluated) < 0.5 * n * int(counts.max())  # the plain vmapped loop: n x the longest count


def test_new_numbers_do_not_recompile():
    f = jax.jit(jax.vmap(_packed, in_axes=(0, None, None)))
    f(_batch(16), 1e-15, 200)
    n0 = f._cache_size()
    f(_batch(16, seed=1), 1e-9, 50)
    assert f._cache_size() == n0
