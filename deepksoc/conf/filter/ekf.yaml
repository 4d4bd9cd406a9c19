# The extended Kalman filter (the paper's): Jacobians of f and h at the estimate.
_target_: deepksoc.filters.EKF
