# Deep Koopman: Ψ(η) = [η, φ_θ(η), 1], φ_θ an MLP on the normalised η; A, B learned jointly.
kind: deep
latent_dim: 16
width: 64
depth: 2
activation: elu        # elu | tanh | relu | gelu | silu
constant: true
horizon: 30            # multi-step prediction horizon H (windows of H+1 steps)
discount: 0.97         # per-step weight γ^k of the prediction/latent losses
w_prediction: 1.0
w_latent: 0.1
w_stab: 1.0
stab_margin: 0.01      # δ: the stabilisability loss is zero when ρ(A_z − B_z K) < 1 − δ
riccati_iters: 30      # differentiable Riccati iterations giving K in that loss
lr: 3.0e-3
weight_decay: 0.0
init_from_dmd: true    # start the η-block of A, B from the closed-form DMD fit
