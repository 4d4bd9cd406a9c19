# The optimal ceiling of the unknown-gain integrator (Åström–Helmersson) up to the grid: backward
# recursion in η = ŷ/σ, β = b̂/√P over the evaluation's horizon (deepksoc/policies/belief_dp.py).
# Resolution measured in docs/benchmarks.md: 61 × 61 moves the value per step by < 0.01 from 31 × 31.
_target_: deepksoc.policies.belief_dp.AstromHelmerssonDP.from_plant
horizon: ${eval.horizon}
eta_max: 20.0        # |η⁺| beyond it is clamped (the value is read at the edge)
beta_max: 30.0       # β = 30: b known to 3%; beyond, the value no longer changes
eta_nodes: 61
beta_nodes: 61
input_max: 12.0      # |ν| searched; Åström–Helmersson's law stays below 0.5|η| + 1.2
inputs: 97           # the backups' input grid (step 0.25), then ...
refine: 30           # ... golden-section steps around its best (the bracket shrinks 0.618× a step)
quadrature: 16       # Gauss–Hermite nodes over the innovation
