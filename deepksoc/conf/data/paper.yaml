# The authors' training data (docs/paper-notes.md): ONE trajectory of 10,000 steps,
# u ~ N(0, 0.2²), filter started at x0 = randn(3), Σ0 = diag(rand(3)).
name: paper
n_traj: 1
horizon: 10000
seed: 0
recipe:
  _target_: deepksoc.simulate.RandomInputs
input:
  _target_: deepksoc.simulate.GaussianInput
  std: 0.2
  mean: 0.0
initial_mean:
  _target_: deepksoc.simulate.GaussianMean
  std: 1.0
  mean: 0.0
initial_cov:
  _target_: deepksoc.simulate.DiagUniformCov
  low: 0.0
  high: 1.0
