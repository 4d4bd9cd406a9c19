# The sensor problems (cubic, two-slope, unknown pole): 200 steps from x0 drawn from the prior.
# python -m deepksoc.evaluate system=cubic_sensor eval=sensors
defaults:
  - default
horizon: 200
x0: prior
n_seeds: 1000
