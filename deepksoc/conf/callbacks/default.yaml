# Lightning callbacks, each built by _target_; add one with +callbacks.NAME={_target_: ...}.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: null        # null: <run folder>/checkpoints
  filename: best
  monitor: val/multistep
  mode: min
  save_last: true
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
