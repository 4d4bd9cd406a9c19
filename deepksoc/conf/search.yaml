# python -m deepksoc.search [search_policy=affine|mlp] [filter=ekf|ukf] [system=paper|light_dark|unknown_gain]
# The run folder holds checkpoints/best.ckpt (lowest validation realised cost), last.ckpt and tb/;
# evaluate it with python -m deepksoc.evaluate +eval.models.search=<run>/checkpoints/best.ckpt
defaults:
  - search_schema
  - system: paper
  - filter: ekf
  - timing: predicted   # predicted | current: the belief a decision reads (conf/timing/)
  - cost: paper
  - search_policy: affine
  - trainer: cpu
  - logger: tensorboard
  - callbacks: search
  - _self_

search:
  n_seeds: 256           # closed loops per optimiser step
  window: 50             # steps with gradients per optimiser step (truncated backpropagation)
  burn_in: 50            # steps without gradients after each restart from the prior
  episode: 300           # steps before the batch restarts from the prior
  steps_per_epoch: 25    # optimiser steps between validations
  val_seeds: 64          # validation: realised cost on these seeds (evaluation uses eval.seed...)
  val_horizon: 1000
  val_seed: 5000
  seed: 0                # the training noise and restarts
  x0: zero               # true initial state, as eval.x0: zero or prior
  truncation: null       # Mahalanobis bound of the noise (the realised cost weighs by the cost node)
  cost_cap: 10000.0      # validation: a seed's realised cost counts at most this (a diverged seed: this)
  base: null             # a conf/policy option the policy adds its terms to and starts at (ce_gain: Åström–Helmersson's CE law); null: it starts at the CE-LQR gain
  resume: null           # a last.ckpt to continue from

trainer:
  max_epochs: 20         # 500 optimiser steps; each epoch logs its time
  gradient_clip_val: 10.0
  log_every_n_steps: 5
  num_sanity_val_steps: 0

overwrite: false     # replace a run folder that holds another configuration's run (else refused)
threads: 1           # torch's intra-op threads for this step; null: one per core (measured: docs/speed.md)
allow_system_mismatch: false

hydra:
  callbacks:   # a -m run writes <sweep dir>/sweep_summary.csv: each job's overrides, value, metrics, checkpoint
    sweep_summary:
      _target_: deepksoc.pipeline.sweeps.SweepSummary
  run:
    dir: outputs/search/${now:%Y-%m-%d_%H-%M-%S}
  sweep:   # every -m run of this step under its own root: tensorboard --logdir outputs/search sees both
    dir: outputs/search/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
