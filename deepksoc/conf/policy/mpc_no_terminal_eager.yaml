# The belief MPC without a terminal cost, eager (no torch.compile): on the unknown pole and gain the
# first compile of its objective ran past 30 min on the 2-core build machine beside other jobs;
# eager, 4 seeds x 50 steps take 10 s there (batched over seeds).
defaults:
  - mpc_no_terminal
  - _self_
compile: false
