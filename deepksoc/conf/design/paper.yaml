# §III-D: Q** = blkdiag(Q, w·Q_1, ..., w·Q_n) on η, 0 on the other lifted coordinates.
name: paper
weighting: paper
Q: identity          # state weight (n x n), or a matrix
R: identity          # input weight (m x m), or a matrix
uncertainty_weight: 1.0   # w on the tr(QΣ) block: 1 is the paper's cost
discount: null       # null: affine handling of the constant; γ in (0, 1]: discounted Riccati
