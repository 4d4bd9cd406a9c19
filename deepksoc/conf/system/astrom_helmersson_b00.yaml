# Åström–Helmersson's problem with the prior mean b0 = 0.0 of the gain (conf/system/astrom_helmersson.yaml).
defaults:
  - astrom_helmersson
  - _self_
name: astrom_helmersson_b00
initial_mean: [0.0, 0.0]
