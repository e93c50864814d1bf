"""The persistent XLA compilation cache, shared by every jaxcam entry point.

Compiling the planner is most of a short run's time (the README main job,
``jaxcam plan``, the tests). JAX can keep compiled executables on disk,
keyed by the program, the backend and its flags, and load them instead of
compiling again; that works on CPU. ``import jaxcam`` switches it on, so the
CLI, the spawned sweep workers and the tests all share one cache:

- default folder: ``$XDG_CACHE_HOME/jaxcam/xla`` (``~/.cache/jaxcam/xla``);
- ``JAXCAM_CACHE_DIR=/some/folder`` moves it;
- ``JAXCAM_CACHE_DIR=off`` switches it off (every run compiles afresh).

Only programs that took at least :data:`MIN_COMPILE_SECONDS` to compile are
written (the many tiny eager-mode programs would cost more to store than to
compile). A hit gives the same executable, so the results are bit-identical.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from pathlib import Path

ENV = "JAXCAM_CACHE_DIR"
OFF = ("off", "0", "none", "false")
MIN_COMPILE_SECONDS = 0.5
_active: Path | None = None  # the folder configure() set up (None: no persistent cache)


def cache_dir() -> Path | None:
    """Where the cache lives (None when ``JAXCAM_CACHE_DIR`` switches it off)."""
    env = os.environ.get(ENV, "").strip()
    if env.lower() in OFF:
        return None
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or str(Path.home() / ".cache")
    return Path(base) / "jaxcam" / "xla"


def configure() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` (or switch it
    off); returns the folder in use. Called once by ``import jaxcam``."""
    import jax

    global _active
    path = cache_dir()
    if path is None:
        jax.config.update("jax_enable_compilation_cache", False)
        _active = None
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"{ENV}: cannot create the compilation cache folder {path} ({e}); "
                      f"set {ENV} to a writable folder or to 'off'") from e
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    _active = path
    return path


@contextlib.contextmanager
def compile_lock(name: str):
    """Hold an exclusive lock, shared by all processes on this machine, named
    ``name`` (a program's identity), while compiling that program.

    Sweep workers that need the same executable then compile it once: the
    first holds the lock and writes the cache, the next waits for it and its
    compile is a cache hit. Without a persistent cache this does nothing
    (each process compiles for itself)."""
    if _active is None:
        yield
        return
    import fcntl

    folder = _active / "locks"
    folder.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256(name.encode()).hexdigest()[:24]
    with open(folder / f"{digest}.lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


# --- whole executables, tracing skipped ------------------------------------------

_SOURCE_DIGEST: str | None = None


def source_digest() -> str:
    """A digest of jaxcam's own source and the versions of what it compiles with:
    an executable stored under it was built from this very code."""
    global _SOURCE_DIGEST
    if _SOURCE_DIGEST is None:
        import importlib.metadata as md

        import jax

        h = hashlib.sha256()
        root = Path(__file__).resolve().parent
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
        for pkg in ("jax", "jaxlib", "mujoco", "example-robot-data", "numpy"):
            try:
                h.update(f"{pkg}={md.version(pkg)}".encode())
            except md.PackageNotFoundError:
                pass
        h.update(str(jax.config.jax_enable_x64).encode())
        _SOURCE_DIGEST = h.hexdigest()
    return _SOURCE_DIGEST


def tree_digest(tree) -> str:
    """A digest of a pytree's structure and of every leaf's dtype, shape and bytes
    (what a jitted function closes over: a PlannerModel, sample times)."""
    import jax
    import numpy as np

    leaves, treedef = jax.tree_util.tree_flatten(tree)
    h = hashlib.sha256(repr(treedef).encode())
    for leaf in leaves:
        a = np.asarray(leaf)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _init_custom_calls() -> None:
    """Register jaxlib's LAPACK kernels, as lowering a linear solve does: a
    process that loads an executable without lowering anything would
    otherwise call into unregistered kernels (a segfault, measured)."""
    try:
        from jax._src.lib import lapack

        lapack._lapack.initialize()
    except (ImportError, AttributeError):  # another jaxlib layout: lower a solve instead
        import jax
        import jax.numpy as jnp

        jax.jit(jnp.linalg.solve).lower(jnp.eye(2), jnp.ones(2))


@contextlib.contextmanager
def _xla_cache_bypassed():
    """Compile afresh: neither read nor write JAX's persistent cache.

    An executable that was itself loaded from that cache serializes without
    the compiled code of some of its kernels, and the stored copy then fails
    when it runs ("NOT_FOUND: Function reverse_concatenate_fusion not found",
    tests/test_cache.py reproduces it). Turning ``jax_enable_compilation_cache``
    off is not enough: JAX decides once per process whether the cache is in
    use (``compilation_cache.is_cache_used``) and keeps reading it, so the
    decision is reset on the way in and again on the way out."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    enabled = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    cc.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", enabled)
        cc.reset_cache()


def load_or_compile(fn, args: tuple, key: str):
    """``fn.lower(*args).compile()``, kept on disk as a whole executable.

    The XLA cache above skips XLA's compile but not JAX's tracing and
    lowering of the planner, which are most of a warm start. Here the
    compiled executable itself is serialized
    (``jax.experimental.serialize_executable``) under a digest of ``key``
    (what the traced function closes over: robot, gait structure, method,
    static sizes), the argument shapes and :func:`source_digest`, and a
    repeat run loads it without tracing. A changed source file changes the
    digest, so after an edit these programs compile in full once. Returns
    (executable, seconds spent compiling or loading, whether it was loaded)."""
    import pickle
    import time

    import jax
    from jax.experimental import serialize_executable as se

    t0 = time.perf_counter()
    if _active is None:
        return fn.lower(*args).compile(), time.perf_counter() - t0, False
    import numpy as np

    shapes = jax.tree_util.tree_map(lambda a: (np.shape(a), str(jax.numpy.asarray(a).dtype), type(a).__name__), args)
    digest = hashlib.sha256(f"{key}|{shapes}|{source_digest()}".encode()).hexdigest()[:32]
    path = _active / "executables" / f"{digest}.pkl"

    def load():
        try:
            _init_custom_calls()
            payload, in_tree, out_tree = pickle.loads(path.read_bytes())
            return se.deserialize_and_load(payload, in_tree, out_tree)
        except Exception:  # a torn or foreign file: compile instead
            return None

    if path.is_file() and (exe := load()) is not None:
        return exe, time.perf_counter() - t0, True
    with compile_lock(digest):
        if path.is_file() and (exe := load()) is not None:  # another process wrote it meanwhile
            return exe, time.perf_counter() - t0, True
        with _xla_cache_bypassed():
            exe = fn.lower(*args).compile()
        try:
            blob = pickle.dumps(se.serialize(exe))
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".tmp{os.getpid()}")
            tmp.write_bytes(blob)
            os.replace(tmp, path)
        except Exception:  # not serializable here: the executable still runs
            pass
    return exe, time.perf_counter() - t0, False
