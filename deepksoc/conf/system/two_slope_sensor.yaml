# The two-slope sensor: x+ = 0.95x + u + w, y = 0.2x for x > −1, 0.5x otherwise, + v: better
# observed below the kink. Σw 0.2, Σv 1 (the paper's authors' code's levels).
_target_: deepksoc.systems.ScalarSensorSystem
name: two_slope_sensor
sensor: two_slope
kink: -1.0
slope_high: 0.2
slope_low: 0.5
pole: 0.95
process_var: 0.2
measurement_var: 1.0
initial_mean: 0.0
initial_var: 1.0
