# The unscented Kalman filter, scaled symmetric sigma points (deepksoc/ukf.py says why these):
# alpha = 1, kappa = 0 give lambda = 0, points at ±sqrt(n) standard deviations; beta = 2 is
# optimal for a Gaussian prior.
_target_: deepksoc.filters.UKF
alpha: 1.0
beta: 2.0
kappa: 0.0
