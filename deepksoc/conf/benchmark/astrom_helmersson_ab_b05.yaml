# Åström–Helmersson's integrator with the pole unknown too: y+ = a y + b u + e, (a, b) ~
# N((1, 0.5), diag(0.25, 1)), loss (1/50) Σ y_k², u_k after y_k; past the grid DP's reach (no dp row).
name: astrom_helmersson_ab_b05
description: unknown pole and gain, a0 = 1, b0 = 0.5, P_aa = 0.25, P_bb = 1, 50 steps
system: astrom_helmersson_ab_b05
eval: astrom_helmersson
cost: astrom_helmersson_ab
data: astrom_helmersson_ab
timing: current
# The eKF only: the UKF's CE data (random inputs, â up to 2.7) lose positive definiteness on 83 of
# 2000 runs by step 28, where |ŷ| reaches 10¹² and Σ_yy ≈ P_aa·ŷ² stands against Σv = 1e-6 — a
# range beyond float64 for the UKF's Σ − K S Kᵀ (the eKF's Joseph form keeps it). docs/benchmarks.md.
filters: [ekf]
floor: 1.0                # a and b known: the loss is 1 per step
policies:
  ce_lqr: ce_gain         # u = −âŷ/b̂, |u| ≤ 10
  cautious: cautious      # u = −(âb̂ + P_ab)ŷ/(b̂² + P_bb)
  mpc: mpc_no_terminal_eager   # eager: a first compile costs more than its eager run here
  full_information: full_information_known_parameters   # knows a and b
  adp_grid: adp_grid_ab     # fitted value iteration on a (|ŷ|, |b̂|/√P_bb, â) grid
  belief_ilqg: belief_ilqg  # iLQG on the stochastic belief dynamics (on the planners' seeds)
  dual_mpc: dual_mpc_no_terminal_eager   # the MPC plus ρ × the information gain (eager, as the MPC)
