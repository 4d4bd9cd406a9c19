# TensorBoard event files go to <run folder>/tb: `tensorboard --logdir outputs/train`.
_target_: lightning.pytorch.loggers.TensorBoardLogger
save_dir: null         # null: the run folder
name: tb
version: ""
default_hp_metric: false   # the real final metrics are logged with the hyper-parameters
