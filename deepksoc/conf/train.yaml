# python -m deepksoc.train [experiment=paper_deep] [model.latent_dim=32] [trainer=gpu] ...
# sweeps: python -m deepksoc.train -m model.latent_dim=8,16,32 [hydra/launcher=local_parallel]
defaults:
  - train_schema
  - system: null       # null: the system the input file records (a dataset, model or checkpoint); system=<name> to name one
  - filter: ekf
  - timing: predicted   # predicted | current: the belief a decision reads (conf/timing/)
  - data: many
  - model: deep
  - datamodule: windows
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - cost: paper
  - riccati: default   # the Riccati solve of the scheduled gains (conf/riccati/)
  - design: default
  - _self_
  - optional experiment: null

train:
  data_path: null      # a dataset file; null: the data group's dataset, generated once into data/
  seed: 0              # weights, the train/validation split and the batch order
  init_from_dmd: true  # start the η-block of A, B from the closed-form DMD fit of the training windows
  resume: null         # a last.ckpt to continue from
  objective: val_multistep   # what the command returns to a sweeper (Optuna minimises it): val_multistep or val_realised_cost (the best checkpoint's controller on the closed-loop validation's seeds)

overwrite: false     # replace a run folder that holds another configuration's run (else refused)
threads: 1           # torch's intra-op threads for this step; null: one per core (measured: docs/speed.md)
allow_system_mismatch: false   # train on a dataset recorded for another system than `system` (warns)

hydra:
  callbacks:   # a -m run writes <sweep dir>/sweep_summary.csv: each job's overrides, value, metrics, checkpoint
    sweep_summary:
      _target_: deepksoc.pipeline.sweeps.SweepSummary
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:   # every -m run of this step under its own root: tensorboard --logdir outputs/train sees both
    dir: outputs/train/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
