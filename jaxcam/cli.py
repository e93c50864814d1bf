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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jaxcam", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("robots", help="list the built-in robots")
    r.add_argument("--json", action="store_true", help="print one JSON array")
    r.set_defaults(func=_cmd_robots)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
