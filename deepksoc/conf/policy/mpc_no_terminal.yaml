# The belief MPC without a terminal cost (conf/policy/mpc.yaml otherwise): for problems where the
# CE-LQR terminal does not exist (Åström–Helmersson with b0 = 0: no input authority at the prior).
defaults:
  - mpc
  - _self_
terminal: none
