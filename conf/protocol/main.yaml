# @package _global_
# The main job's defaults (`python -m pico_lab`): the uniform protocol's AdamW at lr 5e-4 with the WSD schedule
# (warm-up 1 %, decay over the last 10 % — warmup_stable_decay's default decay_fraction — to 0.1x), the lowest
# validation loss of the grid declared before it ran (README "The main job's defaults";
# outputs/reference/main_defaults/). The scheduler keeps the uniform protocol's keys, so `+schedule=cosine`
# still replaces it. The paper's tables keep `protocol=uniform` (their experiments say so).
defaults:
  - uniform
  - _self_

protocol_name: main
optimizer:
  lr: 5.0e-4
scheduler:
  _target_: pico_lab.models.schedules.warmup_stable_decay
  warmup_fraction: 0.01
