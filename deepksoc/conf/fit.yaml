# python -m deepksoc.fit data_path=data/....npz [model.observables=[elu]] [model.ridge=1e-6] [out=...]
defaults:
  - fit_schema
  - system: paper
  - model: dmd
  - _self_
data_path: ???
out: null            # default: data/models/<the model's settings>-<dataset stem>.pt
overwrite: false     # replace an existing model file fitted with other settings
allow_system_mismatch: false   # fit a dataset recorded for another system than `system` (warns)
hydra:
  run:
    dir: outputs/fit/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
