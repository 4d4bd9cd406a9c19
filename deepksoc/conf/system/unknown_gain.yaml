# Åström–Wittenmark's unknown-gain integrator: x+ = x + b u + w, b+ = b + w_b, y = x + v.
_target_: deepksoc.systems.UnknownGainSystem
name: unknown_gain
process_var: 0.1          # variance of w_x
gain_drift_var: 0.0001    # variance of w_b: b drifts slowly (std 0.3 over 1000 steps), so it must be relearned
measurement_var: 0.5      # Σv
initial_mean: [0.0, 1.0]  # prior of (x0, b)
initial_x_var: 1.0
initial_gain_var: 0.5     # b ~ N(1, 0.5): small or even negative gains are possible
