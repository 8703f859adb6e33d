# luow23/INP-Former INP_Former_Single_Class.py: StableAdamW(lr 1e-3, betas (0.9, 0.999), wd 1e-4,
# amsgrad, eps 1e-10), WarmCosineScheduler 1e-3 -> 1e-4 with 100 warm-up iterations, grad-norm clip 0.1.
# StableAdamW is not in torch; AdamW(amsgrad) is the closest (documented deviation, as for Dinomaly).
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
  betas: [0.9, 0.999]
  weight_decay: 1.0e-4
  amsgrad: true
  eps: 1.0e-10
scheduler:
  _target_: pico_lab.models.schedules.warm_cosine
  _partial_: true
  total_steps: null
  warmup_fraction: 0.01   # 100 warm-up iterations as the fraction they are of Dinomaly's 10,000 (the code INP-Former
                          # builds on; its own single-class run length varies with the class size)
  final_ratio: 0.1
module:
  gradient_clip_norm: 0.1
