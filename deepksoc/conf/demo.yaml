# make demo = python -m deepksoc.demo [demo.n_seeds=20] [demo.deep_epochs=0] ...
# The paper's method on its example (§IV): simulate -> fit DMD -> design -> train deep -> evaluate.
defaults:
  - demo_schema
  - _self_
demo:
  n_seeds: 200         # closed-loop evaluation seeds
  horizon: 1000        # closed-loop steps per seed
  out_dir: outputs/demo
  data_dir: data
  cost: paper          # the cost of every step: paper | reference (conf/cost/<name>.yaml)
  deep_epochs: 20      # 0 skips the deep Koopman model
  filters: [ekf, ukf]  # the whole pipeline once per filter (conf/filter/*.yaml)
hydra:
  run:
    dir: ${demo.out_dir}
  output_subdir: .hydra
  job:
    chdir: false
