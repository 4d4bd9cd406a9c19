# The unknown pole (the paper's authors' code, system 3): x1+ = x1 x2 + u + w1, x2+ = x2 + w2,
# y = two-slope(x1) + v. Σw diag(0.1, 1e-6) (their diag(0.1, 0), with x2's variance made
# positive for Assumption 1), Σv 0.1; x2 starts near 0.95.
_target_: deepksoc.systems.UnknownPoleSystem
name: unknown_pole
process_var: 0.1
pole_drift_var: 1.0e-6
measurement_var: 0.1
initial_mean: [0.0, 0.95]
initial_x_var: 1.0
initial_pole_var: 0.05
kink: -1.0
slope_high: 0.2
slope_low: 0.5
