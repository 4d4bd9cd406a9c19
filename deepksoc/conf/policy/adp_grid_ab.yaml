# adp on the unknown pole and gain (conf/system/astrom_helmersson_ab.yaml): the hat basis of a
# grid over |ŷ|, |b̂|/√P_bb (the gain's normalised belief, as adp_grid's) and â; the rest of the
# belief (P_aa, P_ab, P_bb) enters through the exact one-step update only. Explored around the
# greedy one-step lookahead: with the pole unknown random inputs alone reach |ŷ| ~ 10¹⁴.
defaults:
  - adp_grid
  - _self_
explore:
  around: greedy
feature_maps:
  grid:
    coordinates:
      - {mean: 0, top: 20.0, nodes: 21, fold: true}              # ŷ (σ = 1)
      - {mean: 2, over_std: 2, top: 30.0, nodes: 21, fold: true} # b̂/√P_bb
      - {mean: 1, bottom: 0.25, top: 1.75, nodes: 7, spacing: linear}   # â
