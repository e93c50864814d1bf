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
