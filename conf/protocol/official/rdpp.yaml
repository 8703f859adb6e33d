# tientrandinh/Revisiting-Reverse-Distillation main.py: Adam betas (0.5, 0.999), lr 5e-3 for OCBE +
# student and 1e-3 for the multi-projection layer, no schedule. The official 2 accumulated batches are here one
# batch of data.batch_size (16) images: the same images per optimiser step as every method (README "Deviations").
# (The per-class epoch counts, 10-300 on MVTec, are the run budget: set trainer.max_steps/max_epochs.)
optimizer:
  _target_: baselines.rdpp.optim.grouped_adam
  _partial_: true
  lr: 5.0e-3
  group_lrs:
    projection: 1.0e-3
  betas: [0.5, 0.999]
  weight_decay: 0.0
scheduler: null
module:
  gradient_clip_norm: null
