# Optuna (TPE) search on the validation multi-step error that python -m deepksoc.train returns:
#   python -m deepksoc.train -m hydra/sweeper=optuna_search [hydra.sweeper.n_trials=30]
defaults:
  - optuna
direction: minimize
study_name: deepksoc_deep_koopman
storage: null
n_trials: 20
n_jobs: 1
sampler:
  seed: 0
params:
  model.latent_dim: choice(8, 16, 32)
  model.width: choice(32, 64, 128)
  model.optimizer.lr: tag(log, interval(3e-4, 1e-2))
  model.w_latent: interval(0.0, 1.0)
