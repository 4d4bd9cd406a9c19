# CE data of the unknown pole: x̂1 around 0 and the pole estimate x̂2 around 0.95 (one std for both:
# 0.15, so that x̂2 stays below about 1.4, where open-loop data still stay finite).
name: unknown_pole
n_traj: 2000
horizon: 30          # random inputs do not stabilise x1 = x1 x2 + u: 30 steps keep 1.4^k finite
seed: 0
recipe:
  _target_: deepksoc.simulate.RandomInputs
input:
  _target_: deepksoc.simulate.GaussianInput
  std: 0.5
  mean: 0.0
initial_mean:
  _target_: deepksoc.simulate.GaussianMean
  std: 0.15
  mean: [0.0, 0.95]
initial_cov:
  _target_: deepksoc.simulate.ScaledPriorCov
  low: 0.05
  high: 1.0
