# @package _global_
# The paper's setting (Table 1); the defaults already are it, spelled out here.
model:
  n_mfs: 2
  mf: gbell
  order: 1
trainer:
  max_epochs: 30
