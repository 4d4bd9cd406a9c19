# The unknown-gain integrator's cost: x² + u², the gain b unweighted (Q = diag(1, 0)): b² is not
# something the input can change, and w·tr(QΣ) = w·Σ_xx then weighs only the uncertainty about x.
defaults:
  - paper
  - _self_
Q: [[1.0, 0.0], [0.0, 0.0]]
