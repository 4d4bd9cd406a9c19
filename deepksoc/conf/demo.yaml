# make demo = python -m deepksoc.demo [demo.n_seeds=20] [demo.deep_epochs=0] ...
# The paper's method on its example (§IV): simulate -> fit DMD -> design -> train deep -> evaluate.
defaults:
  - demo_schema
  - _self_
demo:
  system: paper        # the paper's §IV plant (conf/system/paper.yaml)
  data: paper          # the authors' training data: one 10,000-step CE trajectory (conf/data/paper.yaml)
  n_seeds: null        # closed-loop evaluation seeds; null: the evaluation's (conf/eval/default.yaml: 200)
  horizon: null        # closed-loop steps per seed; null: the evaluation's (1000)
  out_dir: outputs/demo
  data_dir: data
  cost: paper          # the cost of every step: paper | reference (conf/cost/<name>.yaml)
  deep_epochs: 20      # 0 skips the deep Koopman model
  filters: [ekf, ukf]  # the whole pipeline once per filter (conf/filter/*.yaml)
  figures: true        # fig3.png and fig4.png of each filter's evaluation (the paper's Fig. 3 and 4)
  simulate: null       # settings of the CE data's simulate step (keys of conf/simulate.yaml, e.g. {data: {horizon: 600}})
  train:               # settings of the deep model's training (keys of conf/train.yaml)
    datamodule:
      segment: 100     # the authors' one 10,000-step trajectory cut into 100-step pieces: train/validation trajectories
hydra:
  run:
    dir: ${demo.out_dir}
  output_subdir: .hydra
  job:
    chdir: false
