# Åström–Helmersson's problem with the prior mean b0 = 0.5 of the gain (conf/system/astrom_helmersson.yaml).
defaults:
  - astrom_helmersson
  - _self_
name: astrom_helmersson_b05
initial_mean: [0.0, 0.5]
