# A short straight walk: two steps of 0.2 m from rest (the gait of the planner's
# and the gradients' tests), small enough that its derivative programs compile
# in minutes: the example of `jaxcam optimize` in the README,
#   jaxcam optimize configs/gaits/short_walk.yaml --vary step_length,com_height --bounds step_length=0.2:0.6
# Waypoints: 12 per single support, 4 per double support, 6 per settle phase.
structure:
  n_steps: 2
  n_ss: 12
  n_ds: 4
  n_settle: 6
  first_swing: right
params:
  step_length: 0.2
  step_width: 0.17
  t_ss: 0.7
  t_ds: 0.2
  t_settle: 0.6
  swing_height: 0.05
  com_height: 0.82
