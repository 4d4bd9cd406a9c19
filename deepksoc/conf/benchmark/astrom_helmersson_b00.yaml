# Åström–Helmersson (1986): y+ = y + b u + e, b ~ N(0.0, 1), loss (1/50) Σ y_k², u_k after y_k.
name: astrom_helmersson_b00
description: Åström–Helmersson, b0 = 0.0, P0 = 1, 50 steps
system: astrom_helmersson_b00
eval: astrom_helmersson
cost: astrom_helmersson
data: astrom_helmersson
timing: current
floor: 1.0                # b known: the loss is 1 per step
policies:
  ce_lqr: ce_gain         # the literature's CE law, −ŷ/b̂ with |u| ≤ 10
  # no ce_sdre: its frozen fallback, CE-LQR at b0 = 0, does not exist (no input authority)
  cautious: cautious
  dual_ah: dual_ah
  # no mpc: its CE-LQR start plan and fallback need the CE-LQR gain at the prior mean, and at
  # b0 = 0 there is none (no input authority)
  dp: dp_ah
  full_information: full_information_sdre   # knows b
  adp_grid: adp_grid        # fitted value iteration on the (|ŷ|, |b̂|/√P) grid: the DP's special case
  adp: adp                  # the same on quadratic monomials of η: nothing specific of the integrator
  adp_standardised: adp_standardised   # the same on a grid over every x̂_i/√Σ_ii, its axes the data's: nothing specific either
  belief_ilqg: belief_ilqg  # iLQG on the stochastic belief dynamics (on the planners' seeds)
