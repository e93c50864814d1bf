# A 33 x 33 window of configs/sweeps/full.yaml at its resolution (5.5 mm, 8 ms),
# around the frontiers of fast short steps, refined at stride 8 with chunks of
# 16 (the main job's executable). bench_sweep.py measures continuation on it:
#   python experiments/benchmarks/bench_sweep.py --config experiments/benchmarks/configs/window.yaml \
#       --methods cam --sample 0 --refined --out /tmp/win_on
#   ... --no-continuation --out /tmp/win_off
gait: ../../../configs/gaits/sweep_walk.yaml
robot: talos
methods: [baseline, cam]
max_iter: 10
tol: 1.0e-4
chunk: 16
per_interval: 8
cop_margin: 0.0
limits:
  qd_scale: 1.0
  qdd_scale: 1.0
grid:
  step_length: {start: 0.20, stop: 0.376, num: 33}   # 5.5 mm apart, as full.yaml
  step_duration: {start: 0.5, stop: 0.756, num: 33}  # 8 ms apart
  ds_share: 0.22
refine:
  stride: 8
