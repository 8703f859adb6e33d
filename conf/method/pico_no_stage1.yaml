# @package _global_
# PiCo without Stage I: ablation (f) = (d) with the identity photometric stage; records ablation_variant.
defaults:
  - /ablation: f_no_stage1
  - override /model: pico
  - _self_
