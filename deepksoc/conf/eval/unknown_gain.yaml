# The unknown gain is drawn from its prior (the origin has b = 0: no input authority);
# 200 steps: learning b early matters, and its slow drift keeps mattering.
# python -m deepksoc.evaluate system=unknown_gain eval=unknown_gain
defaults:
  - default
horizon: 200
x0: prior
