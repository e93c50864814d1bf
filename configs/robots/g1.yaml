# Unitree G1, 29 DoF, from example-robot-data.
name: g1
description: Unitree G1 29-DoF (g1_29dof_rev_1_0.urdf), example-robot-data
source:
  package: example-robot-data
  file: g1_description/urdf/g1_29dof_rev_1_0.urdf
root_body: pelvis
feet:
  # G1 has no sole frame: sole plane 0.035 m below the ankle-roll link,
  # x in [-0.05, 0.12], y in +-0.0275 (from its collision spheres).
  left:
    body: left_ankle_roll_link
    sole_center: [0.035, 0.0, -0.035]
    sole_half_size: [0.085, 0.0275]
    sole_thickness: 0.01
  right:
    body: right_ankle_roll_link
    sole_center: [0.035, 0.0, -0.035]
    sole_half_size: [0.085, 0.0275]
    sole_thickness: 0.01
legs:
  left: [left_hip_pitch_joint, left_hip_roll_joint, left_hip_yaw_joint, left_knee_joint, left_ankle_pitch_joint, left_ankle_roll_joint]
  right: [right_hip_pitch_joint, right_hip_roll_joint, right_hip_yaw_joint, right_knee_joint, right_ankle_pitch_joint, right_ankle_roll_joint]
# A slightly crouched standing posture (the URDF's zero is straight-legged).
nominal_posture:
  left_hip_pitch_joint: -0.3
  left_knee_joint: 0.6
  left_ankle_pitch_joint: -0.3
  right_hip_pitch_joint: -0.3
  right_knee_joint: 0.6
  right_ankle_pitch_joint: -0.3
  left_shoulder_roll_joint: 0.2
  right_shoulder_roll_joint: -0.2
armature: 0.01
limits:
  velocity_default: 10.0
  # G1 publishes no acceleration limits: effort / M_jj at the nominal posture
  # (configs/robots/talos.yaml explains the derivation)
  acceleration_default: from_effort
  velocity: {}
  acceleration: {}
default_torque_limit: 50.0
# Coulomb friction soles-floor: no published value; dry rubber on a hard floor
# (0.6 to 0.8), as configs/robots/talos.yaml
friction: 0.7
