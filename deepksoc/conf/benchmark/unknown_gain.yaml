# Today's drifting-gain integrator (docs/scheduling.md), Q = diag(1, 0), 200 steps, predictor timing.
name: unknown_gain
description: the drifting-gain integrator, Q = diag(1, 0), 200 steps
system: unknown_gain
eval: unknown_gain
cost: unknown_gain
data: unknown_gain
timing: predicted
policies:
  ce_lqr: ce_lqr          # the fixed CE-LQR gain at the prior mean b = 1
  ce_sdre: ce_sdre
  cautious: cautious
  mpc: mpc
  belief_ilqg: belief_ilqg_ddp  # iLQG on the stochastic belief dynamics (on the planners' seeds), as DDP: chosen on validation seeds (docs/benchmarks.md)
  full_information: full_information_sdre   # knows b
train:                    # its deep models' closed-loop validation on 200 seeds: with 20 the eKF's deep bilinear SDRE was chosen with a one-in-170 failure (mean 5.34 against 0.784 on the 1000 evaluation seeds, docs/benchmarks.md)
  callbacks:
    closed_loop:
      n_seeds: 200
