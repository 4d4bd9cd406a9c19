# Certainty equivalence over the evaluation's finite horizon: u_k = −K_k x̂_k, the time-varying LQR
# gains with the cost's terminal weight (deepksoc/policies.py, FiniteHorizonLQR).
_target_: deepksoc.policies.FiniteHorizonLQR.from_plant
horizon: ${eval.horizon}
on_true_state: false
