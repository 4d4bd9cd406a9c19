# Light-dark over a finite horizon of 20 steps, the vehicle's start drawn from its prior
# (N([2, 2], 5 I)); the realised cost weighs x_20 with cost.terminal_Q.
# python -m deepksoc.evaluate system=light_dark eval=light_dark_terminal cost=light_dark_terminal
defaults:
  - default
horizon: 20
x0: prior
n_seeds: 1000
