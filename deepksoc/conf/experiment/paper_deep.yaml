# @package _global_
# The deep model of docs/deep-koopman.md ("How it compares with DMD"): the paper's plant, many short CE trajectories,
# H = 40 with equal step weights, 32 learned observables from a 4 × 64 MLP, at most 70 epochs in
# float32, ended early on the closed-loop validation (19 epochs, 158 s on a 2-core CPU; the design reads it in float64).
defaults:
  - override /data: many
  - override /model: deep
  - override /callbacks: closed_loop_best   # the checkpoint of the best controller on the closed-loop validation (20.0 against 24.0 mean realised cost on the 200 evaluation seeds), the run ended 10 validated epochs after it
data:
  n_traj: 2000
  horizon: 100
model:
  latent_dim: 32
  depth: 4
  horizon: 40
  discount: 1.0
datamodule:
  stride: 2
trainer:
  max_epochs: 70
  precision: 32-true
train:
  objective: val_realised_cost   # what a sweep of this experiment minimises
