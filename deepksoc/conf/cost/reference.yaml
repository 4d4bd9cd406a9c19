# The authors' code (docs/paper-notes.md): w·I on vech(L) only -> the design minimises
# w·tr Σ + uᵀRu and ignores the state; the metrics still weigh the true state with Q and R.
_target_: deepksoc.costs.Cost
weighting: reference
Q: identity
R: identity
uncertainty_weight: 1.0
