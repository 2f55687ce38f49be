# @package _global_
# The paper's setting (Table 1), spelled out: 2 gbell MFs per input in every bank (the defaults give the
# IK and normal banks 3, model.ik_n_mfs), no jittered IK samples (the defaults add 2 copies) and the four
# objects alone (the defaults add 6 extra training objects, data.extra_objects).
model:
  n_mfs: 2
  ik_n_mfs: 2
  mf: gbell
  order: 1
trainer:
  max_epochs: 30
data:
  ik_jitter_copies: 0
  extra_objects: 0
