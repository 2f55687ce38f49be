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
  - search: null          # search=optuna: Optuna over the model group (configs/search)
  - _self_

seed: 0
threads: 1
# the learned planner's backward steps: inverse (of the axis's forward PP bank: a step forward and one
# back return to the same fingertips, so out-and-back cycles do not drift) | bank (the backward PP bank)
pp_backward: inverse
# planner.pt2 as an AOTInductor package (compiled C++: the fastest step, about 6x planner.pt's; about 40 s
# more per run on 2 cores) instead of the torch.export program
export_aoti: false
run_dir: ${hydra:runtime.output_dir}
figures: true             # figures/ (and in TensorBoard); false: none (quicker)
ckpt_path: null           # resume an interrupted run: <run>/checkpoints/last.ckpt (same settings)
