# Åström–Helmersson's loss Σ y_k²: Q = diag(1, 0) and an input weight negligible beside it (the
# LQR designs need R > 0; at the CE law's limit |u| = 10 it adds 1e-4 per step to the loss of 1).
defaults:
  - paper
  - _self_
Q: [[1.0, 0.0], [0.0, 0.0]]
R: [[1.0e-6]]
