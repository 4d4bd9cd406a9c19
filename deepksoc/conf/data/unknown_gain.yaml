# CE data for the unknown-gain plant: starts around its prior (b̂ near 1, both signs of x̂), so that
# a lifted model linear in u sees the input gain it will be used at. data=many centres b̂ on 0,
# where the average effect of u on x̂ (b̂·u) is nil and a DMD fit gets even its sign wrong.
name: unknown_gain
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
  std: 0.7              # x̂0 and b̂0 ~ N([0, 1], 0.7²): b̂0 mostly in (0, 2)
  mean: [0.0, 1.0]
initial_cov:
  _target_: deepksoc.simulate.DiagUniformCov
  low: 0.05
  high: 1.0
