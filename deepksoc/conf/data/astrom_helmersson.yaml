# CE data of Åström–Helmersson's problem (timing=current: Σ_yy stays at the negligible Σv):
# (ŷ, b̂) spread over every benchmark's prior (b0 in 0 … 2) and beyond, P in (0.05, 1) times the
# prior's, inputs of the size the laws apply (|u| ~ 1).
name: astrom_helmersson
n_traj: 2000
horizon: 50
seed: 0
recipe:
  _target_: deepksoc.simulate.RandomInputs
input:
  _target_: deepksoc.simulate.GaussianInput
  std: 1.0
  mean: 0.0
initial_mean:
  _target_: deepksoc.simulate.GaussianMean
  std: 1.5
  mean: [0.0, 1.0]
initial_cov:
  _target_: deepksoc.simulate.ScaledPriorCov
  low: 0.05
  high: 1.0
