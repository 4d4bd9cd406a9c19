# Bilinear DMD: Ψ⁺ = AΨ + Σ_j (b_j + N_jΨ) u_j on the DMD's dictionary, fitted in closed form by
# python -m deepksoc.fit model=bilinear_dmd (regressors [Ψ; u; Ψ⊗u], deepksoc/models/bilinear.py).
defaults:
  - dmd
  - _self_
_target_: deepksoc.models.BilinearDMDFit
