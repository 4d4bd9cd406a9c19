# The stationary Riccati solve every scheduled gain runs at each step (deepksoc/design/batched.py):
# the lifted SDRE and iLQR read-outs (design.sdre), ce_sdre and its full-information form
# (conf/policy/): their one home, interpolated by each.
iterations: 60       # structured-doubling iterations at most
rtol: 1.0e-12        # their relative change at convergence
