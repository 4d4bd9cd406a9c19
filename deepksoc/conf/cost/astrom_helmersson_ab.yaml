# Åström–Helmersson's loss Σ y_k² on the state (y, a, b) of conf/system/astrom_helmersson_ab.yaml
# (conf/cost/astrom_helmersson.yaml's reasons for R).
defaults:
  - astrom_helmersson
  - _self_
Q: [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
