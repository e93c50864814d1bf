"""The ``jaxcam`` command line. It parses arguments and prints; no physics here."""

from __future__ import annotations

import argparse
import json
import sys


def _cmd_robots(args) -> int:
    from jaxcam.robot import builtin_robot_names, load_robot

    rows = []
    for name in builtin_robot_names():
        r = load_robot(name)
        feet = {f.side: {"body": f.body, "sole_size_m": [2 * f.half_size[0], 2 * f.half_size[1]]} for f in r.feet}
        rows.append(
            {
                "name": r.name,
                "mass_kg": round(r.mass, 6),
                "nq": r.nq,
                "nv": r.nv,
                "n_free_joints": len(r.free_joints),
                "feet": feet,
                "legs": {"left": list(r.leg_joints[0]), "right": list(r.leg_joints[1])},
                "source": r.source,
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        print(f"{row['name']}: {row['mass_kg']:.3f} kg, nq {row['nq']}, nv {row['nv']}, {row['n_free_joints']} free joints")
        for side, f in row["feet"].items():
            sx, sy = f["sole_size_m"]
            print(f"  {side} sole ({f['body']}): {sx:.4f} x {sy:.4f} m")
        for side, joints in row["legs"].items():
            print(f"  {side} leg: {', '.join(joints)}")
        print(f"  model: {row['source']}")
    return 0


def parse_sets(items: list[str]) -> dict:
    """--set key=value pairs; values parsed as YAML (numbers, lists)."""
    import yaml

    out = {}
    for it in items or []:
        if "=" not in it:
            raise SystemExit(f"--set {it!r}: expected key=value")
        k, v = it.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def _cmd_dcm(args) -> int:
    """Plan the 3D-DCM baseline (iteration 0) of a gait; write waypoints, 1 kHz CoM and a plot."""
    from pathlib import Path

    import jax.numpy as jnp
    import numpy as np

    from jaxcam import dcm as D
    from jaxcam.gait import load_gait, support_of_segments

    try:
        st, params, _ = load_gait(args.gait, parse_sets(args.set))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    plan = D.plan_dcm_jit(params, st)
    t = D.dense_times(params, st, 1000.0)
    dense = D.evaluate(plan, jnp.asarray(t))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seg = np.asarray(D.segment_index(plan.t, jnp.asarray(t)))
    np.savez(
        out / "dcm_plan.npz",
        waypoint_t=np.asarray(plan.t), cop_waypoints=np.asarray(plan.P), ecmp_waypoints=np.asarray(plan.E),
        dcm_waypoints=np.asarray(plan.Xi), com_waypoints=np.asarray(plan.X), feet=np.asarray(plan.feet),
        t=t, com_ref=np.asarray(dense.x), com_vel=np.asarray(dense.xd), com_acc=np.asarray(dense.xdd),
        dcm_ref=np.asarray(dense.xi), vrp_ref=np.asarray(dense.v), support=support_of_segments(st)[seg],
    )
    from jaxcam.plots import plot_dcm_plan

    paths = plot_dcm_plan(plan, dense, t, out)
    speed = float(params.step_length.mean() / (params.t_ss + params.t_ds))
    print(f"{st.n_steps} steps, {st.n_waypoints} waypoints, {t[-1]:.2f} s, {speed:.3f} m/s; wrote {out / 'dcm_plan.npz'}, {paths[0]}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jaxcam", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("robots", help="list the built-in robots")
    r.add_argument("--json", action="store_true", help="print one JSON array")
    r.set_defaults(func=_cmd_robots)
    d = sub.add_parser("dcm", help="plan the 3D-DCM baseline of a gait and plot it")
    d.add_argument("gait", help="gait YAML, e.g. configs/gaits/paper_flat_walk.yaml")
    d.add_argument("--out", default="results/dcm", help="output folder")
    d.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a gait field")
    d.set_defaults(func=_cmd_dcm)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
