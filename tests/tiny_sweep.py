"""The tiny sweep the sweep and MJX-validation tests share (2-step coarse gait, 4 points)."""

import yaml

# a small gait (2 steps, coarse waypoints) so that the sweep compiles and runs fast
GAIT = {
    "structure": {"n_steps": 2, "n_ss": 8, "n_ds": 2, "n_settle": 2, "first_swing": "right"},
    "params": {"step_length": 0.2, "step_width": 0.17, "t_ss": 0.7, "t_ds": 0.2, "t_settle": 0.5,
               "swing_height": 0.05, "com_height": 0.82, "last_step_scale": 0.0},
}
# gait 0 and gait 2 are the same gait, with a bad neighbour (an unreachable 1.2 m
# step) in chunk 0 and a good one in chunk 1
POINTS = [{"step_length": 0.15, "step_duration": 0.9}, {"step_length": 1.2, "step_duration": 0.9},
          {"step_length": 0.15, "step_duration": 0.9}, {"step_length": 0.25, "step_duration": 1.0}]


def write_sweep(tmp_path, name, **over):
    """Write the tiny gait and a sweep YAML over it (``over`` replaces sweep fields, None drops one);
    returns the YAML path."""
    g = tmp_path / "tiny_gait.yaml"
    g.write_text(yaml.safe_dump(GAIT))
    cfg = {"gait": str(g), "robot": "talos", "methods": ["baseline", "cam"], "max_iter": 6, "tol": 1e-4, "chunk": 2,
           "per_interval": 3, "cop_margin": 0.01, "points": POINTS} | over
    cfg = {k: v for k, v in cfg.items() if v is not None}
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p
