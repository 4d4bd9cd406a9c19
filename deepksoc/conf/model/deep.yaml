# Deep Koopman: Ψ(η) = [η, φ_θ(η), 1], φ_θ an MLP on the normalised η; A, B learned jointly.
# python -m deepksoc.train builds it with the plant's dimensions and the data's η statistics.
_target_: deepksoc.models.lightning_module.KoopmanModule
latent_dim: 16
width: 64
depth: 2
activation: elu        # elu | tanh | relu | gelu | silu
constant: true
bilinear: false        # true: learn N beside A and B, Ψ⁺ = AΨ + Σ_j (b_j + N_jΨ) u_j (docs/scheduling.md)
horizon: 30            # multi-step prediction horizon H (windows of H+1 steps)
discount: 0.97         # per-step weight γ^k of the prediction/latent losses
w_prediction: 1.0
w_latent: 0.1
w_stab: 1.0
stab_margin: 0.01      # δ: the stabilisability loss is zero when ρ(A_z − B_z K) < 1 − δ
riccati_iters: 30      # differentiable Riccati iterations giving K in that loss
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 3.0e-3
  weight_decay: 0.0
scheduler:
  _target_: torch.optim.lr_scheduler.CosineAnnealingLR
  _partial_: true
  T_max: ${trainer.max_epochs}
