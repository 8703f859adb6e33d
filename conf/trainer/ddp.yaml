defaults:
  - cpu
  - _self_

accelerator: auto
devices: 2
strategy: ddp          # gloo on CPU, nccl on GPUs (Lightning picks)
# Our datamodules shard themselves (pico_lab.data.sampling): test sets are split without the
# padding Lightning's DistributedSampler adds, so metrics equal a single-process run's.
use_distributed_sampler: false
