# python -m deepksoc.simulate [system=...] [filter=ekf|ukf] [data=...] [data.n_traj=...] ...
defaults:
  - simulate_schema
  - system: paper
  - filter: ekf
  - timing: predicted   # predicted | current: the belief a decision reads (conf/timing/)
  - data: paper
  - _self_

out: null      # null: data/<system>_<data>_N<n_traj>_T<horizon>_seed<seed>[_<filter>].npz (deepksoc.data.default_path)
compile: null   # fuse the filter step with torch.compile: true | false | auto; null: the library's choice
threads: 2           # torch's intra-op threads for this step; null: one per core (measured: docs/speed.md)

hydra:
  callbacks:   # a -m run writes <sweep dir>/sweep_summary.csv: each job's overrides, value, metrics, checkpoint
    sweep_summary:
      _target_: deepksoc.pipeline.sweeps.SweepSummary
  run:
    dir: outputs/simulate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:   # every -m run of this step under its own root
    dir: outputs/simulate/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
