# adp on the hat basis of a grid over the unknown-gain integrator's normalised belief: |ŷ|/σ and
# |b̂|/√P, the coordinates Åström–Helmersson's law and the grid DP use (the DP's special case).
defaults:
  - adp
  - _self_
rounds: 2              # a grid's fit settles in two (it reaches the DP: docs/dual-control.md)
features: grid
feature_maps:
  grid:
    _target_: deepksoc.policies.adp.BeliefGrid
    coordinates:
      - {mean: 0, top: 20.0, nodes: 41, fold: true}              # η = ŷ (σ = 1)
      - {mean: 1, over_std: 1, top: 30.0, nodes: 41, fold: true} # β = b̂/√P
