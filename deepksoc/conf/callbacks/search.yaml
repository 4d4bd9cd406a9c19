# The policy search's callbacks: keep the policy with the lowest validation realised cost.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: null        # null: <run folder>/checkpoints
  filename: best
  monitor: val/realised_cost
  mode: min
  save_last: true
