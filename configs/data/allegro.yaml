_target_: anfis_torch.training.RotationDataModule
test_object: box          # leave-one-object-out: sphere | cylinder | box | egg
path: null                # an existing data set file; null = generate (cached by settings)
cache_dir: ${oc.env:ANFIS_DATA_CACHE,${hydra:runtime.cwd}/data_cache}
seed: ${seed}
sequences_per_axis: 5     # paper: 15 sequences per object, 5 per axis
physics_stop: true        # runs end before MuJoCo at sliding 0.7 loses the object (docs/analytical_planner.md); false: the checks alone (paper)
physics_stop_gravity: [palm_up]   # the palm orientations that check runs in (every one must hold), e.g. [palm_up, palm_down]
extra_objects: 6         # procedural training objects beside the four (ellipsoids, cylinders, boxes; never held out); 0: the four alone (paper)
extra_shapes: all         # which extra objects train: all | unlike_test (only shapes other than the held-out object's: a stricter test)
val_source: sequences     # validation data, never the held-out object: sequences (of the training objects) | none
val_fraction: 0.2         # share of training sequences held out when val_source=sequences
clean: none               # box-whisker outlier replacement: none | run | dataset (see README)
pp_residual: true         # ANFIS-PP learns P_k+1 - P_k (added back in the planner)
pp_frame: centroid        # PP inputs relative to: palm | centroid (the rotation pivot) | thumb (paper origin)
pp_reversed: true         # each PP bank also fits the other sense's steps turned around (P_k+1 -> P_k): both see the whole range
ik_jitter_copies: 2       # the IK bank also fits jittered copies of the training fingertips (project IK, no object; 0: paper)
ik_jitter_mm: 5.0         # their jitter per coordinate (standard deviation, mm)
chunk: 2048
dtype: float64
