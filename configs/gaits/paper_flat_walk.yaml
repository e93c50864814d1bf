# The paper's flat-footed straight walk (Sec. VII-A, Fig. 6): stride 0.3 m is
# two steps, so a 0.15 m step every t_ss + t_ds = 0.9 s (0.167 m/s).
# eCMP waypoints about every 35 ms in single support (0.7 s / 20).
structure:
  n_steps: 4
  n_ss: 20          # waypoint intervals per single support (35 ms)
  n_ds: 6           # per double support (33 ms)
  n_settle: 20      # per settle phase (50 ms)
  first_swing: right
params:
  step_length: 0.15   # m
  step_width: 0.17    # m, Talos hip width
  lateral_offset: 0.0
  turn: 0.0           # rad per step
  step_height: 0.0    # m per step
  t_ss: 0.7           # s
  t_ds: 0.2           # s
  t_settle: 1.0       # s, each settle phase
  swing_height: 0.05  # m
  com_height: 0.82    # m, Delta z (Talos reaches 0.46 m steps at 0.82 m, not at 0.877 m)
  heel_toe: 0.0       # m, flat feet
