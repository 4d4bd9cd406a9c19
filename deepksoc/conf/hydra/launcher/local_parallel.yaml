# Sweep jobs in parallel on this machine (hydra-joblib-launcher):
#   python -m deepksoc.train -m hydra/launcher=local_parallel model.latent_dim=8,16,32
defaults:
  - joblib
n_jobs: 2          # one per core on the 2-core build machine
backend: loky
