# @package _global_
# The paper's plant, many short CE trajectories, the deep model at the size the README reports.
defaults:
  - override /data: many
  - override /model: deep
data:
  n_traj: 2000
  horizon: 100
model:
  latent_dim: 16
  horizon: 30
trainer:
  max_epochs: 30
