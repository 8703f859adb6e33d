# One GPU per sweep job on a SLURM cluster (hydra-submitit-launcher):
#   python -m pico_lab -m hydra/launcher=slurm_gpu hydra.launcher.partition=gpu trainer=gpu ...
defaults:
  - submitit_slurm

timeout_min: 720
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 48
nodes: 1
array_parallelism: 32
