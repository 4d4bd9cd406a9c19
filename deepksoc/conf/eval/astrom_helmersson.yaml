# Åström–Helmersson's horizon of 50 steps, x0 drawn from the prior (b ~ N(b0, 1)); with b known
# the loss is 1 per step (the realised cost's (1/N) Σ y_k², k = 1 … N, floors at 1).
# python -m deepksoc.evaluate system=astrom_helmersson eval=astrom_helmersson cost=astrom_helmersson timing=current
defaults:
  - default
horizon: 50
x0: prior
n_seeds: 1000
