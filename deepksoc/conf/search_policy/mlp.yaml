# Direct policy search, u = -(G eta + g) - MLP((eta - mean)/std), started at the CE-LQR gain
# (the MLP's last layer starts at zero).
_target_: deepksoc.search.module.PolicySearchModule
policy: mlp
width: 64
depth: 2
lr: 0.001            # Adam
