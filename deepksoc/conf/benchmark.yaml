# python -m deepksoc.benchmark benchmark=<problem> [benchmark.controllers=[ce_lqr,dual_ah,dp]] [benchmark.n_seeds=1000]
# python -m deepksoc.benchmark -m benchmark=astrom_helmersson_b00,astrom_helmersson_b05,...   (joblib launcher: hydra/launcher=local_parallel)
# Every problem is a conf/benchmark/<name>.yaml; the settings below are every problem's unless it sets its own.
defaults:
  - benchmark_schema
  - _self_
  - benchmark: astrom_helmersson_b05
benchmark:
  filters: [ekf, ukf]       # both Gaussian filters (conf/filter/)
  n_seeds: 1000
  mpc_seeds: 100            # the MPC on the first 100 of them
  val_seeds: 50             # validation seeds of SOC-LQR's w tuning (others than the evaluation's)
  weights: [0.25, 0.5, 1.0, 2.0, 4.0]   # the uncertainty weights w tried
  deep_epochs: 70           # at most: each deep model ends when its monitored metric stops improving (deep_callbacks)
  deep_callbacks: closed_loop_best   # conf/callbacks/: the checkpoint and early stopping on the closed-loop validation
  train: {}                 # settings of every deep model's training (nested keys of conf/train.yaml), the problem's own
  search_epochs: 12
  search:                   # settings of both policy searches (nested keys of conf/search.yaml)
    search:
      base: ${benchmark.policies.ce_lqr}   # each starts at the problem's CE controller, kept unless clearly beaten on validation
      val_seeds: 500
  floor: null               # a known floor of the realised cost (reported as the excess over it)
  controllers: []           # a subset to run; empty: every controller that applies
  policies: {}              # controller name -> conf/policy option, the problem's own
  tuned:                    # controller name -> {one setting of its policy: the values tried on the validation seeds}, where the problem has it
    dual_mpc: {probing: [0.3, 1.0, 3.0, 10.0]}   # ρ of the information gain
    lookahead_lifted: {nodes: [1, 9]}   # the branch at the predicted measurement alone, or the expectation over it (docs/dual-control.md)
  lookahead: lookahead      # the conf/policy option lookahead_lifted is built from (its candidates, nodes, depth)
  lookahead_design: soc_lqr_dmd   # the SOC design whose lifted value is lookahead_lifted's tail (a finite-horizon one's: its value per steps to go)
out_dir: null               # default: outputs/benchmark/<benchmark.name>
threads: 1                  # torch's intra-op threads (null: one per core)
workers: auto               # processes running the controllers' jobs side by side (deepksoc.benchmark.jobs): auto = as many as the cores hold (threads each); 1 in a -m sweep (its launcher runs the problems side by side); a count
compose_cache: .compose     # the steps' composed configs kept in this folder across runs (relative: beside the problems' folders; 0.1–0.3 s each afresh, a rerun composes ~40 a problem); null: per process
hydra:
  run:
    dir: outputs/benchmark/.runs/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/benchmark/.multirun/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
