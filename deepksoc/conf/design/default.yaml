# The read-out's own settings (the cost it minimises is the cost node, conf/cost/).
discount: null       # null: affine handling of the constant; γ in (0, 1]: discounted Riccati
readout: lqr         # lqr | sdre | ilqr | finite_horizon: the node below whose _target_ (a read-out class) designs it
lqr:                 # the stationary gain K_Ψ (a bilinear model's at its frozen point)
  _target_: deepksoc.policies.lifted.SOCLQR
sdre:                # the Riccati equation solved at every step for (A, B(Ψ_k)) (also ilqr's terminal cost)
  _target_: deepksoc.policies.scheduled.SDRE
  fallback: frozen   # where (A, B(Ψ_k)) has no stabilising solution: frozen | previous | error
  iterations: ${riccati.iterations}   # the Riccati solve's (conf/riccati/default.yaml)
  rtol: ${riccati.rtol}
ilqr:
  _target_: deepksoc.policies.scheduled.ILQR
  horizon: 10        # H steps planned on the lifted model
  iterations: 2      # linearise-and-solve passes per step, from the previous plan shifted
finite_horizon:
  _target_: deepksoc.policies.lifted.FiniteHorizon
  horizon: 50        # T: the problem's horizon (a run longer than T is refused)
  terminal_Q: null   # Q_f of x_TᵀQ_f x_T + w·tr(Q_f Σ_T); null: the cost's terminal_Q (its Q where it has none)
check:               # after every design: the policy's CE rollout against the lifted model's prediction (deepksoc/design_check.py)
  horizon: 50        # steps of both rollouts
  beliefs: 64        # drawn (seeded) from the model's dataset; the system's prior where it is not at hand
  max_gap: 0.25      # (rollout − predicted) / |predicted| above this warns (a cheaper rollout does not)
strict: false        # true: refuse a design whose gap is above check.max_gap
