"""The slot scheduler of jaxcam.stream on a fixed point small enough to loop by hand.

The map is x <- a x (a in (0, 1), one gait per a): it converges in a number
of iterations that depends on a and the start, so the gaits of a stream leave
their slots at different steps. The validation asks for another round (from
the converged state, with the bound factor 0.4) where a > 0.45 and the factor
is still above 0.5. The planner's own programs in the stream are tested with
the sweep (tests/test_sweep.py: equal gaits beside different neighbours give
the same numbers; the refined sweep equals brute force).
"""

import numpy as np
import pytest

from jaxcam import stream

TOL = 1e-3
MAX_ITER = 12
A = [0.2, 0.5, 0.9, 0.3, 0.7, 0.05, 0.95]  # 0.9 and 0.95 reach max_iter from 1.0


def _step(slots):
    a, x = slots.p[:, 0], slots.x[0][:, 0]
    on = slots.live & ~slots.done & (slots.it < MAX_ITER)
    x_new = np.where(on, a * x, x)
    done = np.where(on, np.abs(x_new - x) <= TOL, slots.done)
    return slots._replace(x=(x_new[:, None],), aux=(np.where(on, x_new, slots.aux[0][:, 0])[:, None],),
                          it=np.where(on, slots.it + 1, slots.it), done=done)


def _finish(p, scale, x, aux, it, done):
    a, s = p[:, 0], scale[:, 0]
    need = (a > 0.45) & (s > 0.5)
    out = {"x": x[0][:, 0], "iterations": it, "converged": done, "scale": s}
    return out, need, scale * np.where(need, 0.4, 1.0)[:, None], x, a


def _by_hand(a, rounds):
    """(final x, iterations over all rounds, rounds taken, converged) of one gait, looped."""
    x, s, total, r = 1.0, 1.0, 0, 0
    while True:
        it, done = 0, False
        while not done and it < MAX_ITER:
            x_new = a * x
            done = abs(x_new - x) <= TOL
            x, it = x_new, it + 1
        total += it
        if a > 0.45 and s > 0.5 and r < rounds:
            s, r = s * 0.4, r + 1
            continue
        return x, total, r, done


def _slots(n):
    z = lambda *shape: np.zeros((n,) + shape)  # noqa: E731
    return stream.Slots(z(1), z(1), (z(1),), (z(1),), np.zeros(n, np.int32), np.zeros(n, bool), np.zeros(n, bool))


def _run(order, n_slots, rounds, step=_step):
    got = {}

    def done(g, row, extra):
        assert g.key not in got, "a gait finished twice"
        got[g.key] = (row, extra, g)

    gaits = [stream.Gait(k, np.array([A[k]]), (np.array([1.0]),), np.array([1.0])) for k in order]
    stats = stream.run(gaits, _slots(n_slots), step, _finish, MAX_ITER, rounds, done)
    return got, stats


@pytest.mark.parametrize("n_slots", [1, 2, 3, 7, 10])
@pytest.mark.parametrize("rounds", [0, 2])
def test_each_gait_ends_as_it_would_alone_whatever_its_slots(n_slots, rounds):
    got, stats = _run(range(len(A)), n_slots, rounds)
    assert sorted(got) == list(range(len(A)))
    for k, (row, extra, g) in got.items():
        x, total, r, done = _by_hand(A[k], rounds)
        assert row["x"] == x and row["iterations"] == total and g.round == r and row["converged"] == done, k
        assert extra == A[k]  # the caller's per-gait output travels with its gait
    # every call's time is shared out among the gaits it served
    assert sum(g.seconds for _, _, g in got.values()) == pytest.approx(stats["step_seconds"] + stats["finish_seconds"])
    # a slot holds a gait for exactly its iterations: steps were not wasted on empty slots
    assert stats["slot_steps"] == sum(_by_hand(a, rounds)[1] for a in A)
    assert stats["steps"] >= -(-stats["slot_steps"] // n_slots)


def test_the_order_of_the_queue_changes_nothing():
    a, _ = _run(range(len(A)), 3, 2)
    b, _ = _run(reversed(range(len(A))), 3, 2)
    assert {k: (r["x"], r["iterations"]) for k, (r, _, _) in a.items()} == \
           {k: (r["x"], r["iterations"]) for k, (r, _, _) in b.items()}


def test_a_method_without_iterations_is_validation_alone():
    got, stats = _run(range(len(A)), 3, 0, step=None)
    assert stats["steps"] == 0 and stats["finishes"] == -(-len(A) // 3)
    for k, (row, _, _) in got.items():
        assert row["x"] == 1.0 and row["iterations"] == 0 and not row["converged"]
