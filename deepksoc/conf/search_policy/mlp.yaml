# Direct policy search, u = -(G eta + g) - MLP((eta - mean)/std), started at the CE-LQR gain
# (the MLP's last layer starts at zero).
_target_: deepksoc.search.module.PolicySearchModule
policy: mlp
width: 64
depth: 2
features: null       # the MLP's inputs: null is η; {_target_: deepksoc.policies.searched.RatioFeatures, coordinates: [1]} adds b̂/σ_b, log σ_b
lr: 0.001            # Adam
