# @package _global_
# A shrunk run for tests and a quick look: few grasps, few epochs.
data:
  sequences_per_axis: 1
trainer:
  max_epochs: 3
  enable_progress_bar: false
evaluation:
  cycles: 1
  max_grasps: 1
  amplitude_deg: {X: 1.0, Y: 1.0, Z: 1.0}
physics:
  grasps_per_axis: 1
  max_angle_deg: [2.0, 2.0, 2.0]
