# The paper's timing case (Sec. VII): one step, 30 eCMP waypoints, two
# iterations of Algorithm 1 (6.87 ms per plan on an i7-11700K). Our gaits
# start and end at rest in double support, so the 30 waypoints are the 25
# intervals of the 0.7 s single support plus one per settle phase
# (hold, shift in, shift out, hold); the 0.2 s double support of the
# paper's 0.9 s step is the shift out here.
structure:
  n_steps: 1
  n_ss: 25
  n_ds: 6
  n_settle: 1
  first_swing: right
params:
  step_length: 0.15
  step_width: 0.17
  lateral_offset: 0.0
  turn: 0.0
  step_height: 0.0
  t_ss: 0.7
  t_ds: 0.2
  t_settle: 0.2
  swing_height: 0.05
  com_height: 0.82
  heel_toe: 0.0
