n_seeds: 200
horizon: 1000
seed: 10000          # evaluation seeds are seed .. seed + n_seeds - 1 (tuning uses others)
truncation: null     # Mahalanobis bound of the truncated Gaussians (§IV), null: plain Gaussian
x0: zero             # true initial state: zero (the authors' closed loop) or prior
policies: [ce_lqr, full_information]   # the nodes of `policy` to build; add zero for u = 0, mpc
model: null          # lifted model file (gain beside it) -> the policy "soc_lqr"
models: {}           # more SOC-LQR policies: +eval.models.NAME=PATH
redesign: false      # true: redesign every SOC-LQR policy for this run's cost (a sweep over cost.uncertainty_weight)
progress: null       # progress bars; null: on a terminal only
allow_filter_mismatch: false   # run models made with another filter than `filter` (warns)
posterior: none      # pf: a bootstrap particle filter on the same measurements (posterior_error, posterior_trace)
particles: null      # particles per seed of eval.posterior=pf; null: the particle filter's own (conf/filter/pf.yaml)
divergence_bound: 1.0e6   # a seed whose true state or estimate passes ±this counts as diverged (as a non-finite one); null: only non-finite
kernel_cache: null     # a directory: compiled closed-loop kernels kept there as packages, built once (about a minute each), loaded by later runs in milliseconds (docs/speed.md); null: compiled per process
figures: false         # true: also fig3.png and fig4.png (the paper's Fig. 3 and 4, first seed; matplotlib, about a second)
