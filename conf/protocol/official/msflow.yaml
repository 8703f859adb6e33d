# cool-xuan/msflow default.py / train.py: Adam lr 1e-4 (default betas), gradient-norm clip 2, linear
# warm-up from 0.1 x lr over the first 12 % of training, x 0.33 at 70 % and 90 %.
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
scheduler:
  _target_: baselines.msflow.schedule.warmup_multistep
  _partial_: true
  total_steps: null
  warmup_fraction: 0.12
  warmup_from: 0.1
  milestones: [0.7, 0.9]
  gamma: 0.33
module:
  gradient_clip_norm: 2.0
