# Direct policy search, affine belief feedback u = -(G eta + g), started at the CE-LQR gain.
_target_: deepksoc.search.module.PolicySearchModule
policy: affine
width: 0             # (the MLP's; unused here)
depth: 0
lr: 0.003            # Adam
