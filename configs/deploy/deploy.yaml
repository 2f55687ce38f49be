# Deploy the exported planner on the Allegro hand over CAN (deploy/run.py).
# This file lives in configs/deploy/, apart from the training config groups in
# configs/ (data/, model/, evaluation/, ...), so that no training group can
# capture a deploy override such as `planner=PATH` (the planner file).
#   python -m deploy.run planner=PATH axis=x angle=30 cycles=5 bus=sim
#   python -m deploy.run planner=PATH bus=socketcan channel=can0
#   python -m deploy.run planner=PATH bus=pcan
#   python -m deploy.run planner=PATH bus=sim sim.fault=silent sim.fault_after_s=0.5
#   python -m deploy.run planner=PATH bus=mujoco sim.object=box axis=z angle=20   # MuJoCo hand holding an object
# Angles in degrees where the key says _deg or for axis/angle/step, else radians.

planner: ???            # the exported planner.pt (TorchScript), loaded alone
axis: x                 # x | y | z (palm frame)
sense: 1                # +1 or -1: direction of the first half of a cycle
angle: 30.0             # desired rotation, degrees; a cycle turns +angle and back
step: 0.5               # planner step, degrees (the planner's own step)
cycles: 5               # number of out-and-back cycles

bus: sim                # a preset below: sim | mujoco | socketcan | pcan | virtual | udp_multicast
channel: null           # overrides the preset's channel (e.g. can0, PCAN_USBBUS1)
bitrate: 1000000        # Allegro V4: 1 Mbit/s (socketcan: set with ip link, not here)
device_id: 0            # the two low id bits of the hand (driver default 0)
buses:
  sim: {interface: virtual, channel: allegro-sim}          # simulated hand in this process
  mujoco: {interface: virtual, channel: allegro-mujoco}    # MuJoCo hand holding sim.object, in this process
  socketcan: {interface: socketcan, channel: can0}
  pcan: {interface: pcan, channel: PCAN_USBBUS1}
  virtual: {interface: virtual, channel: allegro}
  udp_multicast: {interface: udp_multicast, channel: 239.74.163.2}  # hand: python -m deploy.sim_hand

urdf: null              # null: the project's urdf/allegro_hand_right/allegro_hand_right.urdf

control:
  period_ms: 3                # position stream period asked of the hand (driver: 3 ms)
  kp: null                    # null: driver gains_pd.yaml, 4000 counts/rad for all joints
  kd: null                    # null: 150/200/150/150 per finger, thumb 300/200/200/150
  gravity_compensation: true
  gravity: [0.0, 0.0, -9.81]  # m/s^2 in the palm frame (palm upright, fingers up)
  reach_tol_rad: 0.003        # planner advances when every planner joint is this close
  max_cycles_per_step: 20     # ... or after this many cycles
  settle_cycles: null         # hold the start pose this many cycles first; null: 10, on bus=mujoco 100 (the object settles under its weight)
  squeeze_mm: null            # grasp force: PD targets this far toward the fingertip centroid; null: 0, on bus=mujoco 2
  planner_feedback: predicted # predicted: P_k+1 fed back; measured: FK of the joints each step
  lookahead: true             # compute the next step after the torque frames went out
  ring_pose_deg: null         # null: hold the ring where it starts; else 4 angles
  startup_timeout_s: 1.0     # hand information and serial number asked every 0.1 s until then
  max_run_s: null             # stop (as operator) after this many seconds
  rt_priority: null           # e.g. 50: SCHED_FIFO for the loop thread (Linux, needs the right)
  gc_off: true                # no Python garbage collection during the run (a full one stalls 100+ ms)

safety:
  target_margin_rad: 0.005        # targets kept this far inside the URDF limits
  max_target_step_rad: 0.01       # commanded target change per 3 ms cycle
  limit_tolerance_rad: 0.05       # planner target beyond the limits by more: stop (limit)
  measured_limit_margin_rad: 0.12 # measured joint beyond the limits by more: stop (limit)
  torque_scale: 1.0               # fraction of the driver's per-joint duty limits
  watchdog_cycles: 4              # no complete position set for this many periods: stop
  input_margin_m: 0.005           # planner input outside its training range by more: stop
  tracking_max_error_rad: 0.25    # commanded - measured at any cycle
  tracking_growing_steps: 8       # error growing this many planner steps in a row ...
  tracking_min_error_rad: 0.03    # ... while above this: stop (tracking)

sim:                    # only for bus=sim and bus=mujoco
  fault: null           # null | silent | garbage | frozen_joint | latency
  fault_after_s: 1.0    # seconds after servo on
  latency_ms: 20.0
  frozen_joint: 1
  garbage_per_cycle: 2
  start: planner_centre # planner_centre: IK to the centre of the planner's training box; default: a built-in three-finger grasp
  initial_pose_deg: null  # or 16 angles (degrees, URDF order): overrides start
  armature: 1.0e-3
  damping: 0.02
  friction: 0.005
  noise_counts: 0.0
  seed: 0
  rt_priority: null     # SCHED_FIFO for the simulated hand's thread
  # bus=mujoco only (deploy/mujoco_hand.py); the start grasp replaces sim.start
  object: box           # sphere | cylinder | box | egg | null (the hand alone)
  grasp: 0              # which start grasp: of sim.dataset for the run's axis, else of the grasp sampler (seed sim.seed)
  dataset: null         # a data set file (.npz) to take the start grasp from
  object_mass_kg: 0.07
  timestep: 0.001       # s; the hand steps to the wall clock
  release_s: 0.1        # the object is weightless this long after servo on (supported while the fingers close)
  contact: {}           # anfis_torch.sim.ContactSettings overrides, e.g. {sliding: 0.7}

plot_finger: f1         # f1 index | f2 thumb | f3 middle | ring

hydra:
  run:
    dir: runs/deploy/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
