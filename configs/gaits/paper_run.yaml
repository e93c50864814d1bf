# A run on Talos for the paper's running result (Sec. VII-C, Fig. 10). The
# paper gives no running numbers for TORO; these are chosen for Talos:
# - t_ss 0.3 s stance and t_flight 0.06 s flight: a slow run (a step every
#   0.36 s). With com_height 0.78 m the CoM passes mid-stance at 0.78 m
#   above the stance foot and rises at take-off and touch-down, below
#   Talos' half-sitting CoM (0.877 m), beyond which the legs run out of
#   reach (../../shared/notes/modelling-facts.md).
# - The stances push with about twice the robot's weight (jaxcam.dcm.dcm_schedule).
# - step_length 0.25 m: 0.69 m/s. Each swing crosses a stance and the
#   flights on either side (0.42 s), and moves the foot 2 L: at 0.3 m steps
#   in 0.25 s stances the Section III swing's knee needs 1.3 x its 7 rad/s
#   limit, which no swing QP met (configs/sweeps/run.yaml maps where it can).
# - The run starts from standing and ends with a half step.
# - 20 eCMP waypoints per stance and 6 per flight.
structure:
  mode: run
  n_steps: 6
  n_ss: 20
  n_fl: 6
  n_settle: 10
  first_swing: right
params:
  step_length: 0.25
  last_step_scale: 0.5
  step_width: 0.2
  lateral_offset: 0.0
  turn: 0.0
  step_height: 0.0
  t_ss: 0.3
  t_flight: 0.06
  t_settle: 0.8
  swing_height: 0.06
  com_height: 0.78
  heel_toe: 0.0
