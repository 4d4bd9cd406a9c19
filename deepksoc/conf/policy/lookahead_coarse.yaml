# The lookahead (conf/policy/lookahead.yaml) with 11 candidates per input: for two inputs 121
# candidates of the tensor grid, each then refined by golden section input by input, not 41² = 1681
# (light-dark: 81 branches a candidate, 1.4·10⁵ a belief).
defaults:
  - lookahead
  - _self_
inputs: 11
