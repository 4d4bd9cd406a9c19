# python -m deepksoc.design model_path=data/models/....pt [cost=reference] [cost.uncertainty_weight=2]
defaults:
  - design_schema
  - system: null       # null: the system the input file records (a dataset, model or checkpoint); system=<name> to name one
  - cost: paper
  - riccati: default   # the Riccati solve of the scheduled gains (conf/riccati/)
  - design: default
  - _self_
model_path: ???
out: null            # default: <model stem>.gain.pt beside the model
overwrite: false     # replace a gain file at out= designed otherwise (else refused)
threads: 1           # torch's intra-op threads for this step; null: one per core (measured: docs/speed.md)
allow_system_mismatch: false   # design for a model recorded for another system than `system` (warns)
hydra:
  callbacks:   # a -m run writes <sweep dir>/sweep_summary.csv: each job's overrides, value, metrics, checkpoint
    sweep_summary:
      _target_: deepksoc.pipeline.sweeps.SweepSummary
  run:
    dir: outputs/design/${now:%Y-%m-%d_%H-%M-%S}
  sweep:   # every -m run of this step under its own root
    dir: outputs/design/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
