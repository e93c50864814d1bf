"""One worker process per CPU core, for batch work that XLA:CPU does not spread itself.

Measured on this project's two-core machine (jaxlib 0.10.2, the paper's
timing case, batch 256): one process on both cores planned 121 plans/s;
two processes, each pinned to one core, 105 + 107 at the same time. XLA:CPU
runs the planner's many small batched operations almost entirely on one
thread, and the in-process ways to use a second core (pmap, sharded jit,
two Python threads on one executable) deadlock in its batched LAPACK calls
(``jaxcam/__init__.py``). Separate processes share nothing and cannot.

Workers are spawned, never forked (JAX's runtime is not fork-safe), and each
pins itself to one core (``os.sched_setaffinity``) before JAX starts, so its
XLA thread pool stays on that core. Work is handed out as picklable
top-level functions; a worker keeps its module state (compiled executables)
from one task to the next. A worker ends with its parent (Linux
PR_SET_PDEATHSIG), so a killed bench or sweep leaves none computing on.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os


def available_cores() -> list[int]:
    """The CPU cores this process may run on."""
    return sorted(os.sched_getaffinity(0))


def resolve_workers(workers: int | None) -> int:
    """``workers`` as a count: None or 0 -> one per available core; else as given (>= 1)."""
    n_cores = len(available_cores())
    if workers is None or workers == 0:
        return n_cores
    if workers < 0:
        raise ValueError(f"workers = {workers}: allowed 0 (one per core, {n_cores} here) or a count >= 1")
    return int(workers)


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent() -> None:
    """Ask Linux to send this process SIGTERM when its parent dies: a killed
    bench or sweep (SIGKILL, or SIGTERM to the parent alone) then leaves no
    worker computing on. Elsewhere a no-op."""
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _pin(cores: "mp.Queue") -> None:
    """Worker initializer: take one core and stay on it; end with the parent."""
    _die_with_parent()
    os.sched_setaffinity(0, {cores.get()})


def worker_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes, worker i pinned to the i-th
    available core (round robin when there are more workers than cores).
    Use as a context manager; submit top-level functions."""
    ctx = mp.get_context("spawn")
    cores = available_cores()
    queue = ctx.Queue()
    for i in range(workers):
        queue.put(cores[i % len(cores)])
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_pin, initargs=(queue,))
