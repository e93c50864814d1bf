# A run on Talos for the paper's running result (Sec. VII-C, Fig. 10). The
# paper gives no running numbers for TORO; these are chosen for Talos:
# - t_ss 0.25 s stance and t_flight 0.08 s flight: a slow run (a step every
#   0.33 s, 3 steps/s). With com_height 0.78 m the CoM passes mid-stance at
#   0.78 m above the stance foot and rises to about 0.85 m at take-off and
#   touch-down, below Talos' half-sitting CoM (0.877 m), beyond which the
#   legs run out of reach (../../shared/notes/modelling-facts.md). Longer
#   flights or stances lift it further: 0.3 s / 0.1 s reaches 0.91 m.
# - The stances push with up to 2.1 x the robot's weight (jaxcam.dcm.dcm_schedule).
# - step_length 0.3 m: 0.91 m/s, about twice the walking frontier's speed.
#   The run starts from standing and stops in the last step, which is half.
# - 20 eCMP waypoints per stance and 6 per flight.
structure:
  mode: run
  n_steps: 6
  n_ss: 20
  n_fl: 6
  n_settle: 10
  first_swing: right
params:
  step_length: [0.3, 0.3, 0.3, 0.3, 0.3, 0.15]
  step_width: 0.2
  lateral_offset: 0.0
  turn: 0.0
  step_height: 0.0
  t_ss: 0.25
  t_flight: 0.08
  t_settle: 0.8
  swing_height: 0.08
  com_height: 0.78
  heel_toe: 0.0
