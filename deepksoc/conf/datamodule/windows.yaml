# Multi-step training windows of H+1 steps, split into train/validation by trajectory.
_target_: deepksoc.data.windows.WindowDataModule
horizon: ${model.horizon}
batch_size: 256
val_fraction: 0.2      # fraction of trajectories held out
seed: ${train.seed}    # the split and the batch order of every epoch
segment: null          # cut long trajectories into segments of this many steps before the split
stride: 1              # step between window starts
num_workers: 0
batch_by: window       # window: batches of windows drawn one by one | trajectory: batches of whole trajectories (about batch_size windows), every state encoded once (training only; validation stays by window)
