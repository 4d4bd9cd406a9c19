# The discounted optimal ceiling of a one-state system over its belief (x̂, Σ), with the filter's
# own transition (deepksoc/policies/belief_dp.py); discount 0.98: an effective horizon of 50 steps.
_target_: deepksoc.policies.belief_dp.ScalarBeliefDP.from_plant
discount: 0.98
mean_max: 15.0
var_min: 1.0e-3
var_max: 30.0
mean_nodes: 81
var_nodes: 41
input_max: 6.0
inputs: 61
refine: 20
quadrature: 16
tol: 1.0e-6
max_iterations: 1500
