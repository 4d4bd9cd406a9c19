# The belief MPC without a terminal cost, eager (no torch.compile): on the unknown pole and gain a
# first compile of its objective takes 163 s a batch shape on the 2-core build machine, where the
# benchmark's 100 seeds x 50 steps run in 32 s eager (13 s compiled from inductor's cache):
# python scripts/bench_mpc.py --problem astrom_helmersson_ab_b05 --seeds 100 --horizon 50 --cold
defaults:
  - mpc_no_terminal
  - _self_
compile: false
