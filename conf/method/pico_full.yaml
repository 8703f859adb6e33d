# @package _global_
# PiCo, the full model: ablation (d) = Stage I + dual-path bMLP + DIR (alpha 0.1) + LA3; records ablation_variant.
defaults:
  - /ablation: d_full
  - override /model: pico
  - _self_
