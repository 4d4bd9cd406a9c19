# Certainty equivalence on the unknown-gain integrator, u = −ŷ/b̂ (Åström–Helmersson's CE law),
# bounded: it is unbounded as b̂ → 0 (deepksoc/policies/dual_laws.py).
_target_: deepksoc.policies.dual_laws.CertaintyEquivalentGain.from_plant
limit: 10.0
