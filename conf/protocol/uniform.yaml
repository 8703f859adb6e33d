# @package _global_
# The paper's standardised protocol (§4.1): AdamW and cosine decay, one schedule for every method.
protocol_name: uniform
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
  betas: [0.9, 0.999]
  weight_decay: 1.0e-4
scheduler:
  _target_: pico_lab.models.schedules.warm_cosine
  _partial_: true
  total_steps: null      # null: the trainer's step budget (max_steps, or epochs x batches)
  warmup_fraction: 0.0
  final_ratio: 0.1
module:
  gradient_clip_norm: null
