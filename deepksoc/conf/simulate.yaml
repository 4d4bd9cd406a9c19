# python -m deepksoc.simulate [system=...] [data=...] [data.n_traj=...] ...
defaults:
  - simulate_schema
  - system: paper
  - data: paper
  - _self_

out: data/${system.name}_${data.name}_N${data.n_traj}_T${data.horizon}_seed${data.seed}.npz
compile: null   # fuse the filter step with torch.compile: true | false | auto; null: the library's choice

hydra:
  run:
    dir: outputs/simulate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
