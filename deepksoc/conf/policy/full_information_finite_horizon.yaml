# The full-information floor of a finite-horizon problem: the time-varying LQR gains on x_k.
_target_: deepksoc.policies.FiniteHorizonLQR.from_plant
horizon: ${eval.horizon}
on_true_state: true
