# @package filter
# The paper's predictor form: u_k from η_k of (x_{k|k-1}, Σ_{k|k-1}), decided before y_k arrives.
timing: predicted
