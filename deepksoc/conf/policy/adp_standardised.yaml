# adp on the hat basis of a grid over every mean in units of its own standard deviation, x̂_i/√Σ_ii
# (deepksoc.policies.adp.StandardisedGrid): nothing specific of any system — the axes are found in
# the fit's beliefs, no symmetry is assumed; it assumes the value depends on the belief through them.
defaults:
  - adp
  - _self_
rounds: 2              # a grid's fit settles in two (it reaches the DP: docs/dual-control.md)
features: standardised
feature_maps:
  standardised:
    _target_: deepksoc.policies.adp.StandardisedGrid
    nodes: 81             # per mean's axis
    stds: false           # true: each varying standard deviation an axis too (a dimension more per one)
    std_nodes: 5          # per varying standard deviation's axis (even from its least to its largest)
    vary: 2.0             # a standard deviation gets an axis where the beliefs' largest is this × their least
    spacing: sinh         # sinh: densest at 0 (the regulated point), from the data's ends | quantile: at the coordinate's quantiles
    max_features: 200000  # a larger grid is refused (its fit's sparse solve and memory)
