# The bootstrap particle filter (deepksoc/pf.py) as the policy's filter, in closed-loop
# evaluation only (deepksoc.evaluate filter=pf): η_k is the mean and covariance of its
# particles. 2000 per seed, as the posterior yardstick's default (eval.particles): the Monte
# Carlo error of the mean is O(1/sqrt(M)); the cost, B x M particle-steps per step.
_target_: deepksoc.filters.PF
particles: 2000
