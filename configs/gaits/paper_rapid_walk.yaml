# The paper's rapid walk (Sec. VII-B): stride 0.92 m is two steps, so a
# 0.46 m step every 0.9 s (0.51 m/s). 30 eCMP waypoints per step (double
# plus single support): 8 in double support, 22 in single support.
structure:
  n_steps: 4
  n_ss: 22
  n_ds: 8
  n_settle: 20
  first_swing: right
params:
  # 0.46 m steps; the last one, which stops the walk, is half: with a full
  # 0.46 m stopping step the CoM (decelerating to rest) is too far behind the
  # landing foot for Talos' legs at 0.82 m and the IK is unreachable there
  # (measured: t = 5.27 s, residual 2 cm).
  step_length: [0.46, 0.46, 0.46, 0.23]
  step_width: 0.17
  lateral_offset: 0.0
  turn: 0.0
  step_height: 0.0
  t_ss: 0.7
  t_ds: 0.2
  t_settle: 1.0
  swing_height: 0.08
  com_height: 0.82
  heel_toe: 0.0
