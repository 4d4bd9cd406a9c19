# python -m deepksoc.evaluate eval.model=data/models/dmd-....pt [+eval.models.other=PATH]
# Every built-in policy is a node of `policy` (conf/policy/<name>.yaml, e.g. policy.mpc.horizon=10);
# eval.policies chooses which run.
defaults:
  - evaluate_schema
  - system: null       # null: the system the input file records (a dataset, model or checkpoint); system=<name> to name one
  - filter: ekf
  - timing: predicted   # predicted | current: the belief a decision reads (conf/timing/)
  - cost: paper
  - riccati: default   # the Riccati solve of the scheduled gains (conf/riccati/)
  - eval: default
  - policy@policy.ce_lqr: ce_lqr
  - policy@policy.ce_sdre: ce_sdre
  - policy@policy.full_information: full_information
  - policy@policy.zero: zero
  - policy@policy.mpc: mpc
  - _self_
out_dir: null        # default: the Hydra run folder
compile: null       # true | false | auto; null: the library's choice
overwrite: false     # replace a folder that holds another configuration's evaluation (else refused)
threads: 1           # torch's intra-op threads for this step; null: one per core (measured: docs/speed.md)
allow_system_mismatch: false   # evaluate models recorded for another system than `system` (warns)
hydra:
  callbacks:   # a -m run writes <sweep dir>/sweep_summary.csv: each job's overrides, value, metrics, checkpoint
    sweep_summary:
      _target_: deepksoc.pipeline.sweeps.SweepSummary
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:   # every -m run of this step under its own root
    dir: outputs/evaluate/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
