# python -m deepksoc.evaluate eval.model=data/models/dmd-....pt [+eval.models.other=PATH]
# Every built-in policy is a node of `policy` (conf/policy/<name>.yaml, e.g. policy.mpc.horizon=10);
# eval.policies chooses which run.
defaults:
  - evaluate_schema
  - system: paper
  - filter: ekf
  - cost: paper
  - eval: default
  - policy@policy.ce_lqr: ce_lqr
  - policy@policy.full_information: full_information
  - policy@policy.zero: zero
  - policy@policy.mpc: mpc
  - _self_
out_dir: null        # default: the Hydra run folder
compile: null       # true | false | auto; null: the library's choice
allow_system_mismatch: false   # evaluate models recorded for another system than `system` (warns)
hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
