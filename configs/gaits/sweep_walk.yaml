# The gait of the speed-feasibility sweeps (configs/sweeps/*.yaml): a straight
# walk from rest, steps of one length L every t_ss + t_ds: step 1 starts from
# the feet side by side, steps 2 and 3 are full strides (the swing foot moves
# 2 L) at the speed L / (t_ss + t_ds), step 4 closes the feet
# (last_step_scale 0: Talos cannot stand in a 0.4 m stagger at this CoM
# height). A sweep overrides step_length, t_ss and t_ds (and
# whatever else its grid names); any table row is planned again with
#   jaxcam plan configs/gaits/sweep_walk.yaml --set step_length=... --set t_ss=... --set t_ds=...
# Waypoints: 16 per single support (44 ms at t_ss 0.7 s, the paper's flat
# walk has 35 ms), 4 per double support, 4 per settle phase.
structure:
  n_steps: 4
  n_ss: 16
  n_ds: 4
  n_settle: 4
  first_swing: right
params:
  step_length: 0.3
  step_width: 0.17
  lateral_offset: 0.0
  turn: 0.0
  step_height: 0.0
  t_ss: 0.7
  t_ds: 0.2
  t_settle: 0.6
  swing_height: 0.05
  com_height: 0.82
  heel_toe: 0.0
  last_step_scale: 0.0
