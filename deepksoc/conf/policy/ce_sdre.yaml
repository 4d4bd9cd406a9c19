# Certainty equivalence re-linearised at the current estimate: the plant's Jacobians at (x̂_k, 0),
# their Riccati equation solved at every step (deepksoc/policies/scheduled.py); on the unknown gain,
# certainty-equivalence adaptive control u = −k(b̂)x̂.
_target_: deepksoc.policies.scheduled.CESDRE.from_plant
fallback: frozen     # no stabilising solution at x̂_k: frozen (CE-LQR at the prior mean) | previous | error
discount: null       # null: the held coordinates split off (the affine formulation); γ: discounted
iterations: ${riccati.iterations}   # the Riccati solve's (conf/riccati/default.yaml)
rtol: ${riccati.rtol}
