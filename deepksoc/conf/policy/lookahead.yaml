# The scenario-tree lookahead (deepksoc/policies/lookahead.py): at each step the measurement is
# branched at the Gauss–Hermite nodes of the filter's own predictive distribution, the exact
# filter update runs on every branch, the branches' beliefs valued by a tail value; the input
# searched over a grid in the belief's natural units, then refined.
_target_: deepksoc.policies.lookahead.Lookahead.from_plant
value:                 # the tail: NoValue | LiftedValue (model, gain: the SOC design's Riccati solution) | an adp fit
  _target_: deepksoc.policies.lookahead.NoValue
depth: 1               # steps of branching (1 or 2)
nodes: 9               # Gauss–Hermite nodes per measurement coordinate
input_max: 12.0        # candidates on ±input_max natural units per input (Åström–Helmersson's ν = u√P at b̂ = 0)
input_units: natural   # natural | absolute
inputs: 41             # candidates per input (odd: 0 is one), denser near 0
inner_inputs: 11       # at depth 2, the second step's candidates
refine: 6              # golden-section steps around the grid's best
inner_refine: 0        # ... and around the second step's best at depth 2
discount: 1.0          # γ of the tail
horizon: ${eval.horizon}   # the run's length: the last step values the terminal cost exactly
