"""Benchmark: our ADMM on a fixed batch of swing-size QPs, against BoxOSQP and OSQP.

    python experiments/benchmarks/bench_qp.py [--count 1024] [--eps 1e-3 1e-5]
        [--box-count 32] [--osqp-count 128] [--out results/bench_qp.json]

The batch: ``random_qp.swing_size_batch`` (seed 0): 54 variables, 1,200 dense
rows, half of the problems badly conditioned (P over 6 decades, row norms
over 4) with 80 active rows at the optimum (more than n: degenerate), the
other half well conditioned with 40. Every problem has a planted optimum
x*, so accuracy is measured for every problem (|x - x*|_inf), not read off a
convergence flag.

Rows (same process, float64, compile time apart, outputs block_until_ready):
  * ours: ``ADMM().run`` under ``lax.map`` in chunks (2) on one host device,
    and the batch split over two host devices (pmap) with the same chunks;
  * jaxopt BoxOSQP (benchmark-only dependency), dense matvecs, ``lax.map``
    one problem at a time, on the first --box-count problems;
  * OSQP 1.x (C, PyPI) looped from Python, setup + solve per problem, on the
    first --osqp-count problems;
  * Clarabel (exact interior point) on 16 problems, for scale.
Anchors run on subsets (they are 10-100x slower); their per-problem times
are the comparison. A vmapped batch runs until its slowest member: the
``chunk_efficiency`` column is mean iterations / mean of the chunk maxima.
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxcam  # noqa: E402,F401  (float64)
from jaxcam.solvers import ADMM, QP, ADMMSettings, Status  # noqa: E402
from jaxcam.solvers.random_qp import swing_size_batch  # noqa: E402

CHUNK = 2


def _err(x, x_star):
    return np.max(np.abs(np.asarray(x) - x_star), axis=1)


def _summary(name, eps, seconds_per_problem, compile_s, err, solved, extra=None):
    row = {
        "solver": name,
        "eps": eps,
        "ms_per_problem": 1e3 * seconds_per_problem,
        "compile_s": compile_s,
        "share_solved": float(np.mean(solved)),
        "err_median": float(np.median(err)),
        "err_p95": float(np.quantile(err, 0.95)),
        "err_max": float(np.max(err)),
        "problems": int(len(err)),
    }
    row.update(extra or {})
    return row


def bench_ours(qps, x_star, eps, devices, rho=ADMMSettings().rho, adaptive=False):
    s = ADMMSettings(eps_abs=eps, eps_rel=eps, max_iter=20000, rho=rho)
    solver = ADMM(adaptive_rho=adaptive)

    def chunked(q):
        return jax.lax.map(lambda p: solver.run(p, s), q, batch_size=CHUNK)

    if devices == 1:
        f = jax.jit(chunked)
        args = qps
    else:
        f = jax.pmap(chunked)
        args = jax.tree_util.tree_map(lambda a: a.reshape((devices, -1) + a.shape[1:]), qps)
    t0 = time.perf_counter()
    sol = jax.block_until_ready(f(args))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    sol = jax.block_until_ready(f(args))
    steady = time.perf_counter() - t0
    sol = jax.tree_util.tree_map(lambda a: np.asarray(a).reshape((-1,) + a.shape[2 if devices > 1 else 1 :]), sol)
    it = sol.iterations.astype(float)
    chunk_max = it.reshape(-1, CHUNK).max(axis=1)
    n = len(x_star)
    label = f"ours (rho {rho:g}{' adaptive' if adaptive else ''}, chunks of {CHUNK}, {devices} device(s))"
    return _summary(
        label,
        eps, steady / n, max(first - steady, 0.0), _err(sol.x, x_star), sol.status == Status.SOLVED,
        {"iterations_mean": float(it.mean()), "iterations_max": int(it.max()),
         "chunk_efficiency": float(it.mean() / chunk_max.mean())},
    )


def bench_boxosqp(qps, x_star, eps, count):
    from jaxopt import BoxOSQP

    solver = BoxOSQP(tol=eps, maxiter=20000, jit=True)

    def one(p):
        r = solver.run(params_obj=(p.P, p.q), params_eq=p.A, params_ineq=(p.l, p.u))
        return r.params.primal[0], r.state.status

    sub = jax.tree_util.tree_map(lambda a: a[:count], qps)
    f = jax.jit(lambda q: jax.lax.map(one, q))
    t0 = time.perf_counter()
    jax.block_until_ready(f(sub))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    x, status = jax.block_until_ready(f(sub))
    steady = time.perf_counter() - t0
    return _summary("jaxopt BoxOSQP (lax.map, 1 device)", eps, steady / count, max(first - steady, 0.0),
                    _err(x, x_star[:count]), np.asarray(status) == 1)


def bench_osqp(qps, x_star, eps, count):
    import osqp
    from scipy import sparse

    P, q, A, l, u = (np.asarray(a) for a in qps)
    xs, ok = [], []
    t0 = time.perf_counter()
    for i in range(count):
        m = osqp.OSQP()
        m.setup(sparse.csc_matrix(np.triu(P[i])), q[i], sparse.csc_matrix(A[i]), l[i], u[i],
                eps_abs=eps, eps_rel=eps, verbose=False, polishing=False, max_iter=20000)
        r = m.solve()
        xs.append(np.asarray(r.x) if r.x is not None else np.full(P.shape[1], np.nan))
        ok.append(r.info.status_val == 1)
    dt = time.perf_counter() - t0
    return _summary("OSQP C (looped, setup + solve)", eps, dt / count, 0.0, _err(np.stack(xs), x_star[:count]),
                    np.asarray(ok))


def bench_clarabel(qps, x_star, count=16):
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
    from oracles.qp import clarabel_solve

    P, q, A, l, u = (np.asarray(a) for a in qps)
    xs, ok = [], []
    t0 = time.perf_counter()
    for i in range(count):
        x, _, st = clarabel_solve(P[i], q[i], A[i], l[i], u[i])
        xs.append(x)
        ok.append(st in ("Solved", "AlmostSolved"))
    dt = time.perf_counter() - t0
    return _summary("Clarabel (exact reference)", 1e-14, dt / count, 0.0, _err(np.stack(xs), x_star[:count]),
                    np.asarray(ok))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=1024)
    ap.add_argument("--eps", type=float, nargs="+", default=[1e-3, 1e-5])
    ap.add_argument("--box-count", type=int, default=32)
    ap.add_argument("--osqp-count", type=int, default=128)
    ap.add_argument("--rho", type=float, nargs="+", default=[ADMMSettings().rho])
    ap.add_argument("--adaptive", action="store_true", help="also run OSQP's adaptive rho")
    ap.add_argument("--out", default="results/bench_qp.json")
    args = ap.parse_args()

    qps, x_star, _ = swing_size_batch(np.random.default_rng(0), args.count, m=1200)
    # interleave bad and good problems so that every chunk and subset holds both
    order = np.argsort(np.r_[np.arange(args.count // 2) * 2, np.arange(args.count - args.count // 2) * 2 + 1])
    qps = QP(*(np.asarray(a)[order] for a in qps))
    x_star = x_star[order]
    jq = QP(*map(jnp.asarray, qps))
    print(f"{args.count} QPs: n = 54, m = 1200, half badly conditioned; host devices: {jax.device_count()}")

    rows = []
    for eps in args.eps:
        for dev in (1, 2) if jax.device_count() >= 2 else (1,):
            for rho in args.rho:
                for adaptive in (False, True) if args.adaptive else (False,):
                    rows.append(bench_ours(jq, x_star, eps, dev, rho, adaptive))
                    print(json.dumps(rows[-1]))
        rows.append(bench_osqp(qps, x_star, eps, args.osqp_count))
        print(json.dumps(rows[-1]))
        if args.box_count > 0:
            rows.append(bench_boxosqp(jq, x_star, eps, args.box_count))
            print(json.dumps(rows[-1]))
    rows.append(bench_clarabel(qps, x_star))
    print(json.dumps(rows[-1]))

    ratios = {}
    for eps in args.eps:
        ours = min((r for r in rows if r["eps"] == eps and r["solver"].startswith("ours")),
                   key=lambda r: r["ms_per_problem"])
        for r in rows:
            if r["eps"] == eps and not r["solver"].startswith("ours"):
                ratios[f"{r['solver']} / ours @ {eps:g}"] = r["ms_per_problem"] / ours["ms_per_problem"]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("\n| solver | eps | ms/problem | compile s | solved | err median | err p95 | err max |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['solver']} | {r['eps']:g} | {r['ms_per_problem']:.2f} | {r['compile_s']:.1f} | "
              f"{100 * r['share_solved']:.0f} % of {r['problems']} | {r['err_median']:.1e} | {r['err_p95']:.1e} | "
              f"{r['err_max']:.1e} |")
    print("\nspeed ratios (anchor time / ours, best of ours):")
    for k, v in ratios.items():
        print(f"  {k}: {v:.1f}x")
    print(f"peak RSS {peak:.0f} MB")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "ratios": ratios, "peak_rss_mb": peak}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
