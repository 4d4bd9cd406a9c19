# Belief-space MPC (deepksoc.policies.mpc.BeliefMPC) on the wide-sense cost along the running filter's
# certainty-equivalence dynamics: python -m deepksoc.evaluate eval.policies=[ce_lqr,mpc] policy.mpc.horizon=20
# (the system, the filter and the cost (Q, R, w) come from the evaluation)
_target_: deepksoc.policies.mpc.BeliefMPC
horizon: 20            # H, planned steps
iterations: 20         # optimiser steps per closed-loop step (fixed budget)
optimizer:             # any torch.optim class, given the plan as its one parameter
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.05
terminal: ce_lqr       # ce_lqr: x̂ᵀPx̂ + w·tr(PΣ) | lifted: a lifted model's LQR cost-to-go | none
model: null            # the lifted model file of terminal=lifted
terminal_steps: 200    # lifted terminal: steps of its closed-loop tail
starts: [warm, ce_lqr, zero]   # initialisations optimised side by side (warm: last plan shifted)
random_starts: 0       # more starts: the warm start + N(0, random_scale²) noise
random_scale: 0.1
u_min: null            # optional input bounds
u_max: null
seed: 0                # the random starts' generator, reseeded at each run
compile: true          # the objective and its gradient fused by torch.compile (a first compile 50–110 s a batch shape here, one shape a run, kept in inductor's disk cache; a later process traces it again in about 5–20 s); auto: the same, falling back to eager with a warning; false: eager autograd (docs/speed.md)
