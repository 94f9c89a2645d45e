# The default hdlr scenario. Every key is optional: what is left out keeps the default of
# hdlr/scenario/ (the dataclasses), and a key that does not exist there is an error.
random_seed: 0
crane:
  initial_joint_angles_deg: [0.0, 30.0, -65.0, 0.0, 35.0, 0.0]
  flexible: true
joint_control:
  gain: [25.0, 50.0, 45.0, 15.0, 15.0, 12.0]
  time_constant_s: [0.0, 0.05, 0.05, 0.0, 0.0, 0.0]
resolved_rate:
  position_gain: 2.0
  orientation_gain: 2.0
move:
  translation_B: [0.3, 0.0, -0.2]
  rotation_about_tool_z_deg: 10.0
calibration:
  path:
    # The paper gives no durations; 2 s + 4 s keeps the peak speed under 0.1 m/s and measured
    # as accurate as 10 s + 20 s with a third of the rendered frames (docs/calibration.md).
    segment_durations: [2.0, 4.0]
