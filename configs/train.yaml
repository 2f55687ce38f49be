# python train.py [group=option ...] [key=value ...]   (see README)
defaults:
  - data: allegro
  - model: anfis
  - trainer: default
  - logger: tensorboard
  - callbacks: default
  - evaluation: default
  - physics: default
  - hydra: default
  - experiment: null
  - _self_

seed: 0
threads: 1
run_dir: ${hydra:runtime.output_dir}
