checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints
  save_last: true
  save_top_k: 0
  every_n_epochs: 1
