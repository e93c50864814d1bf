"""Benchmark: gaits/s of the full sweep (configs/sweeps/full.yaml) on this machine.

    python experiments/benchmarks/bench_sweep.py [--sample 128] [--out results/bench_sweep]

Runs a random sample of the full grid's gaits (fixed seed) with the full
config's settings and chunk size, both methods, and prints the steady-state
gaits/s (compile apart), the wall time, and the wall time the whole grid
would take at that rate. The anchor: the paper's 6.87 ms per plan.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml

from jaxcam.sweep import load_sweep, run_sweep


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/sweeps/full.yaml")
    ap.add_argument("--sample", type=int, default=128)
    ap.add_argument("--out", default="results/bench_sweep")
    args = ap.parse_args()
    full = load_sweep(args.config)
    rng = np.random.default_rng(0)
    pick = np.sort(rng.choice(len(full.rows), size=min(args.sample, len(full.rows)), replace=False))
    raw = dict(full.raw)
    raw.pop("grid", None)
    raw["gait"] = str(Path(full.gait).resolve())
    raw["points"] = [full.rows[i] for i in pick]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "sample.yaml"
    cfg_path.write_text(yaml.safe_dump(raw, sort_keys=False))
    s = run_sweep(load_sweep(cfg_path), out, progress=True)
    rate = s["gaits_per_second"]
    row = {
        "sample_gaits": len(pick), "methods": list(full.methods), "chunk": full.chunk,
        "gaits_per_second": rate, "plans_per_second": s["plans_per_second"],
        "ms_per_plan": 1e3 / s["plans_per_second"], "compile_seconds": s["compile_seconds"],
        "wall_seconds": s["wall_seconds"], "full_grid_gaits": len(full.rows),
        "full_grid_hours_at_this_rate": len(full.rows) / rate / 3600 + s["compile_seconds"] / 3600,
        "reason_counts": s["reason_counts"], "anchor": s["anchor"],
    }
    print(json.dumps(row, indent=2))
    (out / "bench_sweep.json").write_text(json.dumps(row, indent=2))


if __name__ == "__main__":
    main()
