# Belief-space iLQG with the measurement's spread ½ Σ_i G_iᵀ V_ηη G_i in the backward pass
# (deepksoc/policies/belief_ilqg.py): receding horizon, warm starts, starts that probe.
_target_: deepksoc.policies.belief_ilqg.BeliefILQG.from_plant
horizon: 10            # planned steps
iterations: 3          # iLQG iterations per start and step
probes: [1.0]          # extra starts: the first input ± these natural units (u = 0 is stationary at b̂ = 0)
regularisation: 1.0e-6 # Q_uu lifted to this fraction of its scale where it is not positive definite
steps: [1.0, 0.3]      # the line search's step sizes
second_order: false   # true: DDP, the dynamics' curvature V_x·g_zz too (the bilinear b̂u that carries the dual effect on Åström–Helmersson)
compile: auto          # the model's filter steps fused by torch.compile: true | false | auto (where the system unrolls, from 64 beliefs a call)
difference: 1.0e-5     # central differences' step, relative to each coordinate
run_horizon: ${eval.horizon}   # the plan's last stage is the run's terminal where it reaches it
