# Lightning callbacks, each built by _target_; add one with +callbacks.NAME={_target_: ...}.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: null        # null: <run folder>/checkpoints
  filename: best
  monitor: val/multistep
  mode: min
  save_last: true
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
closed_loop:           # the design of the current encoder run with the real filter (deepksoc/pipeline/validation.py): val/realised_cost, val/diverged, val/design_gap
  _target_: deepksoc.pipeline.validation.ClosedLoopValidation
  every_n_epochs: 1    # 0: never
  n_seeds: 20          # validation seeds seed .. seed + n_seeds - 1, apart from the evaluation's (eval.seed: 10000)
  seed: 50000
  horizon: 1000        # steps of each closed loop
  x0: zero             # the true initial state, as eval.x0
  divergence_bound: null    # a seed whose state or estimate passes ±this diverged; null: the evaluation's (conf/eval/default.yaml)
  diverged_cost: 1.0e4      # what a diverged seed (or every seed of a failed design) counts at in val/realised_cost
