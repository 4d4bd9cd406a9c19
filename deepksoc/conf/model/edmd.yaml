# Extended DMD: the linear DMD on a fixed polynomial dictionary Ψ = [η, every product ηᵢηⱼ, 1] (poly2), fitted in
# closed form by python -m deepksoc.fit model=edmd: the baseline a learned encoder must beat where [η; 1] is not enough.
defaults:
  - dmd
  - _self_
observables: [poly2]
