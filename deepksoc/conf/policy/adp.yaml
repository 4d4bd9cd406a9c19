# Fitted value iteration in belief space (deepksoc/policies/adp.py): V_s(b) = θ_sᵀφ(b) per steps to
# go, fitted to backups through the lookahead's branches at beliefs visited by closed loops of
# random inputs (in the belief's natural units) and, after the first round, of the fit's own
# policy; the policy is the one-step lookahead on the fit.
_target_: deepksoc.policies.adp.ADP.from_plant
features: monomials    # the feature map: a node of feature_maps
feature_maps:          # FeatureMaps: Monomials (nothing specific of any system) | LiftedQuadratic | BeliefGrid
  monomials:
    _target_: deepksoc.policies.adp.Monomials
    degree: 2
explore:
  scales: [0.3, 1.0, 3.0]   # the random inputs' standard deviations, natural units
  runs: 300                 # closed loops per scale (and per later round)
  seed: 50000               # their seeds: apart from the evaluation's and the validation's
  steps: 100                # a stationary problem's runs' length (a finite horizon's is its own)
  around: zero              # zero | greedy: the inputs added to the one-step lookahead on the stage cost (unstable plants)
rounds: 4              # fits in all: each after the first adds the previous fit's own closed loops' beliefs
                       # (monomials on Åström–Helmersson b0 = 0.5, 300 seeds, five exploration seeds: 2 rounds
                       # 1.9–3.8 with the UKF, a lottery; 4 rounds 1.46–1.80; docs/dual-control.md)
spread: 3              # beliefs moved across the features' range per visited one (FeatureMap.spread)
ridge: 1.0e-6          # the least squares' penalty (a grid's smoothness; scaled features' size)
iterations: 200        # a stationary problem's value-iteration sweeps
lookahead:             # the policy's, and the backups' (conf/policy/lookahead.yaml's meaning)
  depth: 1
  nodes: 9
  input_max: 12.0
  input_units: natural
  inputs: 41
  inner_inputs: 11
  refine: 6
  discount: 1.0
horizon: ${eval.horizon}   # null: a discounted stationary problem (lookahead.discount < 1)
value_file: null       # a saved fit (python: deepksoc.policies.adp.save) to load instead of fitting
checkpoint: null       # a file the fitted rows are kept in as they are made, where a killed fit resumes (pipeline.Problem.fit_value sets it)
