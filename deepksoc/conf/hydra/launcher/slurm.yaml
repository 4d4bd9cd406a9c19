# Sweep jobs as SLURM jobs (hydra-submitit-launcher); set partition/account for your cluster:
#   python -m deepksoc.train -m hydra/launcher=slurm hydra.launcher.partition=gpu trainer=gpu model.latent_dim=8,16,32
defaults:
  - submitit_slurm
timeout_min: 60
cpus_per_task: 4
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 16
nodes: 1
partition: null
array_parallelism: 16
