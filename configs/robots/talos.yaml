# PAL Robotics Talos, reduced model (no finger joints), from example-robot-data.
# Closest public model to the paper's TORO (1.75 m, 90.27 kg, torque-controlled).
name: talos
description: PAL Talos (talos_reduced.urdf), example-robot-data
source:
  package: example-robot-data          # or omit and give a path relative to this YAML
  file: talos_data/robots/talos_reduced.urdf
  srdf: talos_data/srdf/talos.srdf
  posture: half_sitting                 # SRDF group_state used as the nominal posture
root_body: base_link
feet:
  left:
    body: leg_left_6_link
    sole_center: [-0.00587, 0.0, -0.107]   # m, body frame: centre of the sole plane
    sole_half_size: [0.1104, 0.0672]       # m, half length (x) and half width (y)
    sole_thickness: 0.01                   # m, the contact box's height above the sole plane
  right:
    body: leg_right_6_link
    sole_center: [-0.00587, 0.0, -0.107]
    sole_half_size: [0.1104, 0.0672]
    sole_thickness: 0.01
legs:                                   # hip to ankle, six hinge joints each
  left: [leg_left_1_joint, leg_left_2_joint, leg_left_3_joint, leg_left_4_joint, leg_left_5_joint, leg_left_6_joint]
  right: [leg_right_1_joint, leg_right_2_joint, leg_right_3_joint, leg_right_4_joint, leg_right_5_joint, leg_right_6_joint]
# All other hinge joints are the free joints q_f (held at the nominal posture).
armature: 0.1                          # kg m^2, rotor inertia from the Talos SRDF
limits:
  # Velocity limits: the URDF's <limit velocity> (rad/s); here the fallback.
  velocity_default: 5.0
  # Talos publishes no acceleration limits. from_effort derives one per joint
  # from what it does publish: effort / M_jj at the nominal posture (the
  # URDF's effort limit over the inertia the joint moves, armature included;
  # legs 64 to 1265 rad/s^2). It bounds what the motor can do at all; the
  # torques by inverse dynamics against the effort limits decide the rest.
  # A number (rad/s^2) here or per joint below overrides it.
  acceleration_default: from_effort
  velocity: {}
  acceleration: {}
default_torque_limit: 100.0            # N m, where the URDF has no effort limit (Talos: every joint has one)
# Coulomb friction between the soles and the floor. PAL publishes none for
# Talos' rubber soles; 0.7 is dry rubber on a hard indoor floor (0.6 to 0.8 is
# the usual range). The planner checks |f_xy| <= mu f_z with it, and the MJCF's
# sole and floor geoms carry it, so MJX simulates the same contact.
friction: 0.7
