# The full-information floor where the best gain depends on the state (the unknown-gain
# integrators: the law that knows b), the CE-SDRE gain at the true state (deepksoc/policies/scheduled.py):
# ce_sdre's settings but for its fallback.
defaults:
  - ce_sdre
  - _self_
_target_: deepksoc.policies.scheduled.FullInformationSDRE.from_plant
fallback: previous   # no stabilising solution at x_k (b = 0 exactly): the previous step's gain
