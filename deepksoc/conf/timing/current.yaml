# @package filter
# Current-estimate form (standard LQG, Åström–Helmersson): measure y_k, update, then decide
# u_k from η_k of (x_{k|k}, Σ_{k|k}); y_{k+1} is measured under the input u_k that was applied.
timing: current
