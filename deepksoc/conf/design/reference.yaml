# The authors' code (docs/paper-notes.md): identity on vech(L) only -> minimises tr Σ + uᵀRu, ignores the state.
name: reference
weighting: reference
Q: identity
R: identity
uncertainty_weight: 1.0
discount: null
