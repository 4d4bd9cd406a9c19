# python -m deepksoc.fit data_path=data/....npz [model.observables=[elu]] [model.ridge=1e-6] [out=...]
defaults:
  - fit_schema
  - system: null       # null: the system the input file records (a dataset, model or checkpoint); system=<name> to name one
  - model: dmd
  - _self_
data_path: ???
out: null            # default: data/models/<the model's settings>-<dataset stem>.pt
overwrite: false     # replace an existing model file fitted with other settings
threads: 1           # torch's intra-op threads for this step; null: one per core (measured: docs/speed.md)
allow_system_mismatch: false   # fit a dataset recorded for another system than `system` (warns)
hydra:
  callbacks:   # a -m run writes <sweep dir>/sweep_summary.csv: each job's overrides, value, metrics, checkpoint
    sweep_summary:
      _target_: deepksoc.pipeline.sweeps.SweepSummary
  run:
    dir: outputs/fit/${now:%Y-%m-%d_%H-%M-%S}
  sweep:   # every -m run of this step under its own root
    dir: outputs/fit/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
