# Åström–Helmersson (1986): y+ = y + b u + e, b ~ N(0.5, 1), loss (1/50) Σ y_k², u_k after y_k.
name: astrom_helmersson_b05
description: Åström–Helmersson, b0 = 0.5, P0 = 1, 50 steps
system: astrom_helmersson_b05
eval: astrom_helmersson
cost: astrom_helmersson
data: astrom_helmersson
timing: current
floor: 1.0                # b known: the loss is 1 per step
policies:
  ce_lqr: ce_gain         # the literature's CE law, −ŷ/b̂ with |u| ≤ 10
  ce_sdre: ce_sdre        # CE re-linearised at b̂: −b̂ŷ/(b̂² + R), unbounded
  cautious: cautious
  dual_ah: dual_ah
  mpc: mpc_no_terminal   # as at b0 = 0 (no CE-LQR terminal there), for the four alike
  dp: dp_ah
  full_information: full_information_sdre   # knows b
  adp_grid: adp_grid        # fitted value iteration on the (|ŷ|, |b̂|/√P) grid: the DP's special case
  adp: adp                  # the same on quadratic monomials of η: nothing specific of the integrator
  adp_standardised: adp_standardised   # the same on a grid over every x̂_i/√Σ_ii, its axes the data's: nothing specific either
  belief_ilqg: belief_ilqg  # iLQG on the stochastic belief dynamics (on the planners' seeds)
  dual_mpc: dual_mpc_no_terminal   # the MPC plus ρ × the information gain
