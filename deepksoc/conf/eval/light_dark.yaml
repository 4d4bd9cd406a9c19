# Light-dark is a finite-horizon problem: the vehicle starts lost (the system's prior) and has
# 50 steps to get home; going to the light first can pay only over a short horizon.
# python -m deepksoc.evaluate system=light_dark eval=light_dark
defaults:
  - default
horizon: 50
x0: prior
