# full-range closed loop on the held-out object's initial grasps (anfis_torch/training/evaluation.py)
max_grasps: 5             # initial grasps per axis (the data set has 5)
max_angle_deg:            # largest rotation per axis (the paper's); each run stops earlier where its planner stops
  X: 35.0
  Y: 18.0
  Z: 60.0
senses: [1, -1]           # forward and backward runs from each grasp
stop_tol_deg: 1.0         # the learned planner's stop agrees with the analytical planner's within this angle
# where the learned planner stops (anfis_torch/training/stops.py): the IK-residual tolerance and the
# fingertip cap of its checks, chosen on the validation sequences of the training objects (never the
# held-out one) by how many of them stop within stop_tol_deg of the analytical stop; null: 1 mm and
# the analytical planner's 75 deg
stop_calibration:
  residual_tol_mm: [1.0, 1.5, 2.0, 3.0, 5.0]
  cap_deg: [75.0, 70.0, 65.0, 80.0]
