# Passed to lightning.Trainer unchanged: any Trainer argument can be set here or overridden.
accelerator: cpu
devices: 1
strategy: auto
precision: 64-true     # the filter, the model and the design are in float64
max_epochs: 30
deterministic: true
enable_progress_bar: true
log_every_n_steps: 10
gradient_clip_val: 1.0
