"""Worker processes, one pinned per core (jaxcam.workers), and the benchmark that uses them."""

import os

import pytest

from jaxcam import workers


def _affinity(_):
    return sorted(os.sched_getaffinity(0))


def test_each_worker_is_pinned_to_its_own_core():
    cores = workers.available_cores()
    n = min(2, len(cores))
    with workers.worker_pool(n) as pool:
        # enough tasks that every worker takes some; each reports the cores it may run on
        seen = set(tuple(a) for a in pool.map(_affinity, range(8 * n)))
    assert all(len(a) == 1 for a in seen)
    assert {a[0] for a in seen} <= set(cores)


def test_worker_counts_are_checked():
    assert workers.resolve_workers(0) == len(workers.available_cores())
    assert workers.resolve_workers(None) == len(workers.available_cores())
    assert workers.resolve_workers(3) == 3
    with pytest.raises(ValueError, match="workers = -2"):
        workers.resolve_workers(-2)


@pytest.mark.slow
def test_bench_splits_the_batch_over_workers(talos):
    from jaxcam.bench import bench_planner
    from jaxcam.gait import load_gait

    st, p, _ = load_gait("configs/gaits/paper_timing_case.yaml")
    r = bench_planner(talos, st, p, batch=4, workers=2, repeats=1)
    assert r["workers"] == 2 and r["worker_compile_seconds"] > 0
    assert r["plans_per_second"] > 0 and r["plans_per_second_one_process"] > 0
    assert r["worker_speedup"] == pytest.approx(r["plans_per_second"] / r["plans_per_second_one_process"])


@pytest.mark.slow
def test_bench_sub_batches_plan_as_one_vmap(talos):
    """lax.map over sub-batches (with a remainder) gives the whole vmap's plans
    (to rounding: XLA vectorises a batch of 2 and of 5 differently, ~1e-16 m)."""
    import jax
    import numpy as np

    from jaxcam import planner
    from jaxcam.bench import _plans_fn, jittered_batch
    from jaxcam.gait import load_gait

    st, p, _ = load_gait("configs/gaits/paper_timing_case.yaml")
    model = planner.planner_model(talos)
    pb = jittered_batch(p, st, 5)
    whole = jax.jit(_plans_fn(model, st, "ecmp", 1, chunk=5))(pb)
    parts = jax.jit(_plans_fn(model, st, "ecmp", 1, chunk=2))(pb)  # 2 + 2, then a remainder of 1
    for a, b in zip(whole, parts):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-13)
    with pytest.raises(ValueError, match="chunk = 0"):
        from jaxcam.bench import bench_planner

        bench_planner(talos, st, p, batch=2, chunk=0)
