# Belief iLQG (conf/policy/belief_ilqg.yaml) as DDP: the dynamics' curvature V_x·g_zz in the
# Q-function, where the bilinear b̂·u carries the value of learning a gain, and Q_uu's negative
# curvature flipped (regularisation 1: its smallest eigenvalue lifted to its largest magnitude;
# one input: |Q_uu|), without which the concave model's steps run away. On the drifting gain it
# keeps probing where b̂ reaches 0 (docs/benchmarks.md); on Åström–Helmersson it over-probes.
defaults:
  - belief_ilqg
  - _self_
second_order: true
regularisation: 1.0
