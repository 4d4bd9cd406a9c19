# python -m deepksoc.train [experiment=paper_deep] [model.latent_dim=32] [trainer=gpu] ...
# sweeps: python -m deepksoc.train -m model.latent_dim=8,16,32 [hydra/launcher=joblib]
defaults:
  - train_schema
  - system: paper
  - data: many
  - model: deep
  - trainer: cpu
  - logger: tensorboard
  - design: paper
  - _self_
  - optional experiment: null

train:
  data_path: null      # a dataset file; null: the data group's dataset, generated once into data/
  seed: 0
  batch_size: 256
  val_fraction: 0.2    # fraction of trajectories held out (split by trajectory)
  segment: null        # cut long trajectories into segments of this many steps before the split
  stride: 1            # step between window starts
  resume: null         # a last.ckpt to continue from

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
