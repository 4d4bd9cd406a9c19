# TensorBoard event files go to <run folder>/tb: `tensorboard --logdir outputs/train`.
name: tb
