# conf/system/astrom_helmersson_ab.yaml with the prior mean b0 = 0.5 of the gain.
defaults:
  - astrom_helmersson_ab
  - _self_
name: astrom_helmersson_ab_b05
initial_mean: [0.0, 1.0, 0.5]
