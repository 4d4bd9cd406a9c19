# Åström & Helmersson (Comput. Math. Appl. 12A, 1986), the integrator with an unknown constant
# gain: y+ = y + b u + e, e ~ N(0, 1), b ~ N(b0, P0 = 1), y measured. The unknown-gain class with
# b constant in all but name (Assumption 1 asks Σw positive definite) and a negligible Σv; run
# with timing=current (u_k after y_k): the prior is the first decision's belief, y_0 = 0 known.
# conf/benchmark/astrom_helmersson_b*.yaml set b0 through initial_mean.
_target_: deepksoc.systems.UnknownGainSystem
name: astrom_helmersson
process_var: 1.0          # σ² of e (the normalised variables' σ = 1)
gain_drift_var: 1.0e-10   # b+ = b: 50 steps move b by 1e-4 standard deviations
measurement_var: 1.0e-6   # y measured: Σv negligible beside σ² = 1
initial_mean: [0.0, 0.5]  # (y_0, b0)
initial_x_var: 1.0e-6     # y_0 known
initial_gain_var: 1.0     # P0
