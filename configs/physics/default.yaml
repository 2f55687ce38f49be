# MuJoCo physics check of both planners on the held-out object (anfis_torch.sim; README "Physics").
# Every value below is the default of anfis_torch.sim.PhysicsSettings; the README says why.
enabled: true
grasps_per_axis: 5            # start grasps of the held-out object per axis (the data set has 5)
senses: [1]                   # the closed loop's runs to execute: forward (+1) and/or backward (-1), as far as each planner went
sliding_sweep: []             # the same runs again at these sliding frictions (e.g. [0.7, 1.5]; experiment=folds does)

gravity: palm_up              # palm orientation: palm_up | palm_down | fingers_up | fingers_down | thumb_up | thumb_down, or [gx, gy, gz] m/s^2 in the palm frame
object_mass_kg: 0.07
timestep: 0.001               # s
integrator: implicitfast
step_s: 0.02                  # s per commanded 0.5 deg step (targets move linearly over it)
hold_s: 0.3                   # s the last targets hold before the final measure (the fingers reach them)

contact:                      # fingertip-object contact
  condim: 4                   # 4: soft finger (sliding + torsional); 6 adds rolling friction; 3: point contact
  sliding: 1.0                # Coulomb mu, rubber on a hard object
  torsional: 0.002            # m, spin torque per normal force (Hertz patch of a rubber tip at ~1 N; README)
  rolling: 1.0e-4             # m, rolling-resistance lever arm (condim 6 only)
  cone: elliptic              # elliptic | pyramidal
  impratio: 10.0
  solref: [0.004, 1.0]        # contact time constant s, damping ratio
  solimp: [0.9, 0.95, 0.001, 0.5, 2.0]
  margin: 0.0

joints:                       # instead of the URDF's SimLab dynamics (which freeze the fingers)
  armature: 1.0e-3            # kg m^2
  damping: 0.02               # N m s / rad
  frictionloss: 0.005         # N m

actuators:                    # the V4 driver's PD (gains_pd.yaml) in N m: counts / 1200
  kp: 3.3333333333333335      # 4000 counts / rad
  kd: [0.125, 0.16666666666666666, 0.125, 0.125, 0.125, 0.16666666666666666, 0.125, 0.125,
       0.125, 0.16666666666666666, 0.125, 0.125, 0.25, 0.16666666666666666, 0.16666666666666666, 0.125]
  torque_limit: [0.3125, 0.5625, 0.375, 0.2375, 0.3125, 0.5625, 0.375, 0.2375,
                 0.3125, 0.5625, 0.375, 0.2375, 0.4375, 0.3375, 0.225, 0.225]   # driver duty limits / 1200
  gravity_compensation: true  # the fingers' weight through the servos (as the deploy loop adds G(q))

grasp:
  squeeze_m: 0.002            # targets this far inside the object along the start contact normals
  close_s: 0.1                # fingers close with gravity off (object supported) ...
  settle_s: 0.2               # ... then hold under gravity; the pose after it is the rotation reference
  drop_distance_m: 0.02       # dropped: centre moved this far relative to the fingertip centroid ...
  min_contacts: 2             # ... or fewer fingertips touching at the end

grip:                         # grip from proprioception (anfis_torch/grip.py): the squeeze follows the fingertips
  enabled: true               # true: a finger the object moved away from (since the grasp settled, by the encoders) gets a deeper target; false: the fixed squeeze above
  max_m: 0.006                # m, deepest target (the nominal squeeze is the shallowest)
  gain: 0.3                   # share of the way to the wanted depth per update
  period_s: 0.005             # s between updates
