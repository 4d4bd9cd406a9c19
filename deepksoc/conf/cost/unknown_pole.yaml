# The unknown pole's cost: x1² + u², the pole x2 unweighted (as the unknown gain's, Q = diag(1, 0)).
defaults:
  - paper
  - _self_
Q: [[1.0, 0.0], [0.0, 0.0]]
