# §IV of the paper: x+ = A x + B u + w, y = ELU(x1 + x2 + x3 - 3) + v.
_target_: deepksoc.systems.PaperSystem
name: paper
A: [[0.63, 0.54, 0.0], [0.74, 0.96, 0.68], [0.1, -0.86, 0.54]]
B: [[0.0], [1.0], [0.0]]
process_var: 0.2       # Σw = 0.2 I3 (a variance, as in the authors' code)
measurement_var: 0.2   # Σv = 0.2
initial_mean: [0.0, 0.0, 0.0]
initial_var: 1.0       # x0 ~ N(0, I3)
threshold: 3.0
