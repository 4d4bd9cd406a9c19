# The default callbacks, the checkpoint and the end of training on the closed-loop validation: the best controller
# kept (not the least prediction error: docs/deep-koopman.md, 20.0 against 24.0 mean realised cost), the run ended
# `patience` validated epochs after it (trainer.max_epochs at most). experiment=paper_deep and the benchmark's deep
# models train with it; on the command line: callbacks=closed_loop_best.
defaults:
  - default
  - _self_
model_checkpoint:
  monitor: val/realised_cost
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/realised_cost
  mode: min
  patience: 10
