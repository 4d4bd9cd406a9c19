# The bootstrap particle filter (deepksoc/pf.py) as the policy's filter, in closed-loop
# evaluation only (deepksoc.evaluate filter=pf): η_k is the mean and covariance of its
# particles. 2000 per seed: the Monte Carlo error of the mean is O(1/sqrt(M)); the cost, B x M
# particle-steps per step. The posterior yardstick (eval.posterior=pf) runs as many unless
# eval.particles says otherwise: this is their one home.
_target_: deepksoc.filters.PF
particles: 2000
