# CE data of the unknown pole: x̂1 around 0, the pole estimate x̂2 around 0.95, 15 steps. x̂2's spread
# (0.1) is narrower than x̂1's (0.5): with 0.15 for both and 30 steps (the data until 2026-12-24)
# open-loop trajectories from x̂2 ≈ 1.4 grew as 1.4^k and dominated the least squares, and every
# lifted gain diverged on some seeds (docs/benchmarks.md, "The unknown pole's data"); these values
# were chosen on validation seeds (seeds 30000.., not the evaluation's).
name: unknown_pole
n_traj: 2000
horizon: 15
seed: 0
recipe:
  _target_: deepksoc.simulate.RandomInputs
input:
  _target_: deepksoc.simulate.GaussianInput
  std: 0.5
  mean: 0.0
initial_mean:
  _target_: deepksoc.simulate.GaussianMean
  std: [0.5, 0.1]
  mean: [0.0, 0.95]
initial_cov:
  _target_: deepksoc.simulate.ScaledPriorCov
  low: 0.05
  high: 1.0
