# A running map of Talos (issue 21): step length against flight time at
# paper_run.yaml's 0.3 s stances, the 3D-DCM baseline against the CAM-aware
# planner, each gait's run from standing, 4 full strides and a half step.
# The step period is t_ss + t_flight, so the speed is L / (t_ss + t_flight).
#   jaxcam sweep configs/sweeps/run.yaml --out results/sweep_run [--resume]
gait: ../gaits/paper_run.yaml   # relative to this file
robot: talos
methods: [baseline, cam]
max_iter: 30         # a run's fixed point converges ~0.6 per iteration (a walk's ~0.15): up to ~20
tol: 1.0e-4          # m, |Delta E_k+1 - Delta E_k|_inf (line 21)
chunk: 16
per_interval: 8      # dense samples per waypoint interval (~1.7 ms in flight, ~1.9 ms in stance)
cop_margin: 0.0
upper_body: momentum # the dense check's upper body holds the momentum: constant CAM in flight (jaxcam.upper_body)
grid:
  step_length: {start: 0.10, stop: 0.42, num: 17}   # m, 20 mm apart
  t_flight: {start: 0.02, stop: 0.10, num: 9}       # s, 10 ms apart
refine:
  stride: 4          # the coarse lattice: every 4th gait on each axis, 15 gaits
