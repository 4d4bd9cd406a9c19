# @package _global_
# The deep model of the README's "Deep Koopman vs DMD" section: the paper's plant, many short
# CE trajectories, H = 40 with equal step weights, 32 learned observables, 70 epochs
# (about 8 minutes on a 2-core CPU).
defaults:
  - override /data: many
  - override /model: deep
data:
  n_traj: 2000
  horizon: 100
model:
  latent_dim: 32
  horizon: 40
  discount: 1.0
train:
  stride: 2
trainer:
  max_epochs: 70
