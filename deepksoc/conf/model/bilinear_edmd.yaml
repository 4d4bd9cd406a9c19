# The bilinear DMD (conf/model/bilinear_dmd.yaml) on the eDMD's polynomial dictionary (conf/model/edmd.yaml):
# Ψ⁺ = AΨ + Σ_j (b_j + N_jΨ) u_j with Ψ = [η, every product ηᵢηⱼ, 1]; python -m deepksoc.fit model=bilinear_edmd.
defaults:
  - edmd
  - _self_
_target_: deepksoc.models.BilinearDMDFit
