# CE data from the states a closed loop visits ("train where the controller lives"):
#   python -m deepksoc.simulate data=closed_loop data.recipe.policy.path=data/models/dmd-....pt
# n_traj / starts closed loops (real plant, real eKF, the policy) from x0 = 0; at steps
# first, first + every, ... their η starts a CE trajectory under the same policy plus the
# input signal as exploration.
name: closedloop
n_traj: 2000
horizon: 100
seed: 0
recipe:
  _target_: deepksoc.simulate.ClosedLoopStates
  policy:              # the policy of a model file (its gain beside it) or a search checkpoint
    _target_: deepksoc.policies.load
    path: ???
  first: 100
  every: 20
  starts: 20
  allow_system_mismatch: false   # a policy model recorded for another system (warns)
input:                 # exploration added to the policy's inputs
  _target_: deepksoc.simulate.GaussianInput
  std: 0.3
  mean: 0.0
initial_mean:          # the closed loops' true x0
  _target_: deepksoc.simulate.GaussianMean
  std: 0.0
  mean: 0.0
initial_cov:           # the closed loops' filter prior Σ0 (its mean is the system's)
  _target_: deepksoc.simulate.ScaledPriorCov
  low: 1.0
  high: 1.0
