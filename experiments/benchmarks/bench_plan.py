"""Benchmark: plans/s of Algorithm 1 (CAM-aware, two iterations) on Talos.

    python experiments/benchmarks/bench_plan.py [--batches 1 1024] [--workers 0] [--chunk 32]
        [--out results/bench_plan.json]

Cases: the paper's timing case (configs/gaits/paper_timing_case.yaml: one
step, 30 waypoints; the paper reports 6.87 ms per plan, 146 plans/s, on one
i7-11700K core) and the 4-step flat walk, each at the given batch sizes;
the timing case also with the swing-QP limits at the waypoints only
(``midpoints=False``: IK and CMM at the 30 waypoints, the paper's count;
by default the planner adds the 25 single-support midpoints).
Compile time is apart, outputs are block_until_ready, the steady state is
the best of 3, the gait is jittered across the batch, and the stages of one
iteration (DCM, dynamics = IK + CMM, QP) are timed alone. Same harness as `jaxcam bench`:
plans/s with the batch split over one worker process per core (--workers 0),
and, the baseline of the same run, of this one process on the whole batch.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from jaxcam.bench import CHUNK, bench_planner
from jaxcam.gait import load_gait
from jaxcam.robot import load_robot


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 1024])
    ap.add_argument("--flat-batches", type=int, nargs="+", default=[1, 64])
    ap.add_argument("--workers", type=int, default=0, help="worker processes (0: one per core)")
    ap.add_argument("--chunk", type=int, default=CHUNK, help="plans vmapped together (sub-batches of a larger batch)")
    ap.add_argument("--out", default="results/bench_plan.json")
    args = ap.parse_args()
    robot = load_robot("talos")
    rows = []
    timing = "configs/gaits/paper_timing_case.yaml"
    for gait_file, batches, midpoints in ((timing, args.batches, True), (timing, args.batches, False),
                                          ("configs/gaits/paper_flat_walk.yaml", args.flat_batches, True)):
        st, p, _ = load_gait(gait_file)
        for b in batches:
            r = bench_planner(robot, st, p, batch=b, method="cam", max_iter=2, workers=args.workers,
                              chunk=args.chunk, midpoints=midpoints)
            r["gait"] = gait_file
            rows.append(r)
            print(json.dumps(r))
    print("\n| gait | IK samples | batch | workers | plans/s | one process | ms/plan | compile s | DCM "
          "| dynamics (IK + CMM) | IK | CMM | QP (ms/plan/iteration) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        s = r["stage_ms_per_plan_per_iteration"]
        print(f"| {Path(r['gait']).stem} | {r['samples_per_iteration']} | {r['batch']} | {r['workers']} | "
              f"{r['plans_per_second']:.1f} | "
              f"{r['plans_per_second_one_process']:.1f} | {r['ms_per_plan']:.2f} | "
              f"{r['compile_seconds']:.1f} | {s['dcm']:.3f} | {s['dynamics']:.2f} | {s['ik']:.2f} | {s['cmm']:.2f} | "
              f"{s.get('qp', 0):.2f} |")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
