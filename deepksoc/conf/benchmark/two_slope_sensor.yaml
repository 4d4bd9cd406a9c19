# The two-slope sensor of the paper's authors' code (conf/system/two_slope_sensor.yaml), 200 steps, current timing.
name: two_slope_sensor
description: the two-slope sensor, 200 steps
system: two_slope_sensor
eval: sensors
cost: paper
data: many
timing: current
policies:
  ce_lqr: ce_lqr
  ce_sdre: ce_sdre
  mpc: mpc
  belief_ilqg: belief_ilqg  # iLQG on the stochastic belief dynamics (on the planners' seeds)
  dp: dp_scalar           # discounted (0.98) value iteration over (x̂, Σ)
  full_information: full_information
