# Dual MPC without a terminal cost, eager: conf/policy/mpc_no_terminal_eager.yaml's reason (a first
# compile on the unknown pole and gain costs more than the benchmark's eager runs), otherwise
# conf/policy/dual_mpc_no_terminal.yaml.
defaults:
  - dual_mpc_no_terminal
  - _self_
compile: false
