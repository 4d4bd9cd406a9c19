# The cubic sensor (the paper's authors' code, system 2): x+ = 0.95x + u + w, y = x³/27 + v;
# blind near x = 0, where regulation wants the state. Σw 0.2, Σv 1 (their code's levels).
_target_: deepksoc.systems.ScalarSensorSystem
name: cubic_sensor
sensor: cubic
scale: 27.0
pole: 0.95
process_var: 0.2
measurement_var: 1.0
initial_mean: 0.0
initial_var: 1.0
