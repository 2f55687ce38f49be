# Deploy the exported planner on the Allegro hand over CAN (deploy/run.py).
# This file lives in configs/deploy/, apart from the training config groups in
# configs/ (data/, model/, evaluation/, ...), so that no training group can
# capture a deploy override such as `planner=PATH` (the planner file).
#   python -m deploy.run planner=PATH axis=x angle=30 cycles=5 bus=sim
#   python -m deploy.run planner=PATH bus=socketcan channel=can0
#   python -m deploy.run planner=PATH bus=pcan
#   python -m deploy.run planner=PATH bus=sim sim.fault=silent sim.fault_after_s=0.5     # a fault drill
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
  # sim, mujoco: a simulated hand in a process of its own (deploy/hand_node.py), on a private
  # udp_multicast group and port chosen at start; `node` names its factory (".module:function":
  # a module of the deploy package, deploy/ in a checkout, anfis_torch.deploy installed)
  sim: {interface: udp_multicast, node: ".sim_hand:make_node"}
  mujoco: {interface: udp_multicast, node: ".mujoco_hand:make_node"}   # MuJoCo hand holding sim.object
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
  squeeze_mm: null            # grasp force: PD targets this far into the object; null: 0, on bus=mujoco 2
  squeeze_along: normals      # normals: against the planner's learned contact normals; centroid: toward the fingertips' centroid
  grip:                       # the squeeze follows the fingertips (anfis_torch/grip.py; the keys of physics.grip)
    enabled: true             # a finger the object moved away from (since the grasp settled, by the encoders) gets a deeper target; false: fixed
    max_m: 0.006              # deepest target, m (the squeeze above is the shallowest)
    gain: 0.3
    period_s: 0.005           # s between updates (every 2nd cycle at 3 ms)
  planner_checks: true        # stop (grasp_limit, exit status 0) where the planner's own checks refuse the next step
  planner_feedback: predicted # predicted: P_k+1 fed back; measured: FK of the joints each step
  lookahead: true             # compute the next step after the torque frames went out
  ring_pose_deg: null         # null: hold the ring where it starts; else 4 angles
  startup_timeout_s: 1.0     # hand information and serial number asked every 0.1 s until then
  max_run_s: null             # stop (time_limit, exit status 0) after this many seconds
  run_for_s: null             # repeat the out-and-back cycles until this many seconds passed (soak runs)
  rt_priority: 20             # SCHED_FIFO for the loop thread (Linux; refused without CAP_SYS_NICE: said, and run on); null: leave as is
  gc_off: true                # no Python garbage collection during the run (a full one stalls 100+ ms)
  progress_s: 0.25            # seconds between two progress reports (bar on a terminal, else a log line every 30 s)

safety:
  target_margin_rad: 0.005        # targets kept this far inside the URDF limits
  max_target_step_rad: 0.01       # commanded target change per 3 ms cycle
  limit_tolerance_rad: 0.05       # planner target beyond the limits by more: stop (limit)
  measured_limit_margin_rad: 0.12 # measured joint beyond the limits by more: stop (limit)
  torque_scale: 1.0               # fraction of the driver's per-joint duty limits
  # timing (null: a real bus 100, 60, 60 ms; a simulated hand, bus=sim or mujoco, 250, 150, 150 ms:
  # beside the loop on a virtual machine both stop now and then for 50-100 ms); a torque held
  # 100 ms moves a finger about 2 degrees
  silent_ms: null                 # no complete position set for this long: stop (hand_silent)
  max_gap_ms: null                # two position sets further apart (bus stamps): stop (hand_late: the stream stalled)
  max_latency_ms: 12.0            # the hand's answer to a request later than this twice in a row: stop (hand_late) ...
  latency_probe_s: 0.1            # ... asked this often (hand information request; longer than a stall); null: no probe
  overrun_ms: null                # our torques further apart while the hand's sets came on time: stop (loop_overrun)
  frozen_motion_rad: 0.002        # a joint that moved less than this while its command moved more than ...
  frozen_travel_rad: 0.008        # ... this and stayed this far away ...
  frozen_cycles: 100              # ... for this many cycles in a row: stop (frozen_joint)
  max_bad_frames_per_s: 10        # corrupt frames on the hand's ids / error frames per second: stop (bad_frames)
  input_margin_m: 0.005           # planner input outside its training range by more: stop
  tracking_max_error_rad: 0.25    # commanded - measured at any cycle
  tracking_growing_steps: 8       # error growing this many planner steps in a row ...
  tracking_min_error_rad: 0.03    # ... while above this: stop (tracking)

record:                 # files streamed while the run goes (flushed every flush_s: a killed run keeps all but that)
  can_log: can.asc      # can.asc | can.blf (python-can's writers) | null
  joints_csv: joints.csv
  flush_s: 0.5
  max_file_mb: null     # rotate each file at this size: can.asc the newest part, can.1.asc the one before, ... (null: never; .asc only)
  keep_files: null      # older parts kept per file, the oldest deleted (null: all); at most (keep_files + 1) * max_file_mb per file

sim:                    # only for bus=sim and bus=mujoco
  fault: null           # null | silent | garbage | frozen_joint | latency | crash
  fault_after_s: 1.0    # seconds after servo on
  latency_ms: 20.0
  frozen_joint: 1
  garbage_per_cycle: 2
  garbage_kinds: [0, 1, 2, 3, 4, 5, 6]  # see deploy/sim_hand.py GARBAGE_KINDS (0, 2, 3 foreign; 1, 4, 6 bad)
  start: planner_centre # planner_centre: IK to the centre of the planner's training box; default: a built-in three-finger grasp
  initial_pose_deg: null  # or 16 angles (degrees, URDF order): overrides start
  armature: 3.0e-3     # kg m^2 (see deploy/sim_hand.py: the delay margin of the driver's PD)
  damping: 0.02
  friction: 0.005
  noise_counts: 0.0
  seed: 0
  rt_priority: 20       # SCHED_FIFO for the simulated hand's process (null: leave as is)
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
