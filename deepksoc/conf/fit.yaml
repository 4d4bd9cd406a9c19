# python -m deepksoc.fit data_path=data/....npz [model.observables=[elu]] [out=...]
defaults:
  - fit_schema
  - model: dmd
  - _self_
data_path: ???
out: null            # default: data/models/<model.kind>-<dataset stem>.pt
hydra:
  run:
    dir: outputs/fit/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
