# closed-loop evaluation on the held-out object's initial grasps
cycles: 5                 # forward/backward cycles per axis
max_grasps: 5             # initial grasps per axis
amplitude_deg:            # rotation of each forward half-cycle
  X: 10.0
  Y: 5.0
  Z: 15.0
