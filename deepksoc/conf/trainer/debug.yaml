# A few batches of everything: smoke tests.
defaults:
  - cpu
  - _self_
max_epochs: 1
fast_dev_run: 2
enable_progress_bar: false
