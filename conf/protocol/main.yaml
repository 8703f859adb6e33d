# @package _global_
# The main job's defaults (`python -m pico_lab`): the uniform protocol's AdamW at lr 5e-4 with the WSD schedule,
# the lowest validation loss of the grid declared before it ran (README "The main job's defaults";
# outputs/reference/main_defaults/). The paper's tables keep `protocol=uniform` (their experiments say so).
defaults:
  - uniform
  - /schedule@scheduler: wsd
  - _self_

protocol_name: main
optimizer:
  lr: 5.0e-4
