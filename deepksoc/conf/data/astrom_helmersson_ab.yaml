# CE data of the integrator with an unknown pole and gain (conf/system/astrom_helmersson_ab.yaml):
# (ŷ, â, b̂) spread around both benchmarks' priors, (a, b)'s covariance (0.05, 1) times the
# prior's, inputs of the size the laws apply; 30 steps, so that the runs with â well above 1 stay
# finite under random inputs.
defaults:
  - astrom_helmersson
  - _self_
name: astrom_helmersson_ab
horizon: 30
initial_mean:
  _target_: deepksoc.simulate.GaussianMean
  std: 0.6
  mean: [0.0, 0.9, 0.5]
