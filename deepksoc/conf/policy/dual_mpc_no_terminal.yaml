# Dual MPC without a terminal cost (conf/policy/mpc_no_terminal.yaml's reason: Åström–Helmersson
# with b0 = 0 has no CE-LQR terminal), otherwise conf/policy/dual_mpc.yaml.
defaults:
  - dual_mpc
  - _self_
terminal: none
