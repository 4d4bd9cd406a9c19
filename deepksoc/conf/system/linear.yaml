# Linear-Gaussian plant: the eKF is the exact Kalman filter here (the tests' oracle).
_target_: deepksoc.systems.LinearSystem
name: linear
A: [[0.9, 0.2], [0.0, 0.7]]
B: [[0.0], [1.0]]
C: [[1.0, 0.0]]
D: null
process_cov: [[0.1, 0.0], [0.0, 0.1]]
measurement_cov: [[0.2]]
initial_mean: [0.0, 0.0]
initial_cov: [[1.0, 0.0], [0.0, 1.0]]
informative_threshold: null
