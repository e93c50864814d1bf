# The full speed-feasibility map of Talos: 101 x 100 = 10,100 gaits x 2 methods,
# refined: each method plans every 8th gait on both axes, then only the cells
# whose verdict changes, down to the grid's spacing (the rest inferred).
#   jaxcam sweep configs/sweeps/full.yaml --out results/sweep_full [--resume]
# Interrupt it at will, --resume goes on. Without the refine block every gait is
# planned (about 20 minutes on two cores, both methods).
gait: ../gaits/sweep_walk.yaml
robot: talos
methods: [baseline, cam]
max_iter: 10
tol: 1.0e-4
chunk: 16         # gaits per compiled batch: the default map's executables; a batch runs its loops as long as its hardest member, so small chunks waste less
per_interval: 8
cop_margin: 0.0
limits:
  qd_scale: 1.0
  qdd_scale: 1.0
grid:
  step_length: {start: 0.05, stop: 0.60, num: 101}   # 5.5 mm apart
  step_duration: {start: 0.5, stop: 1.3, num: 100}   # 8 ms apart
  ds_share: 0.22
refine:
  stride: 8          # the coarse lattice: every 8th gait on each axis (44 mm, 65 ms)
  continuation: true # finer levels start from their nearest coarser gait's converged plan (the default)
