# The wide-sense cost (eq. 4) xᵀQx + w·tr(QΣ) + uᵀRu, §III-D: Q** = blkdiag(Q, w·Q_1, ..., w·Q_n)
# on η, 0 on the other lifted coordinates. One node for every step that weighs something: the
# design's lifted weight, the metrics (realised cost xᵀQx + uᵀRu), the MPC's stages, the search.
_target_: deepksoc.costs.Cost
weighting: paper
Q: identity          # state weight (n x n), a number s (s·I), or a matrix
R: identity          # input weight (m x m), likewise
uncertainty_weight: 1.0   # w on the tr(QΣ) block: 1 is the paper's cost
terminal_Q: null     # weight of the final state x_N (as Q); null: Q. A finite-horizon problem's terminal cost (conf/cost/light_dark_terminal.yaml)
