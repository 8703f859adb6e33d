# anomalib 2.7 models/image/dinomaly/lightning_model.py TRAINING_CONFIG: StableAdamW (lr 2e-3, betas (0.9, 0.999),
# wd 1e-4, amsgrad, eps 1e-8), WarmCosineScheduler 2e-3 -> 2e-4 with 100 warm-up iterations from 0 over the run,
# gradient_clip_val 0.1. The schedule is stepped every optimiser step (see baselines/anomalib/dinomaly.py).
optimizer:
  _target_: anomalib.models.image.dinomaly.components.optimizer.StableAdamW
  _partial_: true
  lr: 2.0e-3
  betas: [0.9, 0.999]
  weight_decay: 1.0e-4
  amsgrad: true
  eps: 1.0e-8
scheduler:
  _target_: baselines.anomalib.dinomaly.anomalib_warm_cosine
  _partial_: true
  total_steps: null
module:
  gradient_clip_norm: 0.1
