# python -m deepksoc.design model_path=data/models/....pt [cost=reference] [cost.uncertainty_weight=2]
defaults:
  - design_schema
  - system: paper
  - cost: paper
  - design: default
  - _self_
model_path: ???
out: null            # default: <model stem>.gain.pt beside the model
allow_system_mismatch: false   # design for a model recorded for another system than `system` (warns)
hydra:
  run:
    dir: outputs/design/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
