# python -m deepksoc.simulate [system=...] [filter=ekf|ukf] [data=...] [data.n_traj=...] ...
defaults:
  - simulate_schema
  - system: paper
  - filter: ekf
  - data: paper
  - _self_

out: null      # null: data/<system>_<data>_N<n_traj>_T<horizon>_seed<seed>[_<filter>].npz (deepksoc.data.default_path)
compile: null   # fuse the filter step with torch.compile: true | false | auto; null: the library's choice

hydra:
  run:
    dir: outputs/simulate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
