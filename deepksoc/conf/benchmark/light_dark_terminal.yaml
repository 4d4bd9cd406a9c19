# Light-dark over 20 steps with a terminal cost on the true final position (Platt et al. 2010):
# a visit to the light can be worth its detour. Predictor timing (the system's own Σv(x) is at the
# state the measurement is taken).
name: light_dark_terminal
description: light-dark, 20 steps, terminal weight 100 on the final position
system: light_dark
eval: light_dark_terminal
cost: light_dark_terminal
data: many
timing: predicted
controllers: [ce_lqr, soc_lqr_dmd, soc_lqr_deep, soc_bilinear_lqr, soc_bilinear_sdre,
              soc_bilinear_finite_horizon, search_affine, search_mlp, lookahead_lifted, belief_ilqg,
              full_information]
policies:
  ce_lqr: ce_lqr_finite_horizon          # the time-varying CE-LQR gains with the terminal weight
  full_information: full_information_finite_horizon
  belief_ilqg: belief_ilqg  # iLQG on the stochastic belief dynamics (on the planners' seeds)
lookahead: lookahead_coarse   # two inputs: 11² candidates, not 41² (1681 × 81 branches a belief: 80 s a step for 1000 beliefs)
lookahead_design: soc_bilinear_finite_horizon   # the terminal cost's problem: the tail its finite-horizon design's value (the stationary DMD's: 6.77, docs/benchmarks.md)
