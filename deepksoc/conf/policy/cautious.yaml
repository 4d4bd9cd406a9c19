# Cautious control on the unknown-gain integrator, u = −b̂ŷ/(b̂² + P): the one-step optimum
# (deepksoc/policies/dual_laws.py).
_target_: deepksoc.policies.dual_laws.Cautious.from_plant
