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
    r = bench_planner(talos, st, p, batch=4, workers=2, repeats=1, midpoints=False)  # the paper's IK samples
    assert r["workers"] == 2 and r["worker_compile_seconds"] > 0
    assert r["midpoints"] is False and r["samples_per_iteration"] == st.n_waypoints == 30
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


def _sleep_forever(flag):
    """A task that marks that it runs, then outlives any test."""
    import pathlib
    import time

    pathlib.Path(flag).write_text(str(os.getpid()))
    time.sleep(600)


def test_workers_end_with_a_killed_parent(tmp_path):
    """A parent killed by SIGKILL (no cleanup runs) leaves no worker running on."""
    import signal
    import subprocess
    import sys
    import textwrap
    import time

    script = tmp_path / "parent.py"
    flags = [tmp_path / f"running{i}" for i in range(2)]
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from jaxcam import workers
        from test_workers import _sleep_forever

        if __name__ == "__main__":
            with workers.worker_pool(2) as pool:
                futures = [pool.submit(_sleep_forever, f) for f in {[str(f) for f in flags]!r}]
                futures[0].result()
    """))
    parent = subprocess.Popen([sys.executable, str(script)])
    deadline = time.time() + 60
    while not all(f.exists() and f.read_text() for f in flags) and time.time() < deadline:
        time.sleep(0.1)
    pids = [int(f.read_text()) for f in flags]  # both tasks run, in two workers
    assert len(set(pids)) == 2
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 20
    alive = pids
    while alive and time.time() < deadline:
        time.sleep(0.2)
        alive = [p for p in pids if _running(p)]
    for p in alive:
        os.kill(p, signal.SIGKILL)
    assert not alive, f"workers {alive} outlived their parent"


def _running(pid):
    try:
        return open(f"/proc/{pid}/stat").read().split(") ")[1][0] != "Z"
    except OSError:
        return False
