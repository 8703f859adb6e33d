# @package _global_
# The method comparison (+experiment=baselines: the same methods, seeds, table and claims) at each method's official
# schedule and budget on one GPU:
#   python -m pico_lab +experiment=baselines_official_gpu
# protocol=official_budget: protocol=official (conf/protocol/official/<model>.yaml) plus the method's budget
# (conf/protocol/official_budget/<model>.yaml: Dinomaly, PiCo, INP-Former 10,000 iterations of 16 images; RD++ 240
# and MSFlow 100 epochs; PatchCore one pass); trainer=gpu with precision=auto (bf16 on compute capability >= 8.0).
# 6 methods x 3 seeds ≈ 240,000 training steps (an epoch of the small set is 144 steps): hours on one GPU.
# scripts/gpu/run.sh runs it inside a short lease instead (one seed, steps capped to fit, each cap written down):
# docs/gpu.md.
defaults:
  - baselines                      # methods, seeds, table and claims of the comparison
  - _self_
  - override /protocol: official_budget
  - override /trainer: gpu

experiment_name: baselines_official_gpu
trainer:
  max_epochs: ${official_budget.max_epochs}
  max_steps: ${official_budget.max_steps}
  deterministic: warn      # GPU: deterministic kernels where CUDA has them, a warning (not an error) where not
data:
  num_workers: 8           # loading, not what is computed (not compared by reuse / resume)
  pin_memory: true
