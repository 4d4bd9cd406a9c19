# python -m deepksoc.evaluate eval.model=data/models/dmd-....pt [+eval.models.other=PATH]
defaults:
  - evaluate_schema
  - system: paper
  - filter: ekf
  - eval: default
  - policy/mpc@mpc: default   # eval.policies=[...,mpc]
  - _self_
out_dir: null        # default: the Hydra run folder
compile: null       # true | false | auto; null: the library's choice
allow_system_mismatch: false   # evaluate models recorded for another system than `system` (warns)
hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
