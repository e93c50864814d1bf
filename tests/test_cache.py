"""The persistent compilation cache (jaxcam.cache): where it lives, that it can be
switched off, and that a second process loads what the first compiled."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from jaxcam import cache

# a fresh process: compile the centroidal momentum matrix of Talos (vmapped) and
# report its XLA compile time and result (the cache is configured by import jaxcam)
_CHILD = r"""
import json, time
import numpy as np
import jax, jax.numpy as jnp
import jaxcam
from jaxcam import centroidal
from jaxcam.cache import load_or_compile
# first, before anything is lowered in this process: a stored executable with a LAPACK
# call (a second process loads it; its kernels must be registered without lowering)
A, b = 2.0 * jnp.eye(3) + 0.1, jnp.arange(3.0)
solve, _, loaded = load_or_compile(jax.jit(jnp.linalg.solve), (A, b), "test_cache child solve")
x = np.asarray(solve(A, b))
robot = jaxcam.load_robot("talos")
q = np.tile(robot.q_nominal, (4, 1)) + 0.01 * np.arange(4)[:, None]
f = jax.jit(jax.vmap(lambda x: centroidal.centroidal_momentum_matrix(robot.kin, x)))
lowered = f.lower(jnp.asarray(q))  # tracing and lowering are not cached: time the compile alone
t0 = time.perf_counter()
exe = lowered.compile()
dt = time.perf_counter() - t0
out = np.asarray(exe(jnp.asarray(q)))
print(json.dumps({"compile_seconds": dt, "dir": str(jaxcam.CACHE_DIR), "out": out.ravel().tolist(),
                  "solve_loaded": loaded, "solve": x.tolist()}))
"""


def _child(env_dir: str) -> dict:
    env = dict(os.environ, JAXCAM_CACHE_DIR=env_dir)
    r = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_cache_dir_default_env_and_off(monkeypatch, tmp_path):
    monkeypatch.delenv("JAXCAM_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "jaxcam" / "xla"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache.cache_dir() == Path.home() / ".cache" / "jaxcam" / "xla"
    monkeypatch.setenv("JAXCAM_CACHE_DIR", str(tmp_path / "c"))
    assert cache.cache_dir() == tmp_path / "c"
    for off in ("off", "OFF", "0", "none"):
        monkeypatch.setenv("JAXCAM_CACHE_DIR", off)
        assert cache.cache_dir() is None


def test_unwritable_cache_dir_is_a_clear_error(monkeypatch, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("JAXCAM_CACHE_DIR", str(blocker / "xla"))
    with pytest.raises(OSError, match="JAXCAM_CACHE_DIR"):
        cache.configure()  # raises before it changes JAX's settings


def test_second_process_hits_the_cache_bit_identically(tmp_path):
    first = _child(str(tmp_path / "xla"))
    assert first["dir"] == str(tmp_path / "xla")
    assert any((tmp_path / "xla").iterdir()), "the first process wrote nothing to the cache"
    second = _child(str(tmp_path / "xla"))
    assert first["compile_seconds"] > cache.MIN_COMPILE_SECONDS  # else it was not cached at all
    assert second["compile_seconds"] < 0.25 * first["compile_seconds"], (first["compile_seconds"],
                                                                         second["compile_seconds"])
    assert second["out"] == first["out"]  # the same executable: bit-identical
    assert (first["solve_loaded"], second["solve_loaded"]) == (False, True) and second["solve"] == first["solve"]
    off = _child("off")
    assert off["dir"] == "None" and off["out"] == first["out"]


def test_stored_executable_loads_without_tracing(tmp_path, monkeypatch):
    """cache.load_or_compile: the second call loads the serialized executable (no
    tracing, bit-identical results); another key or shape compiles; a torn file recompiles."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    monkeypatch.setattr(cache, "_active", tmp_path)
    traced = []

    def make():  # a new function object each time: nothing cached in this process
        def f(x):
            traced.append(1)
            return {"y": jnp.cumsum(jnp.sin(x) ** 2) @ jnp.outer(x, x)}
        return jax.jit(f)

    x = jnp.linspace(0.0, 1.0, 7)
    exe1, _, loaded1 = cache.load_or_compile(make(), (x,), "law")
    exe2, _, loaded2 = cache.load_or_compile(make(), (x,), "law")
    assert (loaded1, loaded2, len(traced)) == (False, True, 1)
    np.testing.assert_array_equal(exe2(x)["y"], exe1(x)["y"])
    assert not cache.load_or_compile(make(), (x,), "other")[2]
    assert not cache.load_or_compile(make(), (jnp.linspace(0.0, 1.0, 8),), "law")[2]
    for f in (tmp_path / "executables").glob("*.pkl"):
        f.write_bytes(b"torn")
    exe3, _, loaded3 = cache.load_or_compile(make(), (x,), "law")
    assert not loaded3 and np.array_equal(exe3(x)["y"], exe1(x)["y"])
    monkeypatch.setattr(cache, "_active", None)  # cache off: always compiled
    assert not cache.load_or_compile(make(), (x,), "law")[2]


# a fresh process: store one executable under the key argv[1] with load_or_compile,
# after another compile has made JAX decide that its persistent cache is in use
_STORE_CHILD = r"""
import json, sys
import numpy as np
import jax, jax.numpy as jnp
import jaxcam
from jaxcam import cache
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)  # every program is a cache entry
def f(x):  # several fusions, each a kernel of its own in the XLA:CPU executable
    y = jnp.concatenate([jnp.sin(x), jnp.cos(x) ** 2, x[::-1]])
    for _ in range(5):
        y = jnp.concatenate([jnp.tanh(y[: x.size]) * 2.0, y[::-1] @ jnp.outer(y, y)[:, : 2 * x.size]])
    return jnp.cumsum(y)
x = jnp.linspace(0.0, 1.0, 7)
jax.jit(lambda a: 2.0 * a + 1.0)(x).block_until_ready()
exe, _, loaded = cache.load_or_compile(jax.jit(f), (x,), sys.argv[1])
before = set(cache._active.glob("jit_*"))
jax.jit(lambda a: jnp.exp(a) - 3.0)(x).block_until_ready()  # after it, the XLA cache is used again
print(json.dumps({"loaded": loaded, "out": np.asarray(exe(x)).tolist(),
                  "xla_written_after": len(set(cache._active.glob("jit_*")) - before)}))
"""


def test_stored_executable_is_never_one_loaded_from_the_xla_cache(tmp_path):
    """A program stored under a second key (the same XLA program, another
    load_or_compile key) is compiled afresh, not taken from JAX's cache: an
    executable loaded from there serializes without some of its kernels, and the
    third process's run failed with "NOT_FOUND: Function ... not found" (the
    CI failure of test_cli_plan_writes_npz_json_and_figures)."""
    env = dict(os.environ, JAXCAM_CACHE_DIR=str(tmp_path / "xla"))

    def child(key):
        r = subprocess.run([sys.executable, "-c", _STORE_CHILD, key], env=env, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]
        return json.loads(r.stdout.strip().splitlines()[-1])

    first, second, third = child("k1"), child("k2"), child("k2")
    assert (first["loaded"], second["loaded"], third["loaded"]) == (False, False, True)
    assert third["out"] == second["out"] == first["out"]
    assert first["xla_written_after"] == 1  # the bypass ends with the compile it was for
