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
