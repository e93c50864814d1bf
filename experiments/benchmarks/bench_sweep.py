"""Benchmark: the full sweep (configs/sweeps/full.yaml), brute force on a sample and refined in full.

    python experiments/benchmarks/bench_sweep.py [--sample 128 [--sample-runs]] [--refined] [--columns 0.6,0.9,1.2]
                                                 [--methods baseline,cam] [--workers 0] [--out results/bench_sweep] [--resume]
                                                 [--no-continuation] [--compare OTHER_OUT]

* ``--sample N``: a random sample of the full grid's gaits (fixed seed), every
  gait planned (brute force) with the full config's settings and chunk size,
  both methods: steady-state gaits/s (compile apart), wall time, and the time
  the whole grid would take by brute force at that rate. 0 skips it.
  ``--sample-runs``: the sample drawn as whole chunks instead, runs of
  ``chunk`` consecutive grid gaits (as a brute-force sweep of the grid plans
  them: neighbours share a chunk), N // chunk of them at random.
* ``--refined``: the whole grid with its ``refine:`` block (the full-resolution
  frontier): wall time, gaits planned (``evaluated``) of ``grid_size``, the
  maximum feasible speed per method.
* ``--columns T,...``: brute force over every step length at these step
  durations (the grid's nearest), compared with the refined table: per method
  and column the longest feasible step, and the rows whose reason differs.

``--methods`` plans only these of the config's methods (each method's
refinement is its own, so one method's frontier is measured alone).
The refined run sets ``refine.continuation: true`` (a sweep's default);
``--no-continuation`` starts every refined gait cold: run it into
another ``--out`` to measure what continuation saves
(the report gives per method the Algorithm 1 iterations of the gaits planned,
those started from a neighbour apart); ``--compare OTHER_OUT`` then compares
the two refined runs level by level on the gaits both planned (iterations,
chunk seconds, reasons, margins where both converged), interrupted runs too.

Each part goes to its own folder under ``--out`` (``--resume`` goes on with an
interrupted one) and bench_sweep.json collects the numbers, with the peak
resident memory of this process and of its worker processes. Run it once
with an empty compilation cache (``JAXCAM_CACHE_DIR=/tmp/empty``) and once
warm to get both compile times. The anchor: the issue's 0.72 gaits/s for the
brute-force full grid (both methods, one process, before the refinement).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np
import yaml

from jaxcam.maps import _frontier
from jaxcam.sweep import load_sweep, read_table, run_sweep

ANCHOR = "issue 19: 0.72 gaits/s, brute force, both methods, one process (4 h for full.yaml)"


def _sub_sweep(full, out: Path, name: str, rows=None, refine: bool = False, continuation: bool = True) -> Path:
    """A sweep YAML beside the results: the full config on ``rows`` (a points list), or the full grid."""
    raw = dict(full.raw) | {"methods": list(full.methods)}
    if refine and "refine" in raw:
        raw["refine"] = dict(raw["refine"]) | {"continuation": continuation}
    raw["gait"] = str(Path(full.gait).resolve())
    if rows is not None:
        raw.pop("grid", None)
        raw.pop("refine", None)
        raw["points"] = list(rows)
    elif not refine:
        raw.pop("refine", None)
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def _peak_mb() -> dict:
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"peak_rss_mb_main": self_kb / 1024, "peak_rss_mb_worker": child_kb / 1024}


def _iterations(table: Path, methods) -> dict:
    """Per method: Algorithm 1 iterations (all rounds) of the planned gaits, in all and
    for those started from a neighbour (continuation) and those started cold."""
    rows = [r for r in read_table(table) if r["evaluation"] == "evaluated"]
    out = {}
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        warm = [r["iterations"] for r in mine if r.get("start_gait", -1) >= 0]
        cold = [r["iterations"] for r in mine if r.get("start_gait", -1) < 0]
        out[m] = {"total": int(sum(warm) + sum(cold)), "continued": len(warm), "continued_total": int(sum(warm)),
                  "continued_mean": float(np.mean(warm)) if warm else None,
                  "cold": len(cold), "cold_mean": float(np.mean(cold)) if cold else None}
    return out


def compare_refined(a: Path, b: Path) -> dict:
    """Per method and refinement level, the gaits planned in both refined runs
    ``a`` and ``b`` (their part files; either may be interrupted)."""
    from jaxcam.sweep import read_parts

    def load(out):
        return {(r["method"], r["gait_index"]): r for r in read_parts(out / "refined" / "parts", "part_r*.csv")}

    ra, rb = load(a), load(b)
    report = {}
    for key in sorted(set(ra) & set(rb), key=lambda k: (k[0], ra[k]["_level"], int(k[1]))):
        x, y = ra[key], rb[key]
        if x["_level"] != y["_level"]:
            continue
        e = report.setdefault(key[0], {}).setdefault(f"level_{x['_level']}", {
            "gaits": 0, "iterations": [0, 0], "chunk_seconds": [0.0, 0.0], "reasons_differ": [],
            "both_converged": 0, "max_abs_diff_cop_margin_min": 0.0, "max_abs_diff_qdot_ratio_max": 0.0})
        e["gaits"] += 1
        for k, r in enumerate((x, y)):
            e["iterations"][k] += int(r["iterations"])
            e["chunk_seconds"][k] += float(r["seconds_per_gait"])
        if x["reason"] != y["reason"]:
            e["reasons_differ"].append({"gait_index": int(key[1]), "step_length": float(x["step_length"]),
                                        "step_duration": float(x["step_duration"]),
                                        str(a): [x["reason"], int(x["iterations"])],
                                        str(b): [y["reason"], int(y["iterations"])]})
        if x["converged"] == y["converged"] == "true":
            e["both_converged"] += 1
            for c in ("cop_margin_min", "qdot_ratio_max"):
                d = abs(float(x[c]) - float(y[c]))
                e[f"max_abs_diff_{c}"] = max(e[f"max_abs_diff_{c}"], d)
    return report


def _run(path: Path, workers: int, resume: bool) -> dict:
    t0 = time.perf_counter()
    s = run_sweep(load_sweep(path), path.parent, resume=resume, progress=True, workers=workers)
    s["bench_wall_seconds"] = time.perf_counter() - t0
    return s


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/sweeps/full.yaml")
    ap.add_argument("--sample", type=int, default=128)
    ap.add_argument("--sample-runs", action="store_true", help="the sample as random runs of chunk consecutive gaits")
    ap.add_argument("--refined", action="store_true")
    ap.add_argument("--columns", default="", help="step durations (s) of brute-force columns, comma separated")
    ap.add_argument("--methods", default="", help="a subset of the config's methods, comma separated")
    ap.add_argument("--workers", type=int, default=0, help="worker processes (0: one per core)")
    ap.add_argument("--out", default="results/bench_sweep")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--no-continuation", action="store_true", help="refined gaits start cold")
    ap.add_argument("--compare", default="", help="another --out of a refined run: compare the two, level by level")
    args = ap.parse_args()
    full = load_sweep(args.config)
    if args.methods:
        import dataclasses

        full = dataclasses.replace(full, methods=tuple(m for m in args.methods.split(",") if m in full.methods))
    out = Path(args.out)
    report = {"config": args.config, "grid_size": len(full.rows), "methods": list(full.methods),
              "chunk": full.chunk, "anchor": ANCHOR}

    if args.sample:
        rng = np.random.default_rng(0)
        if args.sample_runs:
            starts = np.arange(0, len(full.rows) - full.chunk + 1, full.chunk)  # whole runs only
            runs = np.sort(rng.choice(starts, size=min(max(args.sample // full.chunk, 1), starts.size), replace=False))
            pick = np.concatenate([np.arange(a, a + full.chunk) for a in runs])
        else:
            pick = np.sort(rng.choice(len(full.rows), size=min(args.sample, len(full.rows)), replace=False))
        s = _run(_sub_sweep(full, out, "sample", [full.rows[i] for i in pick]), args.workers, args.resume)
        rate = s["gaits_per_second"]
        report["brute_force_sample"] = {
            "gaits": len(pick), "drawn_as": "runs of chunk consecutive gaits" if args.sample_runs else "gaits",
            "workers": s["workers"], "gaits_per_second": rate,
            "plans_per_second": s["plans_per_second"], "compile_seconds": s["compile_seconds"],
            "wall_seconds": s["bench_wall_seconds"],
            "full_grid_hours_at_this_rate": len(full.rows) / rate / 3600 if rate else None,
            "x_anchor": rate / 0.72 if rate else None, "reason_counts": s["reason_counts"],
        }

    if args.refined:
        s = _run(_sub_sweep(full, out, "refined", refine=True, continuation=not args.no_continuation),
                 args.workers, args.resume)
        report["refined"] = {
            "complete": s["complete"], "grid_size": s["grid_size"], "evaluated": s["evaluated"],
            "evaluated_per_method": s["evaluated_per_method"], "workers": s["workers"],
            "wall_seconds": s["bench_wall_seconds"], "compile_seconds": s["compile_seconds"],
            "gaits_per_second_planned": s["gaits_per_second"],
            "grid_gaits_per_second": len(full.rows) / s["bench_wall_seconds"],
            "max_feasible_speed": s["max_feasible_speed"], "reason_counts": s["reason_counts"],
            "continuation": not args.no_continuation,
            "iterations": _iterations(out / "refined" / "table.csv", full.methods),
        }

    if args.columns:
        T_all = np.array([r["t_ss"] + r["t_ds"] for r in full.rows])
        wanted = [float(t) for t in args.columns.split(",")]
        Ts = sorted({float(T_all[np.argmin(np.abs(T_all - t))]) for t in wanted})
        idx = [i for i, T in enumerate(T_all) if any(abs(T - t) < 1e-9 for t in Ts)]
        s = _run(_sub_sweep(full, out, "columns", [full.rows[i] for i in idx]), args.workers, args.resume)
        cols = read_table(out / "columns" / "table.csv")
        ref_path = out / "refined" / "table.csv"
        ref = read_table(ref_path) if ref_path.is_file() else []
        comp = {"step_durations": Ts, "gaits": len(idx), "wall_seconds": s["bench_wall_seconds"], "per_method": {}}
        for m in full.methods:
            mine = [r for r in cols if r["method"] == m]
            fx, fy = _frontier(mine)
            row = {"brute_longest_feasible_step": dict(zip(map(float, fy), map(float, fx)))}
            if ref:
                on = [r for r in ref if r["method"] == m and any(abs(r["step_duration"] - t) < 1e-9 for t in Ts)]
                rx, ry = _frontier(on)
                row["refined_longest_feasible_step"] = dict(zip(map(float, ry), map(float, rx)))
                key = lambda r: (round(r["step_length"], 9), round(r["step_duration"], 9))  # noqa: E731
                by = {key(r): r for r in on}
                diff = [r for r in mine if by.get(key(r), {}).get("reason") != r["reason"]]
                row["reason_differs"] = [{"step_length": r["step_length"], "step_duration": r["step_duration"],
                                          "brute": r["reason"], "refined": by.get(key(r), {}).get("reason"),
                                          "refined_evaluation": by.get(key(r), {}).get("evaluation")} for r in diff]
                row["frontier_identical"] = row["brute_longest_feasible_step"] == row["refined_longest_feasible_step"]
            comp["per_method"][m] = row
        report["columns"] = comp

    if args.compare:
        report["compare"] = {"a": str(out), "b": args.compare, "per_method": compare_refined(out, Path(args.compare))}

    report |= _peak_mb()
    print(json.dumps(report, indent=2, default=str))
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_sweep.json").write_text(json.dumps(report, indent=2, default=str))


if __name__ == "__main__":
    main()
