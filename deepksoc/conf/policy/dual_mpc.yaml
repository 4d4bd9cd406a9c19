# Dual MPC (the field's current practice, Kouw et al.; Heirung et al.): the belief MPC plus a
# probing weight ρ on the information each stage's measurement brings (deepksoc/policies/mpc.py);
# ρ tuned on validation seeds where a benchmark runs it (benchmark.tuned).
defaults:
  - mpc
  - _self_
probing: 1.0   # compiled as the MPC: ρ is an input of its kernels, so one compilation serves every ρ a tuning tries
