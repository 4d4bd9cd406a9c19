# Åström–Helmersson's integrator with the pole unknown too: y+ = a y + b u + e, e ~ N(0, 1),
# (a, b) ~ N((a0, b0), P0 = diag(0.25, 1)) constant in all but name, y measured (Σv negligible); the belief
# is three means and six covariance entries, past the reach of the (η, β) grid DP. Run with
# timing=current (u_k after y_k), y_0 = 0 known. conf/system/astrom_helmersson_ab_b05.yaml sets b0.
_target_: deepksoc.systems.UnknownPoleGainSystem
name: astrom_helmersson_ab
process_var: 1.0
pole_drift_var: 1.0e-10
gain_drift_var: 1.0e-10
measurement_var: 1.0e-6
initial_mean: [0.0, 1.0, 0.0]   # (y_0, a0, b0)
initial_x_var: 1.0e-6
initial_param_cov: [[0.25, 0.0], [0.0, 1.0]]
