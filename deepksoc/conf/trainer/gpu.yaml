# One or several GPUs (DDP when devices > 1); everything else as on the CPU.
defaults:
  - cpu
  - _self_
accelerator: gpu
devices: 1
strategy: auto
deterministic: false
