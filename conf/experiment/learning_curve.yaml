# @package _global_
# Learning curves of Dinomaly and PiCo (task=learning_curve, README "Learning curves and the reference budget"):
# unified training on PiCo-Sim (one model for every class: the reference tables' protocol) under the uniform
# protocol's optimiser (AdamW lr 1e-3, wd 1e-4), but with a warm-up / stable / decay schedule whose value before
# its decay does not depend on the horizon: one main run, one short decayed branch per budget, each tested
# (O-AUROC / I-AUROC / AUPRO) and validated (validation loss). One seed. Resumable into a fixed sweep dir:
#   python -m pico_lab +experiment=learning_curve hydra.sweep.dir=outputs/reference/learning_curve
#   python -m pico_lab +experiment=learning_curve 'hydra.sweeper.params.model=dinomaly'   # one method
defaults:
  - override /data: pico_sim
  - override /protocol: uniform   # the paper's protocol (the main job's own is protocol=main)
  - override /model: dinomaly
  - _self_

task: learning_curve
experiment_name: learning_curve
learning_curve:
  budgets: [200, 400, 800, 1600, 3200]   # optimiser steps of 16 images (partners included)
scheduler:                               # fractions refer to the longest budget (module.schedule_steps)
  _target_: pico_lab.models.schedules.warmup_stable_decay
  _partial_: true
  total_steps: null        # set by the task: the longest budget
  stop_step: null          # set by the task: each branch's budget
  warmup_fraction: 0.01    # Dinomaly's 100 of 10,000
  decay_fraction: 0.1      # the last 10 % of each budget decays linearly to final_ratio x lr
  final_ratio: 0.1
model:
  cache_storage: disk      # the frozen encoder's training features, shared by the main run and its branches
data:
  image_size: 224
trainer:
  max_epochs: -1

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model: dinomaly,pico
