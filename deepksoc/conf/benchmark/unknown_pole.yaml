# The unknown pole of the paper's authors' code (conf/system/unknown_pole.yaml), 200 steps, current timing.
name: unknown_pole
description: the unknown pole, 200 steps
system: unknown_pole
eval: sensors
cost: unknown_pole
data: unknown_pole
timing: current
policies:
  ce_lqr: ce_lqr          # the CE-LQR gain at the prior pole 0.95
  # no ce_sdre: the Jacobian at x̂ is no factorisation of f here (A(x)x = 2x1x2 ≠ x1x2)
  mpc: mpc
  belief_ilqg: belief_ilqg  # iLQG on the stochastic belief dynamics (on the planners' seeds)
  full_information: full_information   # the true x1 under the same gain
train:                    # its deep models' windows: the CE data are 15 steps long (conf/data/unknown_pole.yaml)
  model:
    horizon: 15
