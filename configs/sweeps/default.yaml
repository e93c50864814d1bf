# The README's main job: the speed-feasibility map of Talos, 3D-DCM baseline
# against the CAM-aware planner (Algorithm 1), at full.yaml's resolution
# (5.5 mm x 7.8 ms) over 0.10 to 0.45 m steps in 0.6 to 1.1 s: 65 x 65 =
# 4,225 gaits x 2 methods, refined (each method plans every 8th gait on both
# axes, then only the cells whose verdict changes; the rest inferred).
#   jaxcam sweep configs/sweeps/default.yaml --out results/sweep_default [--resume]
gait: ../gaits/sweep_walk.yaml   # relative to this file
robot: talos
methods: [baseline, cam]
max_iter: 10         # Algorithm 1 iterations at most (the frontier's fixed points need up to 9)
tol: 1.0e-4          # m, |Delta E_k+1 - Delta E_k|_inf (line 21)
chunk: 16            # gaits per compiled batch (bounded memory, one compile)
per_interval: 8      # dense validation samples per waypoint interval (~5 ms)
cop_margin: 0.0      # m, the multi-body CoP must stay this far inside the stance sole (0: the sole's edge, the limit itself)
limits:
  qd_scale: 1.0      # x the robot's joint velocity limits
  qdd_scale: 1.0     # x its joint acceleration limits (Talos publishes none: effort / M_jj, configs/robots/talos.yaml)
grid:                # a product grid over gait-YAML keys (plus step_duration, ds_share)
  step_length: {start: 0.10, stop: 0.45, num: 65}    # m
  step_duration: {start: 0.6, stop: 1.1, num: 65}    # s, t_ss + t_ds
  ds_share: 0.22                                      # t_ds / step_duration (0.2 / 0.9 as the paper)
refine:
  stride: 8          # the coarse lattice: every 8th gait on each axis (44 mm, 62 ms), 81 gaits
