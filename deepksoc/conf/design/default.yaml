# The LQR read-out's own settings (the cost it minimises is the cost node, conf/cost/).
discount: null       # null: affine handling of the constant; γ in (0, 1]: discounted Riccati
