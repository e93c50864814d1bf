"""Benchmark: gaits/s for the full 3D-DCM plan (waypoints + 1 kHz dense CoM).

    python experiments/benchmarks/bench_dcm.py [--gait configs/gaits/paper_flat_walk.yaml] [--batches 1 1024]

Per gait: footsteps, CoP and eCMP waypoints, C_Xi / C_X of eq. (11), the
waypoints of (11)-(12) and the CoM, its rates and the DCM at 1 kHz over the
whole walk. The gaits of a batch differ (step length, t_ss jittered) so that
nothing is shared. Anchor: the same plan built by a NumPy per-segment
recursion (the textbook loop) in the same process. Compile time apart;
outputs block_until_ready; best of --repeats.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxcam  # noqa: F401  (float64)
from jaxcam import dcm as D
from jaxcam.gait import load_gait


def numpy_anchor(plan, tq):
    """Per-segment closed form in NumPy loops: the baseline to beat."""
    t, V, b = np.asarray(plan.t), np.asarray(plan.V), float(plan.b)
    xi = np.zeros_like(V)
    xi[-1] = V[-1]
    for i in range(len(t) - 2, -1, -1):
        T = t[i + 1] - t[i]
        s = (V[i + 1] - V[i]) / T
        xi[i] = V[i] + b * s + np.exp(-T / b) * (xi[i + 1] - V[i + 1] - b * s)
    x = np.zeros_like(V)
    x[0] = xi[0]
    for i in range(len(t) - 1):
        T = t[i + 1] - t[i]
        s = (V[i + 1] - V[i]) / T
        a = xi[i + 1] - V[i + 1] - b * s
        x[i + 1] = V[i + 1] + a / 2 + (x[i] - V[i] - a / 2 * np.exp(-T / b)) * np.exp(-T / b)
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    T, tau = (t[i + 1] - t[i])[:, None], (tq - t[i])[:, None]
    s = (V[i + 1] - V[i]) / T
    a = xi[i + 1] - V[i + 1] - b * s
    beta = x[i] - V[i] - 0.5 * a * np.exp(-T / b)
    return V[i] + s * tau + 0.5 * a * np.exp((tau - T) / b) + beta * np.exp(-tau / b)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gait", default="configs/gaits/paper_flat_walk.yaml")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 1024])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    st, p0, _ = load_gait(args.gait)
    tq = jnp.asarray(D.dense_times(p0, st) * 0.98)  # a fixed 1 kHz grid inside every jittered walk

    def one(p):
        plan = D.plan_dcm(p, st)
        return plan, D.evaluate(plan, tq)

    f = jax.jit(jax.vmap(one))
    plan0 = D.plan_dcm_jit(p0, st)
    t = time.perf_counter()
    for _ in range(20):
        numpy_anchor(plan0, np.asarray(tq))
    np_s = (time.perf_counter() - t) / 20
    rows = []
    rng = np.random.default_rng(0)
    for B in args.batches:
        batch = jax.tree.map(lambda a: jnp.broadcast_to(a, (B,) + a.shape), p0)
        batch = dataclasses.replace(
            batch,
            step_length=batch.step_length * jnp.asarray(rng.uniform(0.9, 1.1, (B, 1))),
            t_ss=batch.t_ss * jnp.asarray(rng.uniform(0.98, 1.0, B)),
        )
        t = time.perf_counter()
        jax.block_until_ready(f(batch))
        compile_s = time.perf_counter() - t
        best = np.inf
        for _ in range(max(args.repeats, 50 // B)):
            t = time.perf_counter()
            jax.block_until_ready(f(batch))
            best = min(best, time.perf_counter() - t)
        rows.append({"batch": B, "compile_s": round(compile_s, 2), "gaits_per_s": round(B / best, 1),
                     "ms_per_gait": round(best / B * 1e3, 4), "numpy_loop_ms_per_gait": round(np_s * 1e3, 3),
                     "speedup_vs_numpy_loop": round(np_s / (best / B), 1)})
    out = {"gait": args.gait, "n_waypoints": st.n_waypoints, "n_dense": int(tq.shape[0]), "rows": rows,
           "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"{args.gait}: {st.n_waypoints} waypoints, {out['n_dense']} dense samples at 1 kHz")
    for r in rows:
        print(f"batch {r['batch']:5d}: compile {r['compile_s']:.2f} s, {r['gaits_per_s']:.1f} gaits/s "
              f"({r['ms_per_gait']:.3f} ms/gait; NumPy loop {r['numpy_loop_ms_per_gait']:.2f} ms, x{r['speedup_vs_numpy_loop']})")
    print(f"peak RSS {out['peak_rss_mb']} MB")


if __name__ == "__main__":
    main()
