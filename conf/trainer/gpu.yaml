defaults:
  - cpu
  - _self_

accelerator: gpu
devices: 1
# precision: the run's `precision=` (auto: bf16-mixed on a GPU of compute capability >= 8.0, else 32)
