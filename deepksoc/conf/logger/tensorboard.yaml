# TensorBoard event files go to <run folder>/tb: `tensorboard --logdir outputs/train`.
_target_: lightning.pytorch.loggers.TensorBoardLogger
save_dir: null         # null: the run folder
name: tb
version: ""
