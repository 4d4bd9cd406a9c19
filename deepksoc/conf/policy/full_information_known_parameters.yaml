# The full-information floor of the unknown-gain integrators (with or without the pole unknown):
# the scalar LQR law at the true (a, b), u = −abP/(R + b²P)·y (deepksoc/policies/dual_laws.py).
_target_: deepksoc.policies.dual_laws.KnownParameters.from_plant
