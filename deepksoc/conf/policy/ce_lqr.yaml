# Certainty-equivalence LQR: u = -K x̂ with the plant's LQR gain for the cost's Q, R.
_target_: deepksoc.policies.CELQR.from_plant
