# Light-dark as Platt, Tedrake, Kaelbling & Lozano-Pérez (RSS 2010) pose it: an input cost along
# the way and a large weight on the true final position, so that arriving home *knowing* where
# you are pays (the finite-horizon read-out's terminal is x̂ᵀQ_N x̂ + w·tr(Q_N Σ)). A small state
# weight along the way keeps the stationary designs defined (detectability).
defaults:
  - paper
  - _self_
Q: 0.01
R: 1.0
terminal_Q: 100.0
