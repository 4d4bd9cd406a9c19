# Åström–Helmersson's approximate dual law (their eq. 5.1) on the unknown-gain integrator: the
# cautious input plus a probing term where b is least known (deepksoc/policies/dual_laws.py).
_target_: deepksoc.policies.dual_laws.AstromHelmerssonDual.from_plant
