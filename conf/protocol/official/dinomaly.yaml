# guojiajeremy/Dinomaly dinomaly_mvtec_uni.py: StableAdamW(lr 2e-3, betas (0.9, 0.999), wd 1e-4,
# amsgrad, eps 1e-10), WarmCosineScheduler(2e-3 -> 2e-4, warm-up 100 it), grad-norm clip 0.1.
# StableAdamW is not in torch; AdamW(amsgrad) is the closest (documented deviation).
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 2.0e-3
  betas: [0.9, 0.999]
  weight_decay: 1.0e-4
  amsgrad: true
  eps: 1.0e-10
scheduler:
  _target_: pico_lab.models.schedules.warm_cosine
  _partial_: true
  total_steps: null
  warmup_fraction: 0.01   # 100 warm-up of 10,000 iterations (Dinomaly's run; README: fractions of the budget)
  final_ratio: 0.1
module:
  gradient_clip_norm: 0.1
