# The paper's §IV: its plant, 1000 steps from x0 = 0, the paper's cost, predictor timing.
name: paper
description: the paper's §IV plant, 1000 steps
system: paper
eval: default
cost: paper
data: many
timing: predicted
n_seeds: 200
policies:
  ce_lqr: ce_lqr
  ce_sdre: ce_sdre
  mpc: mpc
  full_information: full_information
