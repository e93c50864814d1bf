# The running map of run.yaml with Talos' motor torque limits times 1.3, a
# what-if: no run on the map meets Talos' own torque limits (the least,
# CAM-aware, needs 1.16 x: each stance pushes with about twice the weight at
# a 0.78 m CoM), so the frontiers of the other limits show only here.
#   jaxcam sweep configs/sweeps/run_tau_scale.yaml --out results/sweep_run_tau_scale [--resume]
gait: ../gaits/paper_run.yaml   # relative to this file
robot: talos
methods: [baseline, cam]
max_iter: 30
tol: 1.0e-4
chunk: 16
per_interval: 8
cop_margin: 0.0
upper_body: momentum
limits:
  tau_scale: 1.3     # the motors' torque limits x 1.3 (joint velocity, acceleration and friction as Talos')
grid:
  step_length: {start: 0.10, stop: 0.42, num: 17}
  t_flight: {start: 0.02, stop: 0.10, num: 9}
refine:
  stride: 4
