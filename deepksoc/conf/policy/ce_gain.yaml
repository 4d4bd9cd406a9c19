# Certainty equivalence on the unknown-gain integrator, u = −ŷ/b̂ (Åström–Helmersson's CE law),
# bounded: it is unbounded as b̂ → 0 (deepksoc/dual_laws.py).
_target_: deepksoc.dual_laws.CertaintyEquivalentGain.from_plant
limit: 10.0
