# lightning.Trainer, built by _target_ with the logger and callbacks: any Trainer argument can be
# set here or overridden (+trainer.NAME=VALUE for one not listed). Lightning's own defaults are
# not restated: it warns about every limit_*_batches given, even at its default.
_target_: lightning.Trainer
accelerator: cpu
devices: 1
strategy: auto
precision: 64-true     # 32-true trains float32 parameters (faster); design reads them in float64
max_epochs: 10         # about 3 minutes on data=many on a 2-core CPU; each epoch logs its time
deterministic: true
enable_progress_bar: null   # null: on a terminal only
enable_model_summary: false   # the run's log line names the model and its parameter count
log_every_n_steps: 10
gradient_clip_val: 1.0
