# Many short trajectories from spread-out initial conditions: better coverage of η-space.
name: many
n_traj: 2000
horizon: 100
seed: 0
recipe:
  _target_: deepksoc.simulate.RandomInputs
input:
  _target_: deepksoc.simulate.GaussianInput
  std: 0.5
  mean: 0.0
initial_mean:
  _target_: deepksoc.simulate.GaussianMean
  std: 2.0
  mean: 0.0
initial_cov:
  _target_: deepksoc.simulate.DiagUniformCov
  low: 0.05
  high: 2.0
