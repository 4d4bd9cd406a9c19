# Linear DMD (eq. 19): Ψ = [η, extra observables..., 1], fitted in closed form by python -m deepksoc.fit.
_target_: deepksoc.models.DMDFit
observables: []      # extra dictionary functions after η: elu, elu_neg, square, poly2
constant: true       # the paper's Ψ = [η; 1]
ridge: 0.0           # Tikhonov weight on [A B] (scaled coordinates); 0 is plain least squares
scale: true          # scale features to unit RMS before solving (conditioning only)
