# Åström–Wittenmark's unknown-gain integrator: x+ = x + b u + w, b+ = b + w_b, y = x + v.
_target_: deepksoc.systems.UnknownGainSystem
name: unknown_gain
process_var: 0.1          # variance of w_x
gain_drift_var: 0.001     # variance of w_b: b drifts slowly, so it must be learned again and again
measurement_var: 0.5      # Σv
initial_mean: [0.0, 1.0]  # prior of (x0, b)
initial_x_var: 1.0
initial_gain_var: 1.0     # b ~ N(1, 1): its sign is uncertain at the start
