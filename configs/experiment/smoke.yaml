# @package _global_
# A shrunk run for tests and a quick look: few grasps, few epochs.
data:
  sequences_per_axis: 1
  extra_objects: 1        # the extra training objects' path, at its smallest
trainer:
  max_epochs: 3
  enable_progress_bar: false
evaluation:
  max_grasps: 1
  max_angle_deg: {X: 2.0, Y: 2.0, Z: 2.0}
physics:
  grasps_per_axis: 1
