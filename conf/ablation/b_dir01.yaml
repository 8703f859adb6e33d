# @package _global_
# Table 2 (b): (a) + DIR with alpha = 0.1.
defaults:
  - override /stage/decoder@model.decoder: linear_attention
  - _self_

ablation_variant: b_dir01
model:
  losses:
    dir:
      weight: 0.1
